"""A stricter drop filter on an existing expert dataset: drop more of the steps before each drop, without rerunning.

The expert source (`expert_rollouts.py`) flags the last `drop_filter_steps` control steps of an episode that ended
in a drop (the paper's 2 s). The motions that lose a grasp come earlier than that, so a prior trained on those rows
still learns them (docs/dexgen-diagnostics.md measures a 5 s horizon against 2 s). This writes a new dataset whose
rows are what the same episodes give under a larger `drop_filter_steps`: same shard names, schema and row order, the
rows within the new horizon of a drop removed (or flagged, if the source kept its flagged rows), a new manifest, and
the job config with the new value and where it came from. Only a larger value can be applied: removed rows are gone.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .expert_rollouts import STYLES, drop_filtered_rows
from .shards import (
    JOB_CONFIG_NAME,
    DataFormatError,
    build_manifest,
    load_json,
    read_shard,
    shard_files,
    write_json,
    write_shard,
)

log = logging.getLogger(__name__)

EPISODE_STRIDE = 100_000  # expert rows: node_id = episode * EPISODE_STRIDE + t + 2 (expert_rollouts._rows)


def episode_rows_to_drop(t: np.ndarray, flagged: np.ndarray, dropped: bool, old_steps: int, new_steps: int,
                         kept_flagged: bool) -> np.ndarray:
    """Which rows (by step t, one episode, ascending) the new filter flags.

    The episode's length n follows from its last row: every row was written when the source kept flagged rows
    (t_last = n − 2), else the old filter removed rows t ≥ n − 1 − old_steps (t_last = n − 2 − old_steps).
    """
    if not dropped or len(t) == 0:
        return flagged.copy()
    n = int(t[-1]) + 2 + (0 if kept_flagged else old_steps)
    return flagged | drop_filtered_rows(t, n, new_steps)


def refilter_expert_dataset(src: str | Path, dst: str | Path, drop_filter_steps: int) -> dict:
    """Write `dst` from the expert dataset `src` under the stricter `drop_filter_steps`; returns the new manifest.

    Raises DataFormatError (naming the file) for a source that is not an expert dataset, has no job config, or
    would need rows back (a smaller value), and FileExistsError if `dst` already holds shards.
    """
    src, dst = Path(src), Path(dst)
    job_path = src / JOB_CONFIG_NAME
    if not job_path.is_file():
        raise DataFormatError(f"{job_path}: no job config (is {src} a dataset folder?)")
    job = load_json(job_path)
    if job.get("source") != "expert":
        raise DataFormatError(f"{job_path}: source is {job.get('source')!r}; only expert datasets have episodes to "
                              "refilter")
    expert = dict(job.get("expert", {}))
    old_steps = int(expert.get("drop_filter_steps", 20))
    weights = list(expert.get("style_weights", ()))
    if len(weights) > STYLES.index("recover") and float(weights[STYLES.index("recover")]) > 0:
        # its noisy steps left gaps inside episodes, so an episode's length no longer follows from its last row
        raise DataFormatError(f"{job_path}: the job has `recover` episodes, whose rows cannot be refiltered; "
                              "generate it again with the drop_filter_steps you want")
    if drop_filter_steps < old_steps:
        raise DataFormatError(f"{job_path}: drop_filter_steps is {old_steps}; {drop_filter_steps} would need the rows "
                              "it removed (only a larger value can be applied)")
    if dst.exists() and shard_files(dst):
        raise FileExistsError(f"{dst} already holds shards; write the refiltered dataset to a new folder")
    # deferred: it pulls in torch, which importing this module does not need
    from controller.experts.anygrasp_env import AnygraspConfig

    max_steps = round(float(expert.get("episode_len_s", 60.0)) / AnygraspConfig().control_dt_s)
    kept_flagged = bool(job.get("keep_dropped", False))
    dst.mkdir(parents=True, exist_ok=True)
    job_out = dict(job, out_dir=str(dst), expert=dict(expert, drop_filter_steps=int(drop_filter_steps)),
                   refiltered_from={"dataset": str(src), "drop_filter_steps": old_steps})
    write_json(dst / JOB_CONFIG_NAME, job_out)
    rows_in = rows_out = 0
    for path in shard_files(src):
        arrays, meta = read_shard(path)
        flag = _refiltered_flags(arrays, meta, old_steps, drop_filter_steps, max_steps, kept_flagged, path)
        keep = np.ones(len(flag), bool) if kept_flagged else ~flag
        out = {k: v[keep] for k, v in arrays.items()}
        out["drop_flag"] = flag[keep].astype(np.uint8)
        stats = dict(meta.get("stats", {}))
        # Rows the filter took out: the source's own (already gone unless it kept them) and the new ones.
        stats["drop_filtered"] = int(flag.sum()) + (0 if kept_flagged else int(stats.get("drop_filtered", 0)))
        write_shard(dst / path.name, out, {k: v for k, v in meta.items() if k not in ("rows", "schema_version")}
                    | {"stats": stats})
        rows_in += len(flag)
        rows_out += int(keep.sum())
    manifest = build_manifest(dst, config=job_out)
    log.info("refiltered %s -> %s: drop_filter_steps %d -> %d, %d of %d rows kept", src, dst, old_steps,
             drop_filter_steps, rows_out, rows_in)
    return manifest


def _refiltered_flags(arrays: dict, meta: dict, old_steps: int, new_steps: int, max_steps: int, kept_flagged: bool,
                      path: Path) -> np.ndarray:
    """The new drop flags of one shard's rows (the source's flags kept)."""
    node = arrays["node_id"].astype(np.int64)
    episode, t = node // EPISODE_STRIDE, node % EPISODE_STRIDE - 2
    old_flags = arrays["drop_flag"].astype(bool)
    flag = np.zeros(len(node), bool)
    stats = meta.get("stats", {})
    last = int(stats.get("episodes", episode.max() if len(episode) else 0))  # episodes are numbered 1..last
    # An episode with no rows left lost them all to the old filter, so it was a drop.
    drops_left = int(stats.get("drops", 0)) - (last - len(np.unique(episode[episode != last])) - 1
                                               if last > 0 else 0)
    for e in np.unique(episode):
        sel = np.flatnonzero(episode == e)
        if np.any(np.diff(t[sel]) <= 0):
            raise DataFormatError(f"{path}: rows of episode {e} are not in step order")
        if kept_flagged:
            dropped = bool(old_flags[sel].any())
        elif e != last:  # an earlier episode ended at the time cap or in a drop
            dropped = bool(t[sel[-1]] < max_steps - 2)
            drops_left -= int(dropped)
        else:  # the last one may also have ended at the unit's row budget: the unit's drop count says which
            dropped = drops_left > 0
        flag[sel] = episode_rows_to_drop(t[sel], old_flags[sel], dropped, old_steps, new_steps, kept_flagged)
    return flag
