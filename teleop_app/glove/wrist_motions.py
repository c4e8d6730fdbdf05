"""Scripted wrist trajectories in the world frame (m, rotation matrices): palm up/down, forearm turning, reaching."""
from __future__ import annotations

from typing import Callable

import numpy as np

# A wrist motion maps (time s, origin m) to (position (3,), rotation (3, 3) of the wrist frame in the world).
WristMotion = Callable[[float, np.ndarray], tuple[np.ndarray, np.ndarray]]

# Columns are the wrist-frame axes (x palm normal, y thumb side, z fingers) in the world (z up, x forward).
PALM_DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # fingers forward, palm toward the table
PALM_UP = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])  # fingers forward, palm toward the ceiling


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _min_jerk(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def _hover(t: float) -> np.ndarray:
    """A held hand is never still: a slow ~1 cm sway (well below tremor frequencies)."""
    return np.array([0.006 * np.sin(2 * np.pi * 0.11 * t), 0.004 * np.sin(2 * np.pi * 0.07 * t + 1.0),
                     0.005 * np.sin(2 * np.pi * 0.13 * t + 2.0)])


def palm_down(t: float, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return origin + _hover(t), PALM_DOWN


def palm_up(t: float, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return origin + _hover(t), PALM_UP


def turning(t: float, origin: np.ndarray, period_s: float = 4.0, amplitude_rad: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Pronation/supination about the forearm (wrist z) axis from palm down, ±amplitude."""
    return origin + _hover(t), PALM_DOWN @ _rot_z(amplitude_rad * np.sin(2 * np.pi * t / period_s))


def reaching(t: float, origin: np.ndarray, period_s: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    """Reach 15 cm forward and 5 cm down with a minimum-jerk profile, pause, and come back."""
    u = (t % period_s) / period_s
    s = _min_jerk(u / 0.4) if u < 0.5 else 1.0 - _min_jerk((u - 0.5) / 0.4)
    return origin + s * np.array([0.15, 0.0, -0.05]) + 0.3 * _hover(t), PALM_DOWN


WRIST_MOTIONS: dict[str, WristMotion] = {
    "palm_down": palm_down,
    "palm_up": palm_up,
    "turning": turning,
    "reaching": reaching,
}
