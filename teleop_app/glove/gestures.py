"""The synthetic gesture library: hand poses and in-hand motions as joint-angle trajectories (JOINT_NAMES, rad)."""
from __future__ import annotations

from typing import Callable

import numpy as np

from teleop_app.glove.hand_model import JOINT_NAMES

# A gesture maps time since its start (s) to 20 joint angles; static poses ignore the time.
Gesture = Callable[[float], np.ndarray]


# Keyframes tuned against HandModel(): pinch leaves ~7 mm between thumb and index tips, tripod ~1.5/2.5 cm
# to the index/middle tips, power grasp wraps the fingertips ~4.5 cm from the palm centre (a ~4 cm handle),
# the cube grasp holds thumb and index/middle tips ~5.5 cm apart.
_POSE_NAMES = ("open", "power_grasp", "precision_pinch", "tripod", "release", "cube_grasp")
# One row a joint (JOINT_NAMES order), one column a pose (_POSE_NAMES order), rad.
_KEYFRAMES: dict[str, tuple[float, ...]] = {
    #                   open  power  pinch  tripod  release  cube
    "thumb_cmc_flex":  (0.00,  0.70,  0.51,   0.63,   -0.20, 0.49),
    "thumb_cmc_abd":   (0.15,  0.80,  0.48,   0.44,    0.30, 0.77),
    "thumb_mcp_flex":  (0.10,  0.50,  0.11,   0.11,    0.00, 0.12),
    "thumb_ip_flex":   (0.10,  0.50,  0.19,   0.16,    0.00, 0.18),
    "index_mcp_abd":   (0.00,  0.00,  0.00,  -0.05,    0.12, 0.00),
    "index_mcp_flex":  (0.05,  1.25,  0.60,   0.55,   -0.10, 0.55),
    "index_pip_flex":  (0.10,  1.45,  0.70,   0.60,    0.00, 0.35),
    "index_dip_flex":  (0.05,  0.90,  0.35,   0.30,    0.00, 0.20),
    "middle_mcp_abd":  (0.00,  0.00,  0.00,   0.08,    0.00, 0.00),
    "middle_mcp_flex": (0.05,  1.30,  0.30,   0.60,   -0.10, 0.60),
    "middle_pip_flex": (0.10,  1.45,  0.30,   0.60,    0.00, 0.35),
    "middle_dip_flex": (0.05,  0.90,  0.20,   0.30,    0.00, 0.20),
    "ring_mcp_abd":    (0.00,  0.00,  0.00,   0.00,   -0.10, 0.00),
    "ring_mcp_flex":   (0.05,  1.30,  0.25,   0.90,   -0.10, 0.70),
    "ring_pip_flex":   (0.10,  1.45,  0.30,   1.10,    0.00, 0.40),
    "ring_dip_flex":   (0.05,  0.90,  0.20,   0.60,    0.00, 0.25),
    "little_mcp_abd":  (0.00,  0.00,  0.00,   0.00,   -0.20, 0.00),
    "little_mcp_flex": (0.05,  1.30,  0.20,   0.90,   -0.10, 0.90),
    "little_pip_flex": (0.10,  1.40,  0.30,   1.10,    0.00, 0.90),
    "little_dip_flex": (0.05,  0.90,  0.20,   0.60,    0.00, 0.50),
}
assert tuple(_KEYFRAMES) == JOINT_NAMES
POSES: dict[str, np.ndarray] = {
    name: np.array(column) for name, column in zip(_POSE_NAMES, np.array(list(_KEYFRAMES.values())).T)
}

_IDX = {"index": 4, "middle": 8, "ring": 12}


def _bump(phase: float) -> float:
    """sin² window on [0, 1): zero with zero slope at both ends, so a finger lifts and lands smoothly."""
    return float(np.sin(np.pi * phase) ** 2) if 0.0 <= phase < 1.0 else 0.0


def finger_gaiting(t: float, period_s: float = 2.4) -> np.ndarray:
    """Hold a cube with thumb and fingers and lift/replace index, middle, ring in turn (a gait cycle per period)."""
    q = POSES["cube_grasp"].copy()
    slot = period_s / 3.0
    for n, name in enumerate(("index", "middle", "ring")):
        # Each finger is in the air for 70 % of its slot; the others keep the grasp.
        b = _bump(((t - n * slot) % period_s) / (0.7 * slot))
        j = _IDX[name]
        q[j] += 0.12 * b * np.sin(np.pi * ((t % period_s) / period_s))  # lands a little to the side: regrasp
        q[j + 1] -= 0.45 * b
        q[j + 2] -= 0.30 * b
        q[j + 3] -= 0.15 * b
    q[2] += 0.05 * np.sin(2 * np.pi * t / period_s)  # the thumb compensates a little
    return q


def rolling(t: float, period_s: float = 2.0) -> np.ndarray:
    """Roll an object between thumb and index/middle: the thumb and the fingers slide in antiphase."""
    q = POSES["cube_grasp"].copy()
    s = np.sin(2 * np.pi * t / period_s)
    q[0] += 0.22 * s  # thumb sweeps across ...
    q[2] += 0.15 * s
    q[3] += 0.10 * s
    for name in ("index", "middle"):
        j = _IDX[name]
        q[j + 1] -= 0.20 * s  # ... while the fingers sweep the other way
        q[j + 2] += 0.18 * s
        q[j + 3] += 0.08 * s
    return q


def _static(q: np.ndarray) -> Gesture:
    return lambda t: q.copy()


GESTURES: dict[str, Gesture] = {
    **{name: _static(q) for name, q in POSES.items()},
    "finger_gaiting": finger_gaiting,
    "rolling": rolling,
}
