"""`dexgen bench datagen`: kept transitions per second of the full pipeline (explore, filter, write shards)."""

from __future__ import annotations

import logging
import tempfile
import time

from controller.world import TRAIN_OBJECTS

log = logging.getLogger(__name__)


def run_bench(seconds: float = 30.0, workers: int = 2, nodes_per_tree: int = 1000) -> dict:
    """Run `workers` datagen processes for `seconds` over all train objects and palm orientations; returns figures.

    Fallback grasp seeds are built first (a one-time cost per job, reported as `setup_s`, not in the rate);
    `transitions_per_s` = rows written / wall time of the worker phase (process start, world builds, exploration,
    drop filter, shard writes). Also logged.
    """
    from .datagen import DatagenConfig, SeedProvider, prepare_job, run_local
    from .exploration import Explorer

    with tempfile.TemporaryDirectory(prefix="dexgen-bench-") as out:
        cfg = DatagenConfig(job="bench", out_dir=out, trees_per_object=1000, nodes_per_tree=nodes_per_tree)
        prepare_job(cfg)
        t0 = time.monotonic()
        provider = SeedProvider(cfg)
        for name in TRAIN_OBJECTS:
            provider.get(Explorer(name, cfg.exploration))
        setup_s = time.monotonic() - t0
        t1 = time.monotonic()
        summary = run_local(cfg, workers=workers, deadline=t1 + seconds, show_progress=False, rebuild=False)
        wall = time.monotonic() - t1
    result = {
        "transitions_per_s": round(summary["transitions"] / wall, 1),
        "transitions": summary["transitions"],
        "wall_s": round(wall, 2),
        "workers": workers,
        "transitions_per_cpu_s": summary["transitions_per_cpu_s"],  # per busy core, whatever else runs
        "worker_cpu_s": summary["worker_cpu_s"],
        "setup_s": round(setup_s, 2),
        "attempts_per_s": round(summary["attempts"] / wall, 1),
        "keep_rate": summary["keep_rate"],
        "drop_rate": summary["drop_rate"],
        "reject_rates": summary["reject_rates"],
        "trees": summary["units"],
        "objects": summary["objects"],
    }
    log.info("datagen bench: %s", result)
    return result
