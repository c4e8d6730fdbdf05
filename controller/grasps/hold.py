"""Physics hold check: put a cached grasp in the World on a mocap wrist, squeeze, simulate, see whether it holds."""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from controller.world import PALM_UP_QUAT, World, WorldConfig, get_object
from controller.world.allegro import HAND_Q_LOWER, HAND_Q_UPPER
from controller.world.transforms import quat_multiply, quat_to_matrix

from .cache import GraspCache
from .config import HoldCheckConfig
from .grasp import SOURCE_NAMES, Grasp
from .hand_model import N_FINGERS, GraspKinematics, finger_joints
from .heuristic import random_quat

log = logging.getLogger(__name__)

# Joints whose positive direction closes the hand: the flexions of the long fingers (not their abduction j0)
# and all four thumb joints (rotation in, then its flexions).
CLOSING_DIRECTION = np.array([0.0, 1.0, 1.0, 1.0] * 3 + [1.0, 1.0, 1.0, 1.0])
_SQUEEZE_DAMPING_M = 0.01


def squeeze_targets(kin: GraspKinematics, grasp: Grasp, cfg: HoldCheckConfig) -> np.ndarray:
    """Joint targets a little "inside" the object so the PD presses: assigned tips aimed tip_squeeze_m along the
    inward contact normal (one damped pseudo-inverse step), other fingers closed by joint_squeeze_rad."""
    q = np.asarray(grasp.hand_q, dtype=float)
    target = q + cfg.joint_squeeze_rad * CLOSING_DIRECTION
    rot = quat_to_matrix(grasp.object_quat)
    for f in range(N_FINGERS):
        if not grasp.finger_mask[f]:
            continue
        sl = finger_joints(f)
        inward = -(rot @ grasp.contact_normals[f]) * cfg.tip_squeeze_m
        jac = kin.tip_jacobian(q, f)
        target[sl] = q[sl] + jac.T @ np.linalg.solve(jac @ jac.T + _SQUEEZE_DAMPING_M**2 * np.eye(3), inward)
    return np.clip(target, HAND_Q_LOWER, HAND_Q_UPPER)


class HoldChecker:
    """One World and one kinematic model for an object, reused across grasps."""

    def __init__(self, object_name: str, cfg: HoldCheckConfig | None = None) -> None:
        self.cfg = cfg or HoldCheckConfig()
        self.object_name = object_name
        self.world = World(WorldConfig(with_arm=False, object_name=object_name))
        self.kin = GraspKinematics(get_object(object_name), reach_cloud_size=0)  # only tip Jacobians needed

    def check(self, grasp: Grasp, wrist_quat: np.ndarray) -> tuple[bool, float, int]:
        """Simulate one grasp with the wrist at `wrist_quat`; (held, drift in m, fingertips touching)."""
        cfg, world = self.cfg, self.world
        wrist_pos = np.asarray(cfg.wrist_pos, dtype=float)
        obj_pos = wrist_pos + quat_to_matrix(wrist_quat) @ grasp.object_pos
        obj_quat = quat_multiply(wrist_quat, grasp.object_quat)
        world.reset(hand_q=grasp.hand_q, object_pose=(obj_pos, obj_quat), wrist_pose=(wrist_pos, wrist_quat))
        world.set_hand_target(squeeze_targets(self.kin, grasp, cfg))
        start = world.object_pose_in_hand()[0]
        world.step(cfg.duration_s)
        drift = float(np.linalg.norm(world.object_pose_in_hand()[0] - start))
        tips = int(sum(world.contacts_summary()["fingertip_contact"]))
        return (drift < cfg.max_drift_m and tips >= cfg.min_tips_touching), drift, tips

    def wrist_quat(self, rng: np.random.Generator) -> np.ndarray:
        if self.cfg.wrist_orientation == "random":
            return random_quat(rng)
        if self.cfg.wrist_orientation == "palm_up":
            return PALM_UP_QUAT.copy()
        raise ValueError(f"wrist_orientation must be 'random' or 'palm_up', got {self.cfg.wrist_orientation!r}")


def check_hold(cache: GraspCache, n: int | None = None, seed: int = 0, cfg: HoldCheckConfig | None = None) -> dict:
    """Simulate n randomly chosen cached grasps (all if n is None) and report the fraction still held.

    Returns {"n", "n_held", "fraction", "indices", "held", "drift_m", "tips_touching", "by_source", "config",
    "seconds"}; per-grasp lists follow `indices`.
    """
    checker = HoldChecker(cache.object_name, cfg)
    rng = np.random.default_rng(seed)
    total = len(cache)
    n = total if n is None else min(int(n), total)
    indices = np.sort(rng.choice(total, size=n, replace=False)) if n < total else np.arange(total)
    held, drift, tips = [], [], []
    t0 = time.perf_counter()
    for i in indices:
        h, d, t = checker.check(cache.grasp(int(i)), checker.wrist_quat(rng))
        held.append(h)
        drift.append(d)
        tips.append(t)
    held_arr = np.array(held, dtype=bool)
    by_source = {}
    for code, name in SOURCE_NAMES.items():
        sel = cache.source[indices] == code
        if sel.any():
            by_source[name] = {"n": int(sel.sum()), "fraction": float(held_arr[sel].mean())}
    result = {
        "object_name": cache.object_name,
        "n": int(n),
        "n_held": int(held_arr.sum()),
        "fraction": float(held_arr.mean()) if n else 0.0,
        "indices": indices.tolist(),
        "held": held_arr.tolist(),
        "drift_m": drift,
        "tips_touching": tips,
        "by_source": by_source,
        "config": dataclasses.asdict(checker.cfg),
        "seconds": time.perf_counter() - t0,
    }
    log.info("%s: %d/%d grasps held (%.0f%%) in %.1f s", cache.object_name, result["n_held"], n,
             100 * result["fraction"], result["seconds"])
    return result


def filter_by_hold(cache: GraspCache, seed: int = 0, cfg: HoldCheckConfig | None = None) -> GraspCache:
    """The cache with only the grasps that pass the physics hold check (every grasp is simulated once)."""
    result = check_hold(cache, None, seed, cfg)
    kept = cache.subset(np.asarray(result["indices"])[np.asarray(result["held"], dtype=bool)])
    kept.meta = dict(cache.meta)
    kept.meta["hold_check"] = {k: result[k] for k in ("n", "n_held", "fraction", "by_source", "config")}
    kept.meta["hold_check"]["seed"] = seed
    return kept
