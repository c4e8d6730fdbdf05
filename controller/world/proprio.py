"""Proprioception history: the last H steps of keypoints, joint positions, joint targets and control error."""

from __future__ import annotations

from collections import deque

import numpy as np

from .allegro import NUM_KEYPOINTS

PROPRIO_FIELDS: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("keypoints", (NUM_KEYPOINTS, 3)),
    ("hand_q", (16,)),
    ("hand_target", (16,)),
    ("control_error", (16,)),  # hand_target − hand_q
)
PROPRIO_STEP_DIM = sum(int(np.prod(shape)) for _, shape in PROPRIO_FIELDS)  # 72


class ProprioHistory:
    """A fixed-length history, oldest first; filled with the first observation on reset (no zero padding)."""

    def __init__(self, history_len: int = 4) -> None:
        if history_len < 1:
            raise ValueError("history_len must be >= 1")
        self.history_len = history_len
        self._steps: deque[dict[str, np.ndarray]] = deque(maxlen=history_len)

    @property
    def dim(self) -> int:
        """Length of `flat()`: history_len × 72."""
        return self.history_len * PROPRIO_STEP_DIM

    def reset(self, obs: dict) -> None:
        """Forget the past and repeat `obs` over the whole history."""
        self._steps.clear()
        step = self._take(obs)
        for _ in range(self.history_len):
            self._steps.append(step)

    def push(self, obs: dict) -> None:
        """Append the newest observation (drops the oldest)."""
        if not self._steps:
            self.reset(obs)
        else:
            self._steps.append(self._take(obs))

    def as_dict(self) -> dict[str, np.ndarray]:
        """Each field stacked over time: keypoints (H, 8, 3), the others (H, 16)."""
        self._require()
        return {name: np.stack([s[name] for s in self._steps]) for name, _ in PROPRIO_FIELDS}

    def flat(self) -> np.ndarray:
        """(H × 72,) float32: per step [keypoints (24), hand_q, hand_target, control_error], oldest step first."""
        self._require()
        return np.concatenate([s[name].ravel() for s in self._steps for name, _ in PROPRIO_FIELDS]).astype(np.float32)

    def _require(self) -> None:
        if not self._steps:
            raise RuntimeError("ProprioHistory is empty: call reset(obs) first")

    @staticmethod
    def _take(obs: dict) -> dict[str, np.ndarray]:
        step = {}
        for name, shape in PROPRIO_FIELDS:
            value = np.asarray(obs[name], dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {value.shape}")
            step[name] = value.copy()
        return step
