"""Choosing the human → robot scale and the robot point that stands for the human wrist from corresponding points."""

from __future__ import annotations

from typing import Sequence

import numpy as np


def fit_scale_and_wrist(human_points: np.ndarray, robot_points: np.ndarray,
                        scale_axes: Sequence[int] = (2,)) -> tuple[float, np.ndarray]:
    """Least squares s, c in robot ≈ s · human + c over corresponding points (N, 3), human points wrist-relative.

    The scale is fitted on `scale_axes` only (default z, along the straight fingers): the Allegro spreads its
    fingers twice as far apart as a human hand, but finger abduction is a joint, so the sideways spread is
    reached by the solver and should not inflate the scale (an isotropic fit gives ≈ 1.5 instead of ≈ 1.3 and
    leaves straight human fingers out of the robot's reach). The offset c then uses every axis.
    """
    h = np.asarray(human_points, dtype=np.float64)
    r = np.asarray(robot_points, dtype=np.float64)
    if h.shape != r.shape or h.ndim != 2 or h.shape[1] != 3 or len(h) < 2:
        raise ValueError(f"need matching (N>=2, 3) point arrays, got {h.shape} and {r.shape}")
    ax = list(scale_axes)
    hc = h[:, ax] - h[:, ax].mean(0)
    rc = r[:, ax] - r[:, ax].mean(0)
    scale = float((hc * rc).sum() / (hc * hc).sum())
    offset = (r - scale * h).mean(0)
    return scale, offset
