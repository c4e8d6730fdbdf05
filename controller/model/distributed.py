"""Data-parallel plumbing for training: the process group from torchrun's environment, rank-disjoint data, cross-rank agreement."""

from __future__ import annotations

import datetime
import hashlib
import logging
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from controller.data import ShardDataset, shards
from controller.data.loader import dataset_roots
from controller.vocabulary import BATCH_KEYS

from .data import InMemoryDataset

log = logging.getLogger(__name__)

# Rows loaded into memory (≈ 1.6 kB each) when a dataset has too few shards to split by shard across ranks.
IN_MEMORY_MAX_ROWS = 1_000_000


@dataclass(frozen=True)
class DistContext:
    """Where this process sits in the job: rank of world_size, its device, and the backend (None: one process)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    backend: str | None = None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def is_distributed(self) -> bool:
        return self.world_size > 1


def default_device(local_rank: int = 0) -> torch.device:
    """cuda:LOCAL_RANK when a GPU is visible, else the CPU."""
    if torch.cuda.is_available():
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    return torch.device("cpu")


def init_distributed(timeout_s: float = 1800.0) -> DistContext:
    """Join the process group torchrun describes (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR/PORT); one process without it.

    NCCL when CUDA is available (one GPU per local rank), gloo on CPU. Calling it twice returns the same context.
    """
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = default_device(local_rank)
    if world_size <= 1:
        return DistContext(device=device)
    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        torch.cuda.set_device(device)  # NCCL collectives and broadcast_object_list use the current device
    if not dist.is_initialized():
        dist.init_process_group(backend, timeout=datetime.timedelta(seconds=timeout_s))
    ctx = DistContext(rank=dist.get_rank(), world_size=dist.get_world_size(), local_rank=local_rank, device=device,
                      backend=dist.get_backend())
    log.info("rank %d/%d on %s (%s)", ctx.rank, ctx.world_size, ctx.device, ctx.backend)
    return ctx


def current_context(device: str | torch.device | None = None) -> DistContext:
    """The context of an already initialized process group, or a one-process context on `device` (default CPU)."""
    if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        dev = torch.device(device) if device is not None else default_device(local_rank)
        return DistContext(rank=dist.get_rank(), world_size=dist.get_world_size(), local_rank=local_rank,
                           device=dev, backend=dist.get_backend())
    return DistContext(device=torch.device(device) if device is not None else torch.device("cpu"))


def shutdown_distributed(ctx: DistContext) -> None:
    """Leave the process group (a no-op for one process)."""
    if ctx.is_distributed and dist.is_initialized():
        dist.destroy_process_group()


def broadcast_object(obj: Any, ctx: DistContext, src: int = 0) -> Any:
    """rank `src`'s (small, picklable) object on every rank; the pickle only crosses the wire, never the disk."""
    if not ctx.is_distributed:
        return obj
    box = [obj if ctx.rank == src else None]
    dist.broadcast_object_list(box, src=src)
    return box[0]


def all_gather_object(obj: Any, ctx: DistContext) -> list[Any]:
    """Every rank's object, in rank order."""
    if not ctx.is_distributed:
        return [obj]
    out: list[Any] = [None] * ctx.world_size
    dist.all_gather_object(out, obj)
    return out


def all_reduce_mean(values: dict[str, float], ctx: DistContext) -> dict[str, float]:
    """Mean over ranks of scalars with the same keys on every rank (SUM then divide: gloo has no AVG)."""
    if not ctx.is_distributed or not values:
        return dict(values)
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=ctx.device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return {k: float(v) / ctx.world_size for k, v in zip(keys, t.tolist())}


def all_reduce_sum_int(value: int, ctx: DistContext) -> int:
    if not ctx.is_distributed:
        return int(value)
    t = torch.tensor([value], dtype=torch.int64, device=ctx.device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return int(t.item())


def barrier(ctx: DistContext) -> None:
    if ctx.is_distributed:
        dist.barrier()


def parameter_hash(*modules: torch.nn.Module) -> str:
    """sha256 over the bytes of every parameter and buffer, in state_dict order: equal hashes = bit-identical models."""
    h = hashlib.sha256()
    for module in modules:
        for name, tensor in module.state_dict().items():
            h.update(name.encode())
            h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def manifest_hash(root: str | os.PathLike) -> str:
    """sha256 of a dataset's manifest.json bytes (it lists every shard's sha256, so it pins the data).

    Hook: if controller.data grows its own manifest hash function, that one is used.
    """

    own = getattr(shards, "manifest_hash", None)
    if callable(own):
        return str(own(root))

    roots = dataset_roots(root)
    if len(roots) > 1:  # several folders: a hash of their manifests' hashes, in the order given
        return hashlib.sha256("".join(manifest_hash(r) for r in roots).encode()).hexdigest()
    path = roots[0]
    if path.is_dir():
        path = path / shards.MANIFEST_NAME
    return hashlib.sha256(path.read_bytes()).hexdigest()


def rank_rows(arrays: dict[str, np.ndarray], ctx: DistContext) -> dict[str, np.ndarray]:
    """Rows rank, rank + world_size, …: a DistributedSampler-like disjoint split of in-memory data."""
    return {k: v[ctx.rank::ctx.world_size] for k, v in arrays.items()}


@dataclass
class FolderData:
    """The datasets one rank trains and validates on, with what it took to make them."""

    train: Any                      # re-iterable of dict batches (this rank's disjoint part)
    val: Any | None                 # held-out batches (every rank gets the same; only rank 0 uses them)
    manifest_hash: str
    split: str                      # "shards" (rank-strided shard files) or "rows" (in memory, rank-strided rows)
    train_rows: int                 # this rank's training rows
    val_rows: int


def folder_datasets(root: str | os.PathLike, ctx: DistContext, *, batch_size: int = 256, val_fraction: float = 0.05,
                    seed: int = 0, buffer_shards: int = 4) -> FolderData:
    """Split a dataset folder (shards + manifest) into held-out validation and this rank's disjoint training part.

    With enough shards (≥ world_size training shards plus the held-out ones) the split is by whole shards — every
    k-th shard is held out, training shard i goes to rank i mod world_size — so memory stays at `buffer_shards`
    shards whatever the size. Smaller datasets are loaded into memory and split by rows the same way.
    """

    digest = manifest_hash(root)
    probe = ShardDataset(root, batch_size=batch_size, verify=False)
    shards = list(probe.shards)
    n_val = 0 if val_fraction <= 0 else max(1, round(val_fraction * len(shards)))
    if len(shards) - n_val >= ctx.world_size and (n_val == 0 or len(shards) >= 2):
        val_idx = set(np.linspace(0, len(shards) - 1, n_val).round().astype(int).tolist()) if n_val else set()
        train_shards = [s for i, s in enumerate(shards) if i not in val_idx]
        train = ShardDataset(root, batch_size=batch_size, shuffle=True, seed=seed, buffer_shards=buffer_shards,
                             drop_last=True)
        train.shards = train_shards[ctx.rank::ctx.world_size]
        val = None
        if val_idx:
            val = ShardDataset(root, batch_size=batch_size, shuffle=False, buffer_shards=buffer_shards)
            val.shards = [shards[i] for i in sorted(val_idx)]
        data = FolderData(train, val, digest, "shards", train.num_rows, val.num_rows if val is not None else 0)
    else:
        total = sum(s.rows for s in shards)
        if total > IN_MEMORY_MAX_ROWS:
            raise ValueError(f"{root}: {len(shards)} shards cannot be split over {ctx.world_size} ranks plus "
                             f"validation, and {total} rows are too many to split in memory; write more shards")
        # One unshuffled pass of the reader: it checks every shard and skips drop-flagged rows.
        parts = list(ShardDataset(root, batch_size=1 << 16, shuffle=False, buffer_shards=1))
        if not parts:
            raise ValueError(f"{root}: the dataset has no rows")
        rows = {k: np.concatenate([p[k] for p in parts]) for k in BATCH_KEYS}
        n = len(rows["mode"])
        # The same permutation on every rank (fixed seed), so the held-out rows are the same everywhere.
        order = np.random.default_rng(seed).permutation(n)
        n_val_rows = int(round(val_fraction * n)) if val_fraction > 0 else 0
        val_rows = {k: v[order[:n_val_rows]] for k, v in rows.items()}
        train_rows = rank_rows({k: v[order[n_val_rows:]] for k, v in rows.items()}, ctx)
        train = InMemoryDataset(train_rows, batch_size=batch_size, shuffle=True, seed=seed + ctx.rank)
        val = InMemoryDataset(val_rows, batch_size=batch_size, shuffle=False, drop_last=False) if n_val_rows else None
        data = FolderData(train, val, digest, "rows", len(train_rows["mode"]), n_val_rows)
    if data.train_rows < batch_size:
        raise ValueError(f"{root}: rank {ctx.rank} has {data.train_rows} training rows, fewer than one batch of "
                         f"{batch_size}; use a smaller --batch-size or more data")
    log.info("data %s: split by %s, %d training rows on rank %d, %d held out", root, data.split, data.train_rows,
             ctx.rank, data.val_rows)
    return data

