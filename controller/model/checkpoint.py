"""Checkpoints: safetensors for weights, EMA weights and optimizer state, plus one JSON with everything else. No pickle."""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from .config import DexGenConfig
from .network import DexGenNetwork
from .normalizer import Normalizer
from .policy import DexGenPolicy

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
# The checkpoint that ships in the repository (made by `dexgen train`, see its MODEL_CARD.md).
DEFAULT_CHECKPOINT_DIR = Path(__file__).resolve().parents[1] / "checkpoints" / "default"
META_FILE = "checkpoint.json"
WEIGHTS_FILE = "weights.safetensors"
EMA_FILE = "ema.safetensors"
OPTIMIZER_FILE = "optimizer.safetensors"


@dataclass
class Checkpoint:
    """A checkpoint read back: config, normalizer, state dicts and training bookkeeping."""

    config: DexGenConfig
    normalizer: Normalizer
    weights: dict[str, torch.Tensor]
    ema_weights: dict[str, torch.Tensor] | None
    optimizer_state: dict | None
    step: int
    data_manifest_hash: str | None
    meta: dict = field(default_factory=dict)

    def network(self, use_ema: bool = True) -> DexGenNetwork:
        """A DexGenNetwork with the EMA weights (if stored and asked for) or the raw weights."""
        net = DexGenNetwork(self.config)
        weights = self.ema_weights if use_ema and self.ema_weights is not None else self.weights
        net.load_state_dict(weights)
        return net.eval()


def save_checkpoint(directory: str | os.PathLike, network: DexGenNetwork, normalizer: Normalizer, *,
                    ema_network: DexGenNetwork | None = None, optimizer: torch.optim.Optimizer | None = None,
                    step: int = 0, data_manifest_hash: str | None = None, train_config: dict | None = None,
                    extra: dict | None = None) -> Path:
    """Write the checkpoint files into `directory`; the JSON goes last, so its presence marks a complete write."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    _atomic_save(_state_dict(network), out / WEIGHTS_FILE)
    if ema_network is not None:
        _atomic_save(_state_dict(ema_network), out / EMA_FILE)
    optimizer_groups = None
    if optimizer is not None:
        tensors, optimizer_groups = _flatten_optimizer(optimizer.state_dict())
        _atomic_save(tensors, out / OPTIMIZER_FILE)
    meta = {
        "schema_version": SCHEMA_VERSION,
        "kind": "dexgen",
        "config": network.config.to_dict(),
        "normalizer": normalizer.to_json(),
        "step": int(step),
        "data_manifest_hash": data_manifest_hash,
        "files": {"weights": WEIGHTS_FILE, "ema": EMA_FILE if ema_network is not None else None,
                  "optimizer": OPTIMIZER_FILE if optimizer is not None else None},
        "optimizer_param_groups": optimizer_groups,
        "train_config": train_config,
        "extra": extra or {},
    }
    tmp = out / (META_FILE + ".tmp")
    tmp.write_text(json.dumps(meta, indent=1))
    os.replace(tmp, out / META_FILE)
    log.info("saved checkpoint step %d to %s", step, out)
    return out


def load_checkpoint(directory: str | os.PathLike) -> Checkpoint:
    """Read a checkpoint directory written by save_checkpoint; ValueError on a missing file or wrong schema."""
    d = Path(directory)
    meta_path = d / META_FILE
    if not meta_path.is_file():
        raise ValueError(f"no {META_FILE} in {d}")
    meta = json.loads(meta_path.read_text())
    if meta.get("schema_version") != SCHEMA_VERSION or meta.get("kind") != "dexgen":
        raise ValueError(f"{meta_path}: unsupported checkpoint (schema {meta.get('schema_version')}, "
                         f"expected {SCHEMA_VERSION})")
    files = meta["files"]
    weights = load_file(str(d / files["weights"]))
    ema = load_file(str(d / files["ema"])) if files.get("ema") else None
    optimizer_state = None
    if files.get("optimizer"):
        optimizer_state = _unflatten_optimizer(load_file(str(d / files["optimizer"])), meta["optimizer_param_groups"])
    return Checkpoint(
        config=DexGenConfig.from_dict(meta["config"]),
        normalizer=Normalizer.from_json(meta["normalizer"]),
        weights=weights, ema_weights=ema, optimizer_state=optimizer_state, step=int(meta["step"]),
        data_manifest_hash=meta.get("data_manifest_hash"), meta=meta,
    )


def load_policy(directory: str | os.PathLike, *, use_ema: bool = True, precision: str = "fp32",
                seed: int | None = None, guidance_schedule: str = "variance", guidance_norm: str = "none",
                command_horizon: int = 0):
    """The deployable DexGenPolicy from a checkpoint directory (EMA weights by default); the guidance settings are
    DexGenPolicy's."""
    ckpt = load_checkpoint(directory)
    return DexGenPolicy(ckpt.network(use_ema=use_ema), ckpt.normalizer, precision=precision, seed=seed,
                        guidance_schedule=guidance_schedule, guidance_norm=guidance_norm,
                        command_horizon=command_horizon)


def _state_dict(network: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().contiguous() for k, v in network.state_dict().items()}


def _atomic_save(tensors: dict[str, torch.Tensor], path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file(tensors, str(tmp))
    os.replace(tmp, path)


def _flatten_optimizer(state_dict: dict) -> tuple[dict[str, torch.Tensor], list[dict]]:
    """torch optimizer state -> flat tensors "state.<param>.<key>" (+ JSON-able param groups)."""
    tensors: dict[str, torch.Tensor] = {}
    for pid, pstate in state_dict["state"].items():
        for key, value in pstate.items():
            t = value if isinstance(value, torch.Tensor) else torch.tensor(value)
            tensors[f"state.{pid}.{key}"] = t.detach().cpu().contiguous()
    groups = [{k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()} for g in state_dict["param_groups"]]
    return tensors, groups


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], groups: list[dict]) -> dict:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        _, pid, key = name.split(".", 2)
        state.setdefault(int(pid), {})[key] = value
    param_groups = [{k: (tuple(v) if k == "betas" else v) for k, v in g.items()} for g in groups]
    return {"state": state, "param_groups": param_groups}


def export_checkpoint(src: str | os.PathLike, dst: str | os.PathLike, *, use_ema: bool = True,
                      extra: dict | None = None) -> Path:
    """A deployable copy of a training checkpoint: one set of weights (EMA by default), no optimizer state.

    This is what ships in the repository: a third of the training checkpoint's size, same config, normalizer and
    data manifest hash; `extra` records where it came from.
    """
    ckpt = load_checkpoint(src)
    net = ckpt.network(use_ema=use_ema)
    info = {"exported_from_step": ckpt.step, "weights": "ema" if use_ema and ckpt.ema_weights is not None else "raw",
            "train_extra": {k: v for k, v in ckpt.meta.get("extra", {}).items() if k in ("transitions_seen",
                                                                                        "world_size")},
            **(extra or {})}
    return save_checkpoint(dst, net, ckpt.normalizer, step=ckpt.step, data_manifest_hash=ckpt.data_manifest_hash,
                           train_config=ckpt.meta.get("train_config"), extra=info)
