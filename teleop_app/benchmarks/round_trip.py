"""`dexgen bench round_trip`: robot q → synthetic human hand → retarget → robot, fingertip error in mm.

Two pose sets: the poses the retargeter makes of the sample glove streams (poses a human hand asks for), and
uniformly random Allegro poses (many have no human hand, so their error is an upper bound, not a goal). The human
hand for each robot pose is the one `InverseRetargeter` finds; the retargeter then gets that hand for a few frames
(warm-started solves settle) and its fingertips are compared with the robot pose's.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from teleop_app.benchmarks import with_targets
from teleop_app.benchmarks.glove_streams import sample_glove_streams

log = logging.getLogger(__name__)

SETTLE_FRAMES = 10  # a held hand: frames for the warm-started solve to settle
TIP_SLICE = slice(4, 8)  # fingertip keypoints in KEYPOINT_NAMES order (the first four are the link keypoints)


def tip_errors_mm(poses: np.ndarray) -> np.ndarray:
    """(N, 4) fingertip errors in mm of the round trip of each robot pose."""
    # deferred: they pull in mujoco, which importing this module does not need
    from controller.world import HandKinematics
    from retarget import RetargetConfig, Retargeter
    from teleop_app.tasks.operator import InverseConfig, InverseRetargeter

    cfg = RetargetConfig.load("allegro_right").replace(lowpass_alpha=1.0)
    inv, fk = InverseRetargeter(cfg=InverseConfig(feedback_rounds=0)), HandKinematics()
    errors = []
    for q in poses:
        kp_human = inv.hand.forward(inv.solve(q))
        rt = Retargeter(cfg)
        for _ in range(SETTLE_FRAMES):
            res = rt.retarget(kp_human)
        errors.append(np.linalg.norm(res.robot_keypoints[TIP_SLICE] - fk.keypoints(q)[TIP_SLICE], axis=1))
    return 1000.0 * np.array(errors)


def _summary(errors_mm: np.ndarray) -> dict:
    flat = errors_mm.ravel()
    return {"poses": int(errors_mm.shape[0]), "median_mm": round(float(np.median(flat)), 2),
            "p90_mm": round(float(np.percentile(flat, 90)), 2), "max_mm": round(float(flat.max()), 2),
            "median_mm_per_finger": [round(float(v), 2) for v in np.median(errors_mm, axis=0)]}


def stream_poses(streams: list[np.ndarray], every: int = 40) -> np.ndarray:
    """Robot poses the retargeter makes of every `every`-th frame of each glove keypoint stream (N, 21, 3)."""
    # deferred: it pulls in mujoco, which importing this module does not need
    from retarget import RetargetConfig, Retargeter

    cfg = RetargetConfig.load("allegro_right").replace(lowpass_alpha=1.0)
    poses = []
    for frames in streams:
        rt = Retargeter(cfg)
        qs = [rt.retarget(np.asarray(f)).q.copy() for f in frames]
        poses.extend(qs[::every])
    return np.array(poses)


@dataclass
class Config:
    n_random: int = 100  # random Allegro poses
    every: int = 40  # every n-th frame of the sample streams
    seed: int = 0
    SHORT: ClassVar[dict] = {}  # under `dexgen bench all`: the same


def run(cfg: Config) -> dict:
    """Round-trip fingertip errors on the sample recordings' poses and on random poses. No stated target (the test
    of record asserts the streams' median <= 5 mm)."""
    return with_targets(measure(sample_glove_streams(), cfg.n_random, cfg.every, cfg.seed), {})


def measure(streams: list[np.ndarray], n_random: int = 100, every: int = 40, seed: int = 0) -> dict:
    """Round-trip fingertip errors on the sample streams' poses and on `n_random` random poses."""
    # deferred: it pulls in mujoco, which importing this module does not need
    from controller.world import HAND_Q_LOWER, HAND_Q_UPPER

    t0 = time.perf_counter()
    on_streams = _summary(tip_errors_mm(stream_poses(streams, every)))
    rng = np.random.default_rng(seed)
    random_poses = rng.uniform(HAND_Q_LOWER, HAND_Q_UPPER, size=(n_random, 16))
    on_random = _summary(tip_errors_mm(random_poses)) if n_random else None
    result = {"streams": on_streams, "random": on_random, "every_nth_frame": every, "seconds": round(time.perf_counter() - t0, 1)}
    log.info("round trip: %s", result)
    return result
