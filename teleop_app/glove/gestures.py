"""The synthetic gesture library: hand poses and in-hand motions as joint-angle trajectories (JOINT_NAMES, rad)."""
from __future__ import annotations

from typing import Callable

import numpy as np

from teleop_app.glove.hand_model import NUM_JOINTS

# A gesture maps time since its start (s) to 20 joint angles; static poses ignore the time.
Gesture = Callable[[float], np.ndarray]


def _pose(thumb: tuple[float, ...], *fingers: tuple[float, ...]) -> np.ndarray:
    """Thumb (cmc_flex, cmc_abd, mcp, ip) then index..little (mcp_abd, mcp, pip, dip)."""
    q = np.array([*thumb, *(v for f in fingers for v in f)], dtype=np.float64)
    assert q.shape == (NUM_JOINTS,)
    return q


# Keyframes tuned against HandModel(): pinch leaves ~7 mm between thumb and index tips, tripod ~1.5/2.5 cm
# to the index/middle tips, power grasp wraps the fingertips ~4.5 cm from the palm centre (a ~4 cm handle),
# the cube grasp holds thumb and index/middle tips ~5.5 cm apart.
OPEN = _pose(
    (0.0, 0.15, 0.1, 0.1),
    (0.0, 0.05, 0.1, 0.05),
    (0.0, 0.05, 0.1, 0.05),
    (0.0, 0.05, 0.1, 0.05),
    (0.0, 0.05, 0.1, 0.05),
)
RELEASE = _pose(
    (-0.2, 0.3, 0.0, 0.0),
    (0.12, -0.1, 0.0, 0.0),
    (0.0, -0.1, 0.0, 0.0),
    (-0.1, -0.1, 0.0, 0.0),
    (-0.2, -0.1, 0.0, 0.0),
)
POWER_GRASP = _pose(
    (0.7, 0.8, 0.5, 0.5),
    (0.0, 1.25, 1.45, 0.9),
    (0.0, 1.3, 1.45, 0.9),
    (0.0, 1.3, 1.45, 0.9),
    (0.0, 1.3, 1.4, 0.9),
)
PRECISION_PINCH = _pose(
    (0.51, 0.48, 0.11, 0.19),
    (0.0, 0.6, 0.7, 0.35),
    (0.0, 0.3, 0.3, 0.2),
    (0.0, 0.25, 0.3, 0.2),
    (0.0, 0.2, 0.3, 0.2),
)
TRIPOD = _pose(
    (0.63, 0.44, 0.11, 0.16),
    (-0.05, 0.55, 0.6, 0.3),
    (0.08, 0.6, 0.6, 0.3),
    (0.0, 0.9, 1.1, 0.6),
    (0.0, 0.9, 1.1, 0.6),
)
CUBE_GRASP = _pose(
    (0.49, 0.77, 0.12, 0.18),
    (0.0, 0.55, 0.35, 0.2),
    (0.0, 0.6, 0.35, 0.2),
    (0.0, 0.7, 0.4, 0.25),
    (0.0, 0.9, 0.9, 0.5),
)

_IDX = {"index": 4, "middle": 8, "ring": 12}


def _bump(phase: float) -> float:
    """sin² window on [0, 1): zero with zero slope at both ends, so a finger lifts and lands smoothly."""
    return float(np.sin(np.pi * phase) ** 2) if 0.0 <= phase < 1.0 else 0.0


def finger_gaiting(t: float, period_s: float = 2.4) -> np.ndarray:
    """Hold a cube with thumb and fingers and lift/replace index, middle, ring in turn (a gait cycle per period)."""
    q = CUBE_GRASP.copy()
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
    q = CUBE_GRASP.copy()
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
    "open": _static(OPEN),
    "power_grasp": _static(POWER_GRASP),
    "precision_pinch": _static(PRECISION_PINCH),
    "tripod": _static(TRIPOD),
    "release": _static(RELEASE),
    "cube_grasp": _static(CUBE_GRASP),
    "finger_gaiting": finger_gaiting,
    "rolling": rolling,
}
