"""Open-loop diagnostics of a checkpoint on dataset rows: prior samples against the data, and guidance following.

- prior vs data: on held states, the size of the prior's sampled keypoint motion |Δx| (α = 0) against the size of
  the motion the data recorded there. A prior that samples much less motion than the data holds still; much more,
  it jiggles.
- following: guided by the row's own recorded Δx (a perfect command), how far the sample lands from it (mm) per α,
  and how far the inverse dynamics' joint targets land from the recorded ones (rad).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class DiagnosticsConfig:
    data: str = "data/explore"  # dataset folder(s), comma-separated
    checkpoint: str = ""  # "" = the shipped default
    rows: int = 512
    guidance_strengths: tuple[float, ...] = (0.0, 0.05, 0.2, 1.0)
    ddim_steps: int = 10
    seed: int = 0
    batch: int = 128


def _rows(data: str, n: int, seed: int) -> dict[str, np.ndarray]:
    from controller.data import ShardDataset

    ds = ShardDataset(data, batch_size=n, shuffle=True, seed=seed, buffer_shards=8)
    batch = next(iter(ds))
    return {k: v[:n] for k, v in batch.items()}


def run_diagnostics(cfg: DiagnosticsConfig) -> dict:
    """{"data_motion_mm", "per_alpha": {α: {"sample_motion_mm", "to_command_mm", "q_error_rad"}}} on `rows` rows."""
    import torch

    from controller.model import load_policy
    from controller.model.checkpoint import DEFAULT_CHECKPOINT_DIR

    torch.manual_seed(cfg.seed)
    policy = load_policy(cfg.checkpoint or DEFAULT_CHECKPOINT_DIR, seed=cfg.seed)
    rows = _rows(cfg.data, cfg.rows, cfg.seed)
    n = len(rows["mode"])
    modes = [int(m) for m in rows["mode"]]
    data_dx = rows["keypoint_offsets"].astype(np.float64)
    out = {"rows": n, "data_motion_mm": 1e3 * float(np.linalg.norm(data_dx, axis=-1).mean()),
           "data_motion_step1_mm": 1e3 * float(np.linalg.norm(data_dx[:, 0], axis=-1).mean()), "per_alpha": {}}
    for alpha in cfg.guidance_strengths:
        qs, dxs = [], []
        for i in range(0, n, cfg.batch):
            sl = slice(i, min(n, i + cfg.batch))
            q, dx = policy.sample(rows["state"][sl], modes[sl], data_dx[sl] if alpha > 0 else None, alpha,
                                  cfg.ddim_steps)
            qs.append(q)
            dxs.append(dx)
        q, dx = np.concatenate(qs), np.concatenate(dxs)
        out["per_alpha"][str(alpha)] = {
            "sample_motion_mm": 1e3 * float(np.linalg.norm(dx, axis=-1).mean()),
            "to_command_mm": 1e3 * float(np.linalg.norm(dx - data_dx, axis=-1).mean()),
            "q_error_rad": float(np.abs(q - rows["hand_q_target"]).mean()),
        }
    return out
