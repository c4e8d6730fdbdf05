"""Training core: ε-prediction diffusion loss + inverse dynamics MSE/NLL, AdamW, EMA, validation, resumable, DDP."""

from __future__ import annotations

import copy
import logging
import math
import os
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from .checkpoint import META_FILE, load_checkpoint, save_checkpoint
from .config import DexGenConfig
from .data import batch_to_tensors
from .distributed import (
    DistContext,
    all_gather_object,
    all_reduce_mean,
    all_reduce_sum_int,
    barrier,
    broadcast_object,
    current_context,
    parameter_hash,
)
from .network import DexGenNetwork, count_parameters
from .normalizer import Normalizer
from .policy import DexGenPolicy

log = logging.getLogger(__name__)


@dataclass
class TrainConfig:
    """Optimisation settings; `steps` counts optimizer steps, including those done before a resume."""

    steps: int = 20_000
    lr: float = 3e-4
    min_lr_ratio: float = 0.1          # cosine decay to lr × this
    warmup_steps: int = 500
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip_norm: float = 1.0
    ema_decay: float = 0.999
    nll_weight: float = 0.1
    val_every: int = 1000
    val_batches: int = 8
    checkpoint_every: int = 5000
    log_every: int = 100
    normalizer_batches: int = 100      # batches used to fit the normalizer when none is given
    seed: int = 0
    progress: bool = True
    num_threads: int | None = None
    # Start a fresh run from this checkpoint's weights and normalizer (fine-tuning); "" = random initial weights.
    # Ignored when out_dir holds a checkpoint to resume from.
    init_checkpoint: str = ""


@dataclass
class TrainRunConfig:
    """What `dexgen train` runs, overridable as `--set key=value` (`model=toy`, `train.lr=1e-3`, `batch_size=64`)."""

    model: str = "default"                                  # DexGen config name: default | paper | toy
    model_overrides: dict = field(default_factory=dict)     # DexGenConfig fields, e.g. {"unet_hidden": 128}
    train: TrainConfig = field(default_factory=TrainConfig)
    batch_size: int = 256                                   # per process: the global batch is world_size × this
    val_fraction: float = 0.05                              # of the shards (or rows, for small datasets) held out
    buffer_shards: int = 4                                  # shards in memory per process while streaming


@dataclass
class TrainResult:
    step: int
    network: DexGenNetwork            # the raw (non-EMA) network, train mode off
    ema_network: DexGenNetwork
    normalizer: Normalizer
    last_losses: dict[str, float]
    val_history: list[tuple[int, float]] = field(default_factory=list)
    checkpoint_dir: Path | None = None
    loss_history: list[tuple[int, float]] = field(default_factory=list)   # (step, train loss, mean over ranks)
    start_step: int = 0                # 0, or the step this run resumed from
    transitions_seen: int = 0          # rows trained on by all ranks, summed over resumed runs
    wall_time_s: float = 0.0           # this run only
    world_size: int = 1

    def policy(self, *, use_ema: bool = True, precision: str = "fp32", seed: int | None = None):
        return DexGenPolicy(self.ema_network if use_ema else self.network, self.normalizer,
                            precision=precision, seed=seed)


def train(config: DexGenConfig, train_data: Iterable[Mapping], *, train_config: TrainConfig | None = None,
          out_dir: str | os.PathLike | None = None, val_data: Iterable[Mapping] | None = None,
          normalizer: Normalizer | None = None, data_manifest_hash: str | None = None,
          resume: bool = True, dist_context: DistContext | None = None,
          device: str | torch.device | None = None) -> TrainResult:
    """Train DexGen on re-iterable dict batches (see data.batch_to_tensors); checkpoints go to out_dir if given.

    With resume and an existing checkpoint in out_dir, weights, EMA, optimizer, step and normalizer come from it.
    Data-parallel: when a process group is initialized (see distributed.init_distributed, run under torchrun),
    `train_data` must be this rank's disjoint part; the network is wrapped in DistributedDataParallel, rank 0's
    normalizer is broadcast, every rank updates the same EMA from the same all-reduced step, and only rank 0
    validates (on `val_data`), logs and writes checkpoints. `device` defaults to the context's (CPU alone).
    """
    tc = train_config or TrainConfig()
    ctx = dist_context or current_context(device)
    dev = torch.device(device) if device is not None else ctx.device
    if tc.num_threads:
        torch.set_num_threads(tc.num_threads)
    torch.manual_seed(tc.seed)  # same initial weights on every rank (DDP broadcasts rank 0's anyway)
    out = Path(out_dir) if out_dir is not None else None
    t_start = time.monotonic()

    network = DexGenNetwork(config).to(dev)
    # fused: one kernel over all parameters instead of ~10 small ops per tensor (CPU supports it since torch 2.4).
    optimizer = torch.optim.AdamW(network.parameters(), lr=tc.lr, betas=tc.betas, weight_decay=tc.weight_decay,
                                  fused=True)
    step = 0
    prior_extra: dict = {}
    # Rank 0 decides whether this is a resume, so ranks that see the directory differently fail loudly.
    has_checkpoint = broadcast_object(bool(resume and out is not None and (out / META_FILE).is_file()), ctx)
    if has_checkpoint:
        if not (out / META_FILE).is_file():
            raise FileNotFoundError(f"rank {ctx.rank}: rank 0 resumes from {out} but this rank cannot read it; "
                                    "--out must be on storage every node sees")
        ckpt = load_checkpoint(out)
        if ckpt.config != config:
            raise ValueError(f"checkpoint in {out} has a different model config; refusing to resume")
        network.load_state_dict(ckpt.weights)
        if ckpt.optimizer_state is not None:
            optimizer.load_state_dict(ckpt.optimizer_state)
        normalizer = ckpt.normalizer
        step = ckpt.step
        prior_extra = dict(ckpt.meta.get("extra") or {})
        ema_network = copy.deepcopy(network)
        if ckpt.ema_weights is not None:
            ema_network.load_state_dict(ckpt.ema_weights)
        log.info("resumed from %s at step %d", out, step)
    elif tc.init_checkpoint:
        init = load_checkpoint(tc.init_checkpoint)
        if init.config != config:
            raise ValueError(f"init checkpoint {tc.init_checkpoint} has a different model config "
                             f"({init.config.name}) from the one being trained ({config.name})")
        # The EMA weights are what the checkpoint deploys; its normalizer stays, so the inputs mean the same.
        network.load_state_dict(init.ema_weights if init.ema_weights is not None else init.weights)
        normalizer = init.normalizer
        prior_extra = {"init_checkpoint": str(tc.init_checkpoint), "init_step": init.step}
        ema_network = copy.deepcopy(network)
        log.info("initialised from %s (its step %d)", tc.init_checkpoint, init.step)
    else:
        if normalizer is None and ctx.is_main:
            normalizer = Normalizer.fit(train_data, max_batches=tc.normalizer_batches)
        ema_network = copy.deepcopy(network)
    # One normalizer for all ranks: rank 0's (fitted on its part, or the checkpoint's), sent as its JSON form.
    if ctx.is_distributed:
        normalizer = Normalizer.from_json(broadcast_object(normalizer.to_json() if ctx.is_main else None, ctx))
    if broadcast_object(step, ctx) != step:
        raise RuntimeError(f"rank {ctx.rank} resumed at step {step}, rank 0 at another step")
    ema_network.eval().requires_grad_(False)
    start_step = step
    forward_module: torch.nn.Module = network
    if ctx.is_distributed:
        # forward() is the whole loss, so DDP's hooks see every parameter; the only buffers are the fixed noise
        # schedule, so there is nothing to broadcast per step.
        forward_module = DistributedDataParallel(network, device_ids=[dev.index] if dev.type == "cuda" else None,
                                                 forward_sync_buffers=False)
    # Different noise (timesteps, ε) on each rank and a fresh stream after a resume; a fresh one-process run keeps
    # plain `seed`, so its results match those of earlier versions.
    noise_seed = tc.seed if (ctx.rank == 0 and step == 0) else _noise_seed(tc.seed, ctx.rank, step)
    generator = torch.Generator(device=dev).manual_seed(noise_seed)
    if ctx.is_main:
        log.info("training %s (%d parameters) on %d × %s from step %d to %d", config.name,
                 count_parameters(network), ctx.world_size, dev, step, tc.steps)

    batches = _forever(train_data)
    val_history: list[tuple[int, float]] = [tuple(v) for v in prior_extra.get("val_history", [])]
    loss_history: list[tuple[int, float]] = [tuple(v) for v in prior_extra.get("loss_history", [])]
    transitions_before = int(prior_extra.get("transitions_seen", 0))
    local_rows = 0
    last: dict[str, float] = {}
    bar = tqdm(total=tc.steps, initial=step, disable=not (tc.progress and ctx.is_main), desc="dexgen train",
               dynamic_ncols=True)
    network.train()
    while step < tc.steps:
        batch = _normalized(batch_to_tensors(next(batches), config), normalizer)
        batch = {k: v.to(dev, non_blocking=True) for k, v in batch.items()}
        local_rows += int(batch["mode"].shape[0])
        for group in optimizer.param_groups:
            group["lr"] = _lr(tc, step)
        losses = forward_module(batch["state"], batch["mode"], batch["keypoint_offsets"], batch["hand_q_target"],
                                nll_weight=tc.nll_weight, generator=generator)
        optimizer.zero_grad(set_to_none=True)
        losses["loss"].backward()  # under DDP the gradients are averaged over ranks here
        if tc.grad_clip_norm:
            torch.nn.utils.clip_grad_norm_(network.parameters(), tc.grad_clip_norm)
        optimizer.step()
        step += 1
        # Same all-reduced gradients -> same parameters on every rank -> the same EMA, with no communication.
        _ema_update(ema_network, network, min(tc.ema_decay, (1.0 + step) / (10.0 + step)))
        last = {k: float(v.detach()) for k, v in losses.items()}
        if not math.isfinite(last["loss"]):
            raise FloatingPointError(f"non-finite training loss at step {step} on rank {ctx.rank}: {last}")
        bar.update(1)
        if step % tc.log_every == 0 or step == tc.steps:
            last = all_reduce_mean(last, ctx)  # collective: every rank reaches this at the same steps
            loss_history.append((step, last["loss"]))
            bar.set_postfix({k: f"{v:.4f}" for k, v in last.items()})
            log.debug("step %d %s", step, last)
        if ctx.is_main and val_data is not None and (step % tc.val_every == 0 or step == tc.steps):
            val = validation_loss(ema_network, val_data, normalizer, max_batches=tc.val_batches,
                                  nll_weight=tc.nll_weight, seed=tc.seed)
            val_history.append((step, val))
            log.info("step %d: train loss %.4f, val loss (EMA) %.4f", step, last["loss"], val)
            network.train()
        if out is not None and (step % tc.checkpoint_every == 0 or step == tc.steps):
            transitions = transitions_before + all_reduce_sum_int(local_rows, ctx)
            rank_hashes = _check_ranks_agree(network, ema_network, ctx, step)
            if ctx.is_main:
                extra = {"world_size": ctx.world_size, "rank_param_sha256": rank_hashes,
                         "transitions_seen": transitions, "loss_history": loss_history, "val_history": val_history,
                         **{k: prior_extra[k] for k in ("init_checkpoint", "init_step") if k in prior_extra}}
                save_checkpoint(out, network, normalizer, ema_network=ema_network, optimizer=optimizer, step=step,
                                data_manifest_hash=data_manifest_hash, train_config=_jsonable(tc), extra=extra)
    bar.close()
    transitions = transitions_before + all_reduce_sum_int(local_rows, ctx)
    barrier(ctx)  # nobody leaves (and tears down the group) while rank 0 still writes
    network.eval()
    return TrainResult(step=step, network=network, ema_network=ema_network, normalizer=normalizer,
                       last_losses=last, val_history=val_history, checkpoint_dir=out, loss_history=loss_history,
                       start_step=start_step, transitions_seen=transitions, wall_time_s=time.monotonic() - t_start,
                       world_size=ctx.world_size)


def _check_ranks_agree(network: torch.nn.Module, ema_network: torch.nn.Module, ctx: DistContext,
                       step: int) -> list[str]:
    """Every rank's hash of (weights, EMA); ranks that drifted apart are a bug, so training stops."""
    hashes = all_gather_object(parameter_hash(network, ema_network), ctx)
    if len(set(hashes)) != 1:
        raise RuntimeError(f"step {step}: ranks' parameters differ (sha256 {[h[:12] for h in hashes]})")
    return hashes


def _noise_seed(seed: int, rank: int, step: int) -> int:
    return int(np.random.SeedSequence([seed, rank, step]).generate_state(1, dtype=np.uint64)[0] >> 1)


@torch.no_grad()
def validation_loss(network: DexGenNetwork, data: Iterable[Mapping], normalizer: Normalizer, *,
                    max_batches: int = 8, nll_weight: float = 0.1, seed: int = 0) -> float:
    """Mean total loss over the first max_batches batches with fixed noise draws (comparable across calls)."""
    was_training = network.training
    network.eval()
    device = next(network.parameters()).device
    generator = torch.Generator(device=device).manual_seed(seed + 1)
    total, n = 0.0, 0
    for i, raw in enumerate(data):
        if i >= max_batches:
            break
        batch = _normalized(batch_to_tensors(raw, network.config), normalizer)
        batch = {k: v.to(device) for k, v in batch.items()}
        losses = network(batch["state"], batch["mode"], batch["keypoint_offsets"], batch["hand_q_target"],
                         nll_weight=nll_weight, generator=generator)
        total += float(losses["loss"])
        n += 1
    network.train(was_training)
    if n == 0:
        raise ValueError("validation data is empty")
    return total / n


def _normalized(batch: dict[str, torch.Tensor], normalizer: Normalizer) -> dict[str, torch.Tensor]:
    return {"state": normalizer.normalize("state", batch["state"]), "mode": batch["mode"],
            "keypoint_offsets": normalizer.normalize("keypoint_offsets", batch["keypoint_offsets"]),
            "hand_q_target": normalizer.normalize("hand_q_target", batch["hand_q_target"])}


def _forever(data: Iterable[Mapping]) -> Iterator[Mapping]:
    """Cycle epochs of a re-iterable dataset; a one-shot iterator that runs dry is an error, not a silent stop."""
    while True:
        n = 0
        for batch in data:
            n += 1
            yield batch
        if n == 0:
            raise ValueError("training data yielded no batches (pass a re-iterable dataset, not an iterator)")


def _lr(tc: TrainConfig, step: int) -> float:
    if step < tc.warmup_steps:
        return tc.lr * (step + 1) / tc.warmup_steps
    progress = (step - tc.warmup_steps) / max(1, tc.steps - tc.warmup_steps)
    return tc.lr * (tc.min_lr_ratio + (1 - tc.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0))))


@torch.no_grad()
def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    ema_params = list(ema.parameters())
    params = [p.detach() for p in model.parameters()]
    torch._foreach_lerp_(ema_params, params, 1.0 - decay)
    for b_ema, b in zip(ema.buffers(), model.buffers()):
        b_ema.copy_(b)


def _jsonable(tc: TrainConfig) -> dict:
    d = asdict(tc)
    d["betas"] = list(tc.betas)
    return d
