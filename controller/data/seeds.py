"""Grasp seeds for exploration: (hand joints, joint targets, object pose in the hand), from a grasp cache or built here."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.world import HAND_Q_LOWER, HAND_Q_UPPER, World
from controller.world.allegro import PALM_CENTER_M, PALM_SIZE_M
from controller.world.transforms import axis_angle_to_quat, matrix_to_quat, quat_multiply, quat_to_matrix

from .held import HandObjectProbe, HeldTestConfig, grasp_ok

log = logging.getLogger(__name__)

# A power grasp that closes on a cube lying on the upturned palm (tests/controller/test_world_grasp.py).
POWER_GRASP_Q = np.array([0.0, 1.4, 0.8, 0.6] * 3 + [1.396, 0.6, 1.0, 1.0])
FLEXION_JOINTS = np.array([1, 2, 3, 5, 6, 7, 9, 10, 11, 13, 14, 15])  # the joints that close the hand


@dataclass
class GraspSeed:
    """One grasp to start a tree from; `hand_target` defaults to the joints plus a small squeeze."""

    hand_q: np.ndarray  # (16,)
    object_pos_in_hand: np.ndarray  # (3,) hand base frame
    object_quat_in_hand: np.ndarray  # (4,) wxyz
    hand_target: np.ndarray | None = None

    def target(self, squeeze_rad: float) -> np.ndarray:
        """Joint targets that press the fingers slightly into the object (a cache stores only positions)."""
        if self.hand_target is not None:
            return np.asarray(self.hand_target, dtype=float)
        q = np.asarray(self.hand_q, dtype=float).copy()
        q[FLEXION_JOINTS] += squeeze_rad
        return q


def load_grasp_cache(path: str | Path) -> list[GraspSeed]:
    """Seeds from a grasp-cache `.npz`: `hand_q` (N,16) and `object_pose_in_hand` (N,7 pos + wxyz).

    Also reads `dexgen grasps` caches (`object_pos` (N,3) + `object_quat` (N,4)), the alias `object_pose`, and an
    optional `hand_target` (N,16). ValueError names the file.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: np.asarray(z[k]) for k in z.files}
    except Exception as exc:  # zipfile / format errors all mean "not a usable cache"
        raise ValueError(f"{path}: cannot read grasp cache ({exc})") from exc
    q = arrays.get("hand_q")
    pose = arrays.get("object_pose_in_hand", arrays.get("object_pose"))
    if pose is None and "object_pos" in arrays and "object_quat" in arrays:  # a controller.grasps GraspCache
        pose = np.concatenate([arrays["object_pos"], arrays["object_quat"]], axis=-1)
    if q is None or pose is None:
        raise ValueError(f"{path}: grasp cache needs 'hand_q' and 'object_pose_in_hand', has {sorted(arrays)}")
    q, pose = np.asarray(q, dtype=float), np.asarray(pose, dtype=float)
    if q.ndim != 2 or q.shape[1] != 16 or pose.shape != (len(q), 7):
        raise ValueError(f"{path}: expected hand_q (N,16) and object_pose_in_hand (N,7), got {q.shape} and {pose.shape}")
    target = arrays.get("hand_target")
    seeds = []
    for i in range(len(q)):
        quat = pose[i, 3:] / np.linalg.norm(pose[i, 3:])
        seeds.append(GraspSeed(q[i], pose[i, :3], quat, None if target is None else np.asarray(target[i], float)))
    return seeds


def find_grasp_cache(cache_dir: str | Path | None, object_name: str) -> Path | None:
    """`<cache_dir>/<object_name>.npz` if it exists."""
    if not cache_dir:
        return None
    path = Path(cache_dir) / f"{object_name}.npz"
    return path if path.exists() else None


# Joint box for random precision (fingertip) grasps: fingers half flexed, thumb rotated in to oppose them.
_PINCH_LOW = np.array([-0.2, 0.5, 0.3, 0.2] * 3 + [1.0, 0.3, 0.2, 0.2])
_PINCH_HIGH = np.array([0.2, 1.3, 1.0, 0.9] * 3 + [1.45, 1.0, 1.0, 1.0])


def _wrap_try(world: World, rng: np.random.Generator, palm_face: float, radius: float) -> np.ndarray:
    """Object across the palm in front of it; a jittered, scaled power grasp closes over it."""
    world.reset(seed=int(rng.integers(2**31)))
    hand_pos, hand_quat = world.hand_base_pose()
    quat_in = quat_multiply(axis_angle_to_quat([1, 0, 0], rng.uniform(-0.5, 0.5)),
                            quat_multiply(axis_angle_to_quat([1, 0, 0], rng.uniform(-np.pi, np.pi)),
                                          axis_angle_to_quat([0, 0, 1], np.pi / 2)))
    pos_in = np.array([palm_face + radius + rng.uniform(0.0, 0.015), rng.uniform(-0.02, 0.02), rng.uniform(-0.07, 0.0)])
    world.reset(seed=int(rng.integers(2**31)),
                object_pose=(hand_pos + quat_to_matrix(hand_quat) @ pos_in, quat_multiply(hand_quat, quat_in)))
    target = POWER_GRASP_Q.copy()
    target[FLEXION_JOINTS[:9]] *= rng.uniform(0.8, 1.5)  # finger flexion scale: wrap small or large objects
    return target + rng.uniform(-0.1, 0.1, size=16)


def _pinch_try(world: World, rng: np.random.Generator, radius: float) -> np.ndarray | None:
    """Object centred between the thumb tip and the index/middle tips of a random precision grasp (by FK)."""
    for _ in range(50):  # rejection-sample a grasp whose tip gap fits the object
        q = rng.uniform(_PINCH_LOW, _PINCH_HIGH)
        tips = world.kinematics.keypoints(q)[4:]
        fingers = tips[:2].mean(axis=0)
        gap = fingers - tips[3]
        dist = float(np.linalg.norm(gap))
        if 2 * radius + 0.019 < dist < 2 * radius + 0.044:  # tip spheres are 12 mm: a little squeeze to 2 cm slack
            break
    else:
        return None
    y = gap / dist
    axis = np.cross(y, [1.0, 0, 0])
    axis /= np.linalg.norm(axis)
    quat_in = matrix_to_quat(np.stack([axis, y, np.cross(axis, y)], axis=1))  # long (x) axis across the pinch
    open_q = q.copy()
    open_q[FLEXION_JOINTS] -= 0.25  # start open so no finger is inside the object
    open_q = np.clip(open_q, HAND_Q_LOWER, HAND_Q_UPPER)
    world.reset(seed=int(rng.integers(2**31)), hand_q=open_q)
    hand_pos, hand_quat = world.hand_base_pose()
    center = (fingers + tips[3]) / 2
    world.reset(seed=int(rng.integers(2**31)), hand_q=open_q,
                object_pose=(hand_pos + quat_to_matrix(hand_quat) @ center, quat_multiply(hand_quat, quat_in)))
    q[FLEXION_JOINTS] += 0.15
    return q


def build_fallback_seeds(world: World, count: int, rng: np.random.Generator, max_tries: int | None = None) -> list[GraspSeed]:
    """Grasps made without a cache: place the object where the fingers can reach it, close in zero gravity (so it
    stays there), switch gravity on (palm up), keep what still holds after 0.3 s.

    Tries alternate between a power wrap (object across the palm) and a fingertip pinch (object between the thumb
    and index/middle tips of a random FK grasp); thin objects get more tries. A seed is kept if two fingertips, or a
    fingertip and the palm, touch the object. Its pose is in the hand frame, so it serves any wrist orientation (the
    tree start checks that it holds there).
    """


    probe = HandObjectProbe(world.model, world.data)
    held_cfg = HeldTestConfig()
    gravity = world.model.opt.gravity.copy()
    palm_face = PALM_CENTER_M[0] + PALM_SIZE_M[0] / 2
    half = world.object_spec.half_extents()
    radius = float(max(half[1], half[2]))  # across the palm, the object rests on its y/z extent
    thin = radius < 0.02
    max_tries = max_tries or (25 if thin else 10) * count
    seeds: list[GraspSeed] = []
    tries = 0
    try:
        for tries in range(1, max_tries + 1):
            target = _pinch_try(world, rng, radius) if tries % 2 == 0 else _wrap_try(world, rng, palm_face, radius)
            if target is None:
                continue
            target = world.set_hand_target(target)
            world.model.opt.gravity[:] = 0.0
            world.step(0.4)
            world.model.opt.gravity[:] = gravity
            world.step(0.3)
            bits, _ = probe.contact_bits()
            p, q = world.object_pose_in_hand()
            if grasp_ok(bits, held_cfg) and probe.palm_distance(p) < held_cfg.max_palm_distance_m:
                seeds.append(GraspSeed(world.hand_q, p, q, target))
                if len(seeds) >= count:
                    break
    finally:
        world.model.opt.gravity[:] = gravity
    if not seeds:
        log.warning("%s: no fallback grasp seed held after %d tries", world.cfg.object_name, tries)
    else:
        log.info("%s: %d fallback grasp seeds in %d tries", world.cfg.object_name, len(seeds), tries)
    return seeds


def save_grasp_cache(path: str | Path, seeds: list[GraspSeed]) -> None:
    """Write seeds in the grasp-cache format (atomically), so other workers of a job can reuse them."""
    import os

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    arrays = {
        "hand_q": np.array([s.hand_q for s in seeds], dtype=np.float64).reshape(-1, 16),
        "object_pose_in_hand": np.array([np.concatenate([s.object_pos_in_hand, s.object_quat_in_hand]) for s in seeds],
                                        dtype=np.float64).reshape(-1, 7),
        "hand_target": np.array([s.target(0.0) for s in seeds], dtype=np.float64).reshape(-1, 16),
    }
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, path)


__all__ = ["GraspSeed", "POWER_GRASP_Q", "build_fallback_seeds", "find_grasp_cache", "load_grasp_cache", "save_grasp_cache"]
