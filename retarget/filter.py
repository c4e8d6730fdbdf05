"""A first-order low-pass (exponential) filter on the joint command, y ← y + α (x − y) per frame, with an optional
cap on the step."""

from __future__ import annotations

import numpy as np


def alpha_for_interval(alpha: float, dt_s: float, reference_dt_s: float) -> float:
    """The α that gives a filter tuned as `alpha` at frames `reference_dt_s` apart the same time constant at
    frames `dt_s` apart: 1 − α is the decay per frame, so it compounds with the interval."""
    return 1.0 - (1.0 - alpha) ** (dt_s / reference_dt_s)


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

    def __call__(self, x: np.ndarray, alpha: float | None = None, max_step: float | None = None) -> np.ndarray:
        """One frame; `alpha` overrides the configured α for it, and `max_step` caps each element's change (the
        state holds the capped value, so a long move is spread over frames rather than remembered as a lag)."""
        if self.state is None:
            self.state = np.array(x, dtype=np.float64)
        else:
            step = (self.alpha if alpha is None else alpha) * (x - self.state)
            if max_step is not None:
                step = np.clip(step, -max_step, max_step)
            self.state = self.state + step
        return self.state.copy()
