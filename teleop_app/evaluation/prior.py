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

from controller.data import ShardDataset
from controller.grasps.cache import SHIPPED_GRASP_DIR


@dataclass
class DiagnosticsConfig:
    data: str = "data/explore"  # dataset folder(s), comma-separated
    checkpoint: str = ""  # "" = the shipped default
    rows: int = 512
    guidance_strengths: tuple[float, ...] = (0.0, 0.05, 0.2, 1.0)
    ddim_steps: int = 10
    seed: int = 0
    batch: int = 128
    # > 0: also run the clean scripted expert this many episodes (object_name, random wrist, DR) and give the
    # inverse dynamics the motion each step really produced: how far its targets land from the expert's.
    expert_episodes: int = 0
    object_name: str = "cube_large"
    episode_len_s: float = 20.0
    grasp_cache_dir: str = SHIPPED_GRASP_DIR


def _rows(data: str, n: int, seed: int) -> dict[str, np.ndarray]:
    ds = ShardDataset(data, batch_size=n, shuffle=True, seed=seed, buffer_shards=8)
    batch = next(iter(ds))
    return {k: v[:n] for k, v in batch.items()}


def run_diagnostics(cfg: DiagnosticsConfig) -> dict:
    """{"data_motion_mm", "per_alpha": {α: {"sample_motion_mm", "to_command_mm", "q_error_rad"}}} on `rows` rows."""
    import torch

    # deferred: they pull in torch, tqdm, which importing this module does not need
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
    if cfg.expert_episodes > 0:
        out["expert_closed_loop"] = inverse_dynamics_on_expert(policy, cfg)
    return out


def inverse_dynamics_on_expert(policy, cfg: DiagnosticsConfig) -> dict:
    """The clean scripted expert in closed loop; at each step the inverse dynamics gets the state and the motion the
    expert's targets really produced (Δx₁, Δx₂ from the measured keypoints). Returns its joint-target error against
    the expert's targets (mean and p90 of the per-step mean |error|, rad) and the realized motion (mm)."""
    import torch

    # deferred: they pull in torch, which importing this module does not need
    from controller.experts.anygrasp_env import AnygraspTask, goal_features
    from controller.experts.loading import grasp_cache, load_expert, task_config

    expert = load_expert("scripted", cfg.object_name)
    cache = grasp_cache(cfg.object_name, cfg.grasp_cache_dir, cfg.seed)
    net, norm = policy.net, policy.normalizer
    errors, motion = [], []
    for ep in range(cfg.expert_episodes):
        seed = cfg.seed + ep
        task = AnygraspTask(task_config(cfg.object_name, cfg.episode_len_s, True, "random", seed), cache, seed=seed)
        task.reset()
        steps = []
        while True:
            w = task.world
            obs = w.history.flat()
            pos, quat = w.object_pose_in_hand()
            q = expert.act(obs, goal_features(obs, pos, quat, *task.goal))
            kp0 = w.keypoints()
            info = task.step_targets(q)
            steps.append((obs, q, kp0, w.keypoints()))
            if info.dropped or info.timeout:
                break
        for i in range(len(steps) - 1):
            obs, q, kp0, kp1 = steps[i]
            dx = np.stack([kp1 - kp0, steps[i + 1][3] - kp0]).astype(np.float32).reshape(1, -1)
            with torch.inference_mode():
                s = norm.normalize("state", torch.as_tensor(obs[None], dtype=torch.float32))
                x = norm.normalize("keypoint_offsets", torch.as_tensor(dx))
                q_id = norm.unnormalize("hand_q_target", net.inverse_dynamics.mean(s, x)).double().numpy()[0]
            errors.append(float(np.abs(q_id - q).mean()))
            motion.append(float(np.linalg.norm(kp1 - kp0, axis=-1).mean()))
    return {"steps": len(errors), "q_error_rad": float(np.mean(errors)) if errors else 0.0,
            "q_error_rad_p90": float(np.percentile(errors, 90)) if errors else 0.0,
            "realized_motion_mm": 1e3 * float(np.mean(motion)) if motion else 0.0}
