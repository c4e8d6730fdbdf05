"""A first-order low-pass (exponential) filter on the joint command: y ← y + α (x − y) per frame."""

from __future__ import annotations

import numpy as np


class LowPassFilter:
    """α = 1 passes the input through; smaller α smooths more (time constant ≈ (1 − α)/α frames)."""

    def __init__(self, alpha: float) -> None:
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"low-pass alpha must be in (0, 1], got {alpha}")
        self.alpha = float(alpha)
        self.state: np.ndarray | None = None

    def reset(self, value: np.ndarray | None = None) -> None:
        """Forget the history; the next input passes unchanged unless `value` seeds the state."""
        self.state = None if value is None else np.array(value, dtype=np.float64)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.state is None:
            self.state = np.array(x, dtype=np.float64)
        else:
            self.state = self.state + self.alpha * (x - self.state)
        return self.state.copy()
