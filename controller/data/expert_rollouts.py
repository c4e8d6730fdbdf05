"""Goal-directed training rows: Anygrasp-to-Anygrasp episodes of an expert, with hold and slow segments.

Exploration rows are random safe perturbations; a prior trained on them alone learns to jiggle safely, not to go
anywhere. These rows carry purpose: each episode starts from a cached grasp and the expert moves the hand toward a
chain of goal grasps (the paper's data source, its RL experts, here the scripted expert or a trained PPO actor).
Styles switch every few seconds within an episode, so the data also holds still, slow and small-noise motion:

- ``expert``: the expert's joint targets;
- ``slow``: each step goes a random fraction U(0, 1) of the expert's step (the paper's slow policies);
- ``hold``: the current targets kept (settling, the operator pausing);
- ``jitter``: the expert plus U(±jitter_rad) per joint (states a little off the expert's path);
- ``recover``: a few steps of the expert plus U(±recover_noise_rad) (the evaluation's noisy operator), then a few
  clean expert steps, in turn. Only the clean steps become rows, so the prior learns the expert's motion from the
  states a noisy command leaves the hand in (a DAgger-style correction: the clean expert labels off-path states).

A row is (state at t, keypoint offsets x_{t+1} − x_t and x_{t+2} − x_t on the true keypoints, executed targets of
steps t and t+1), the exploration shards' schema. An episode that ends in a drop flags its last 2 s (the paper's
filter); the reader skips flagged rows.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from controller.vocabulary import MODE_DEFAULT
from controller.world import HAND_Q_LOWER, HAND_Q_UPPER
from controller.world.transforms import quat_to_matrix

from .shards import FIELDS

log = logging.getLogger(__name__)

STYLES: tuple[str, ...] = ("expert", "slow", "hold", "jitter", "recover")


@dataclass
class ExpertDataConfig:
    """What the expert episodes of one work unit look like."""

    expert: str = "scripted"  # "scripted", "mpc" (the MPC expert) or a folder with a trained ExpertPolicy
    rows_per_unit: int = 2000  # control steps simulated per work unit (≈ rows per shard before the drop filter)
    episode_len_s: float = 60.0
    wrist_orientation: str = "random"  # AnygraspConfig.wrist.orientation
    domain_randomization: bool = True
    style_weights: tuple[float, ...] = (0.55, 0.15, 0.15, 0.15, 0.0)  # per STYLES; a shorter tuple (older job
    # configs) gives the styles it leaves out weight 0
    segment_s: tuple[float, float] = (1.0, 4.0)  # a style lasts U(lo, hi) seconds
    jitter_rad: float = 0.05
    recover_noise_rad: float = 0.3  # the noisy phase of `recover`: U(±this) on every joint, as `dexgen eval noisy`
    recover_noisy_steps: tuple[int, int] = (1, 2)  # a noisy phase lasts U{lo..hi} control steps
    recover_clean_steps: tuple[int, int] = (2, 6)  # then a clean phase U{lo..hi} steps (its rows are kept)
    drop_filter_steps: int = 20  # 2 s at 10 Hz


def drop_filtered_rows(t: np.ndarray, n: int, drop_filter_steps: int) -> np.ndarray:
    """Rows (by step t) of an n-step episode that ended in a drop which the drop filter flags: those touching one of
    its last `drop_filter_steps` states (a row spans states t..t+2 of n + 1)."""
    return np.asarray(t) >= n - 1 - drop_filter_steps


def palm_class(wrist_quat: np.ndarray) -> int:
    """0 up, 1 side, 2 down (ORIENTATIONS order) from the palm normal (hand +x) against world z."""
    nz = float(quat_to_matrix(np.asarray(wrist_quat, dtype=float))[2, 0])
    return 0 if nz > 0.5 else (2 if nz < -0.5 else 1)


class StyleSchedule:
    """Piecewise-constant styles over control steps, drawn from `weights` with segment lengths in `segment_s`."""

    def __init__(self, cfg: ExpertDataConfig, rng: np.random.Generator, control_dt_s: float) -> None:
        w = np.asarray(cfg.style_weights, dtype=float)
        if w.ndim != 1 or not 1 <= len(w) <= len(STYLES) or np.any(w < 0) or w.sum() <= 0:
            raise ValueError(f"style_weights must be up to {len(STYLES)} non-negative weights for {STYLES}, got "
                             f"{cfg.style_weights}")
        w = np.concatenate([w, np.zeros(len(STYLES) - len(w))])
        self.p, self.cfg, self.rng, self.dt = w / w.sum(), cfg, rng, control_dt_s
        self.style, self._left = "expert", 0

    def next(self) -> str:
        if self._left <= 0:
            self.style = STYLES[int(self.rng.choice(len(STYLES), p=self.p))]
            lo, hi = self.cfg.segment_s
            self._left = max(1, round(self.rng.uniform(lo, hi) / self.dt))
        self._left -= 1
        return self.style


class RecoverPhases:
    """The noisy/clean turns of the `recover` style, one call per control step: True on a clean step."""

    def __init__(self, cfg: ExpertDataConfig, rng: np.random.Generator) -> None:
        for name in ("recover_noisy_steps", "recover_clean_steps"):
            lo, hi = getattr(cfg, name)
            if not 1 <= lo <= hi:
                raise ValueError(f"{name} must be 1 <= lo <= hi, got {getattr(cfg, name)}")
        self.cfg, self.rng = cfg, rng
        self.clean, self._left = True, 0

    def next(self) -> bool:
        if self._left <= 0:
            self.clean = not self.clean
            lo, hi = self.cfg.recover_clean_steps if self.clean else self.cfg.recover_noisy_steps
            self._left = int(self.rng.integers(lo, hi + 1))
        self._left -= 1
        return self.clean


def styled_targets(style: str, expert_targets: np.ndarray, current: np.ndarray, rng: np.random.Generator,
                   jitter_rad: float, noise_rad: float = 0.3) -> np.ndarray:
    """The joint targets a style commands, from the expert's and the current ones."""
    if style == "expert":
        q = expert_targets
    elif style == "slow":
        q = current + rng.uniform(0.0, 1.0) * (expert_targets - current)
    elif style == "hold":
        q = current
    elif style == "jitter":
        q = expert_targets + rng.uniform(-jitter_rad, jitter_rad, size=16)
    elif style == "recover":  # its noisy phase (a clean phase commands "expert")
        q = expert_targets + rng.uniform(-noise_rad, noise_rad, size=16)
    else:
        raise ValueError(f"unknown style {style!r}; known: {STYLES}")
    return np.clip(q, HAND_Q_LOWER, HAND_Q_UPPER)


class ExpertRecorder:
    """Runs expert episodes on one object and turns them into shard rows."""

    def __init__(self, object_name: str, cfg: ExpertDataConfig, grasp_cache_dir: str, seed: int = 0) -> None:
        # deferred: they pull in torch, which importing this module does not need
        from controller.experts.anygrasp_env import AnygraspTask
        from controller.experts.loading import grasp_cache, load_expert, task_config

        self.object_name, self.cfg = object_name, cfg
        self.cache = grasp_cache(object_name, grasp_cache_dir, seed)  # generated and saved there on first use
        self.expert = load_expert(cfg.expert, object_name)
        self._task_cfg = task_config(object_name, cfg.episode_len_s, cfg.domain_randomization,
                                     cfg.wrist_orientation, seed)
        self._task_cls = AnygraspTask

    def run(self, seed: int, tree_id: int, object_id: int, deadline: float | None = None) -> tuple[dict, dict]:
        """Episodes until `rows_per_unit` steps are simulated (or the deadline): (rows, stats)."""
        import time

        # deferred: it pulls in torch, which importing this module does not need
        from controller.experts.anygrasp_env import goal_features

        cfg = self.cfg
        rng = np.random.default_rng([seed, 11])
        task = self._task_cls(self._task_cfg, self.cache, seed=seed)
        self.expert.attach(task, seed=seed)  # a privileged expert (MPC) plans on this task's simulator state
        parts: list[dict] = []
        stats = {"episodes": 0, "steps": 0, "drops": 0, "goals": 0, **{f"style_{s}": 0 for s in STYLES}}
        while stats["steps"] < cfg.rows_per_unit and (deadline is None or time.monotonic() < deadline):
            task.reset()
            schedule = StyleSchedule(cfg, rng, task.cfg.control_dt_s)
            phases = RecoverPhases(cfg, rng)
            w = task.world
            hist, kp, tgt, wrist, obj = [w.history.flat().copy()], [w.kinematics.keypoints(w.hand_q)], [], [], []
            learn: list[bool] = []  # False on the noisy steps of `recover`: no row is made from them
            dropped = False
            while True:
                obs = w.history.flat()
                pos, quat = w.object_pose_in_hand()
                wrist.append(np.concatenate(w.hand_base_pose()))
                obj.append(np.concatenate([pos, quat]))
                style = schedule.next()
                stats[f"style_{style}"] += 1
                clean = phases.next() if style == "recover" else True
                learn.append(clean)
                q = styled_targets("expert" if style == "recover" and clean else style,
                                   self.expert.act(obs, goal_features(obs, pos, quat, *task.goal)),
                                   w.hand_target, rng, cfg.jitter_rad, cfg.recover_noise_rad)
                info = task.step_targets(q)
                tgt.append(w.hand_target.copy())  # what was executed (step_targets limits the step)
                hist.append(w.history.flat().copy())
                kp.append(w.kinematics.keypoints(w.hand_q))
                stats["steps"] += 1
                if info.dropped or info.timeout or stats["steps"] >= cfg.rows_per_unit:
                    dropped = bool(info.dropped)
                    break
            stats["episodes"] += 1
            stats["drops"] += int(dropped)
            stats["goals"] += task.goals_reached
            rows = self.episode_rows(np.array(hist), np.array(kp), np.array(tgt), np.array(wrist), np.array(obj),
                              dropped, tree_id, object_id, stats["episodes"], MODE_DEFAULT)
            clean_row = np.array(learn[:-1], bool) & np.array(learn[1:], bool)  # row t executes steps t and t+1
            stats["recover_noisy_rows"] = stats.get("recover_noisy_rows", 0) + int((~clean_row).sum())
            parts.append({k: v[clean_row] for k, v in rows.items()})
        rows = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]} if parts else _empty()
        return rows, stats

    def episode_rows(self, hist, kp, tgt, wrist, obj, dropped, tree_id, object_id, episode, mode) -> dict:
        """Rows t = 0..n−2 of one episode of n steps (hist/kp have n + 1 entries, tgt/wrist/obj n)."""
        n = len(tgt)
        t = np.arange(max(n - 1, 0))
        return {
            "state": hist[t].astype(np.float32),
            "mode": np.full(len(t), mode, np.int8),
            "keypoint_offsets": np.stack([kp[t + 1] - kp[t], kp[t + 2] - kp[t]], axis=1).astype(np.float32),
            "hand_q_target": np.stack([tgt[t], tgt[t + 1]], axis=1).astype(np.float32),
            "object_id": np.full(len(t), object_id, np.int16),
            "tree_id": np.full(len(t), tree_id, np.int64),
            "node_id": (episode * 100_000 + t + 2).astype(np.int32),
            "wrist_pose": wrist[t].astype(np.float32),
            "object_pose_in_hand": obj[t].astype(np.float32),
            "palm_orientation": np.array([palm_class(w[3:]) for w in wrist[t]], np.int8),
            "drop_flag": (dropped & drop_filtered_rows(t, n, self.cfg.drop_filter_steps)).astype(np.uint8),
        }


def _empty() -> dict:
    return {k: np.zeros((0, *shape), dtype) for k, (dtype, shape) in FIELDS.items()}
