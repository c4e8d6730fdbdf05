"""Training core: ε-prediction diffusion loss + inverse dynamics MSE/NLL, AdamW, EMA, validation, resumable."""

from __future__ import annotations

import copy
import logging
import math
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from .checkpoint import META_FILE, load_checkpoint, save_checkpoint
from .config import DexGenConfig
from .data import batch_to_tensors
from .network import DexGenNetwork, count_parameters
from .normalizer import Normalizer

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


@dataclass
class TrainResult:
    step: int
    network: DexGenNetwork            # the raw (non-EMA) network, train mode off
    ema_network: DexGenNetwork
    normalizer: Normalizer
    last_losses: dict[str, float]
    val_history: list[tuple[int, float]] = field(default_factory=list)
    checkpoint_dir: Path | None = None

    def policy(self, *, use_ema: bool = True, precision: str = "fp32", seed: int | None = None):
        from .policy import DexGenPolicy

        return DexGenPolicy(self.ema_network if use_ema else self.network, self.normalizer,
                            precision=precision, seed=seed)


def train(config: DexGenConfig, train_data: Iterable[Mapping], *, train_config: TrainConfig | None = None,
          out_dir: str | os.PathLike | None = None, val_data: Iterable[Mapping] | None = None,
          normalizer: Normalizer | None = None, data_manifest_hash: str | None = None,
          resume: bool = True) -> TrainResult:
    """Train DexGen on re-iterable dict batches (see data.batch_to_tensors); checkpoints go to out_dir if given.

    With resume and an existing checkpoint in out_dir, weights, EMA, optimizer, step and normalizer come from it.
    DDP (torchrun, gloo on CPU) is a small change: init the process group, shard train_data per rank, set
    `forward_module = DistributedDataParallel(network)` below (forward() is the loss, so DDP's hooks see every
    parameter), and gate logging, validation and save_checkpoint on rank 0.
    """
    tc = train_config or TrainConfig()
    if tc.num_threads:
        torch.set_num_threads(tc.num_threads)
    torch.manual_seed(tc.seed)
    generator = torch.Generator().manual_seed(tc.seed)
    out = Path(out_dir) if out_dir is not None else None

    network = DexGenNetwork(config)
    # fused: one kernel over all parameters instead of ~10 small ops per tensor (CPU supports it since torch 2.4).
    optimizer = torch.optim.AdamW(network.parameters(), lr=tc.lr, betas=tc.betas, weight_decay=tc.weight_decay,
                                  fused=True)
    step = 0
    if resume and out is not None and (out / META_FILE).is_file():
        ckpt = load_checkpoint(out)
        if ckpt.config != config:
            raise ValueError(f"checkpoint in {out} has a different model config; refusing to resume")
        network.load_state_dict(ckpt.weights)
        if ckpt.optimizer_state is not None:
            optimizer.load_state_dict(ckpt.optimizer_state)
        normalizer = ckpt.normalizer
        step = ckpt.step
        ema_network = copy.deepcopy(network)
        if ckpt.ema_weights is not None:
            ema_network.load_state_dict(ckpt.ema_weights)
        log.info("resumed from %s at step %d", out, step)
    else:
        if normalizer is None:
            normalizer = Normalizer.fit(train_data, max_batches=tc.normalizer_batches)
        ema_network = copy.deepcopy(network)
    ema_network.eval().requires_grad_(False)
    forward_module = network  # DDP: wrap here
    log.info("training %s (%d parameters) from step %d to %d", config.name, count_parameters(network), step,
             tc.steps)

    batches = _forever(train_data)
    val_history: list[tuple[int, float]] = []
    last: dict[str, float] = {}
    bar = tqdm(total=tc.steps, initial=step, disable=not tc.progress, desc="dexgen train", dynamic_ncols=True)
    network.train()
    while step < tc.steps:
        batch = _normalized(batch_to_tensors(next(batches), config), normalizer)
        for group in optimizer.param_groups:
            group["lr"] = _lr(tc, step)
        losses = forward_module(batch["state"], batch["mode"], batch["keypoint_offsets"], batch["hand_q_target"],
                                nll_weight=tc.nll_weight, generator=generator)
        optimizer.zero_grad(set_to_none=True)
        losses["loss"].backward()
        if tc.grad_clip_norm:
            torch.nn.utils.clip_grad_norm_(network.parameters(), tc.grad_clip_norm)
        optimizer.step()
        step += 1
        _ema_update(ema_network, network, min(tc.ema_decay, (1.0 + step) / (10.0 + step)))
        last = {k: float(v.detach()) for k, v in losses.items()}
        if not math.isfinite(last["loss"]):
            raise FloatingPointError(f"non-finite training loss at step {step}: {last}")
        bar.update(1)
        if step % tc.log_every == 0 or step == tc.steps:
            bar.set_postfix({k: f"{v:.4f}" for k, v in last.items()})
            log.debug("step %d %s", step, last)
        if val_data is not None and (step % tc.val_every == 0 or step == tc.steps):
            val = validation_loss(ema_network, val_data, normalizer, max_batches=tc.val_batches,
                                  nll_weight=tc.nll_weight, seed=tc.seed)
            val_history.append((step, val))
            log.info("step %d: train loss %.4f, val loss (EMA) %.4f", step, last["loss"], val)
            network.train()
        if out is not None and (step % tc.checkpoint_every == 0 or step == tc.steps):
            save_checkpoint(out, network, normalizer, ema_network=ema_network, optimizer=optimizer, step=step,
                            data_manifest_hash=data_manifest_hash, train_config=_jsonable(tc))
    bar.close()
    network.eval()
    return TrainResult(step=step, network=network, ema_network=ema_network, normalizer=normalizer,
                       last_losses=last, val_history=val_history, checkpoint_dir=out)


@torch.no_grad()
def validation_loss(network: DexGenNetwork, data: Iterable[Mapping], normalizer: Normalizer, *,
                    max_batches: int = 8, nll_weight: float = 0.1, seed: int = 0) -> float:
    """Mean total loss over the first max_batches batches with fixed noise draws (comparable across calls)."""
    was_training = network.training
    network.eval()
    generator = torch.Generator().manual_seed(seed + 1)
    total, n = 0.0, 0
    for i, raw in enumerate(data):
        if i >= max_batches:
            break
        batch = _normalized(batch_to_tensors(raw, network.config), normalizer)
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
