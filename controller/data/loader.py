"""Streaming, shuffled minibatches over the shards of a dataset, a few shards in memory at a time."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from controller.vocabulary import BATCH_KEYS

from .shards import ShardInfo, load_manifest, read_shard

log = logging.getLogger(__name__)



def _to_batch(rows: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Shard rows -> the training contract: state, mode (int64), Δx (B,2,8,3), hand_q_target = the target at t."""
    return {
        "state": rows["state"],
        "mode": rows["mode"].astype(np.int64),
        "keypoint_offsets": rows["keypoint_offsets"],
        "hand_q_target": np.ascontiguousarray(rows["hand_q_target"][:, 0]),
    }


def dataset_roots(root: str | Path | list) -> list[Path]:
    """One dataset folder, several as a list, or several in one comma-separated string (`--data A,B`)."""
    items = root if isinstance(root, (list, tuple)) else str(root).split(",")
    roots = [Path(str(r).strip()) for r in items if str(r).strip()]
    if not roots:
        raise ValueError(f"no dataset folder in {root!r}")
    return roots


class ShardDataset:
    """Re-iterable: each `iter()` is one epoch of dict batches {state, mode, keypoint_offsets, hand_q_target}.

    Shuffling is two-level: the shard order is permuted each epoch, and rows are permuted inside a buffer of
    `buffer_shards` shards (plus the rows left over from the previous buffer), so memory holds about
    `buffer_shards` shards whatever the dataset size. Every row (with drop_flag 0, unless `skip_dropped=False`) is
    yielded exactly once per epoch; the last batch is partial unless `drop_last`.
    `rank`/`world_size` give each training process (or DataLoader worker) a disjoint subset of the shards.
    `root` may name several dataset folders (a list, or "A,B"): their shards are read as one dataset (e.g.
    exploration and expert episodes mixed).
    """

    def __init__(self, root: str | Path, batch_size: int = 256, shuffle: bool = True, seed: int = 0,
                 buffer_shards: int = 4, drop_last: bool = False, skip_dropped: bool = True, verify: bool = True,
                 rank: int = 0, world_size: int = 1) -> None:
        self.roots = dataset_roots(root)
        self.root = self.roots[0]
        self.manifest, shards = load_manifest(self.root)
        for extra in self.roots[1:]:
            shards = shards + load_manifest(extra)[1]
        self.shards: list[ShardInfo] = [s for i, s in enumerate(shards) if i % world_size == rank and s.rows > 0]
        self.batch_size = batch_size
        self.shuffle = shuffle
        self.buffer_shards = max(1, buffer_shards)
        self.drop_last = drop_last
        self.skip_dropped = skip_dropped
        self.verify = verify
        self.epoch = 0
        self.seed = seed

    @property
    def num_rows(self) -> int:
        """Rows in the manifest for this rank (before skipping drop-flagged rows)."""
        return sum(s.rows for s in self.shards)

    def _load(self, info: ShardInfo) -> dict[str, np.ndarray]:
        arrays, _ = read_shard(info.path, info.sha256 if self.verify else None)
        if self.skip_dropped:
            keep = arrays["drop_flag"] == 0
            if not keep.all():
                arrays = {k: v[keep] for k, v in arrays.items()}
        return _to_batch(arrays)

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        rng = np.random.default_rng([self.seed, self.epoch])
        self.epoch += 1
        order = rng.permutation(len(self.shards)) if self.shuffle else np.arange(len(self.shards))
        carry: dict[str, np.ndarray] | None = None
        for start in range(0, len(order), self.buffer_shards):
            parts = [self._load(self.shards[i]) for i in order[start:start + self.buffer_shards]]
            if carry is not None:
                parts.append(carry)
            buf = {k: np.concatenate([p[k] for p in parts]) for k in BATCH_KEYS}
            n = len(buf["mode"])
            perm = rng.permutation(n) if self.shuffle else np.arange(n)
            full = n // self.batch_size * self.batch_size
            for i in range(0, full, self.batch_size):
                idx = perm[i:i + self.batch_size]
                yield {k: v[idx] for k, v in buf.items()}
            rest = perm[full:]
            carry = {k: v[rest] for k, v in buf.items()} if rest.size else None  # mixed into the next buffer
        if carry is not None and not self.drop_last:
            yield carry


def fit_stats(dataset: ShardDataset, max_rows: int = 200_000, min_std: float = 1e-3) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per-dimension (mean, std) of state, keypoint_offsets and hand_q_target over up to `max_rows` rows (a
    shuffled sample); the format `controller.model.normalizer.Normalizer(stats)` takes."""
    sums: dict[str, np.ndarray] = {}
    sq: dict[str, np.ndarray] = {}
    count = 0
    for batch in dataset:
        for k in ("state", "keypoint_offsets", "hand_q_target"):
            x = batch[k].reshape(len(batch[k]), -1).astype(np.float64)
            sums[k] = sums.get(k, 0.0) + x.sum(axis=0)
            sq[k] = sq.get(k, 0.0) + (x * x).sum(axis=0)
        count += len(batch["mode"])
        if count >= max_rows:
            break
    if count == 0:
        raise ValueError(f"{dataset.root}: no rows to fit statistics on")
    out = {}
    for k in sums:
        mean = sums[k] / count
        std = np.sqrt(np.maximum(sq[k] / count - mean**2, 0.0))
        out[k] = (mean, np.maximum(std, min_std))
    return out
