"""The vector loss terms: robot vectors as linear maps of site positions, and their targets from human keypoints."""

from __future__ import annotations

import numpy as np

from .config import WRIST, RetargetConfig


class VectorTerms:
    """r_v(q) = A_v · X(q) − t_v for the V configured vectors; X are the solver's site positions (S, 3).

    The human side is one matrix too: human vectors = B · keypoints (21, 3) → (V, 3). The wrist end of a
    wrist-to-site vector is a constant, folded into the target.
    """

    def __init__(self, config: RetargetConfig, site_index: dict[str, int]) -> None:
        vs = config.vectors
        V, S = len(vs), len(site_index)
        self.names = tuple(v.name for v in vs)
        self.A = np.zeros((V, S))
        self.B = np.zeros((V, 21))
        wrist_coef = np.zeros(V)
        for i, v in enumerate(vs):
            for end, sign in ((v.robot_to, 1.0), (v.robot_from, -1.0)):
                if end == WRIST:
                    wrist_coef[i] += sign
                else:
                    self.A[i, site_index[end]] += sign
            for idx in v.human_to:
                self.B[i, idx] += 1.0 / len(v.human_to)
            for idx in v.human_from:
                self.B[i, idx] -= 1.0 / len(v.human_from)
            if not self.A[i].any():
                raise ValueError(f"vector {v.name!r} has no robot site end")
        self._wrist_term = np.outer(wrist_coef, np.asarray(config.robot_wrist_m, dtype=np.float64))
        self.scale = config.scale
        self.base_weight = np.array([v.weight for v in vs])
        self.pinch_rows = np.array([i for i, v in enumerate(vs) if v.pinch], dtype=np.intp)
        self.pinch = config.pinch
        if self.pinch.far_m <= self.pinch.near_m:
            raise ValueError("pinch.far_m must be larger than pinch.near_m")

    def targets(self, human_keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Targets t (V, 3) for A·X (wrist constant included) and per-vector weights w (V,)."""
        t = self.scale * (self.B @ human_keypoints)
        w = self.base_weight.copy()
        if len(self.pinch_rows):
            p = self.pinch
            hv = t[self.pinch_rows] / self.scale
            d = np.sqrt((hv * hv).sum(1))
            # u = 1 at a pinch (d ≤ near), 0 when open (d ≥ far): target length and weight blend linearly.
            u = np.clip((p.far_m - d) / (p.far_m - p.near_m), 0.0, 1.0)
            length = (1.0 - u) * self.scale * d + u * p.target_m
            t[self.pinch_rows] = hv * (length / np.maximum(d, 1e-9))[:, None]
            w[self.pinch_rows] = (1.0 - u) * w[self.pinch_rows] + u * p.near_weight
        return t - self._wrist_term, w
