"""One grasp: hand q, object pose in the hand base frame, and which finger touches where (object frame)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SOURCE_HEURISTIC = 0
SOURCE_RRT = 1
SOURCE_NAMES = {SOURCE_HEURISTIC: "heuristic", SOURCE_RRT: "rrt"}


@dataclass
class Grasp:
    """Per-finger arrays use finger order index, middle, ring, thumb; rows of unassigned fingers are NaN."""

    hand_q: np.ndarray  # (16,)
    object_pos: np.ndarray  # (3,) in the hand base frame
    object_quat: np.ndarray  # (4,) w, x, y, z, hand base frame
    contact_points: np.ndarray  # (4, 3) object frame
    contact_normals: np.ndarray  # (4, 3) object frame, outward
    finger_mask: np.ndarray  # (4,) bool: the finger assignment
    nfo_residual: float  # GraspAnalysis' F_min
    source: int = SOURCE_HEURISTIC


def count(stats: dict | None, key: str) -> None:
    """Tally why candidates were rejected (stats is the generator's dict; None skips it)."""
    if stats is not None:
        stats[key] = stats.get(key, 0) + 1
