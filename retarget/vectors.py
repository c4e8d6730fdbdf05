"""The vector loss terms: robot vectors as linear maps of site positions, and their targets from human keypoints."""

from __future__ import annotations

import numpy as np

from .config import WRIST, RetargetConfig


class VectorTerms:
    """r_v(q) = A_v · X(q) − t_v for the V configured vectors; X are the solver's site positions (S, 3).

    The human side is one matrix too: human vectors = B · keypoints (21, 3) → (V, 3). The wrist end of a
    wrist-to-site vector is a constant, folded into the target.

    With `pinch.open_length_only` every pinch vector gets a twin row (name + "/length") that matches only the
    length of the target (`length_rows`): the open hand's share of the pinch weight moves to the twin, the
    closing pinch's share stays on the vector row, so the blend stays continuous.
    """

    def __init__(self, config: RetargetConfig, site_index: dict[str, int]) -> None:
        vs = config.vectors
        V, S = len(vs), len(site_index)
        self.names = tuple(v.name for v in vs)
        self.A = np.zeros((V, S))
        self.B = np.zeros((V, 21))
        wrist_coef = np.zeros(V)
        self.base_weight = np.array([v.weight for v in vs])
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
        self.scale = config.scale
        self.pinch_rows = np.array([i for i, v in enumerate(vs) if v.pinch], dtype=np.intp)
        self.pinch = config.pinch
        if self.pinch.far_m <= self.pinch.near_m:
            raise ValueError("pinch.far_m must be larger than pinch.near_m")
        self.length_rows = np.zeros(V, dtype=bool)
        self.twin_rows = np.zeros(0, dtype=np.intp)
        if self.pinch.open_length_only and len(self.pinch_rows):
            if wrist_coef[self.pinch_rows].any():
                raise ValueError("a pinch vector matched by length needs site ends, not the wrist")
            rows = self.pinch_rows
            self.twin_rows = np.arange(V, V + len(rows), dtype=np.intp)
            self.names += tuple(f"{self.names[i]}/length" for i in rows)
            self.A = np.vstack([self.A, self.A[rows]])
            self.B = np.vstack([self.B, self.B[rows]])
            wrist_coef = np.concatenate([wrist_coef, np.zeros(len(rows))])
            self.base_weight = np.concatenate([self.base_weight, self.base_weight[rows]])
            self.length_rows = np.concatenate([self.length_rows, np.ones(len(rows), dtype=bool)])
        self._wrist_term = np.outer(wrist_coef, np.asarray(config.robot_wrist_m, dtype=np.float64))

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
            if len(self.twin_rows):  # the open share on the length twin (its target: the scaled human vector)
                w[self.twin_rows] = (1.0 - u) * w[self.twin_rows]
                w[self.pinch_rows] = u * p.near_weight
            else:
                w[self.pinch_rows] = (1.0 - u) * w[self.pinch_rows] + u * p.near_weight
        return t - self._wrist_term, w
