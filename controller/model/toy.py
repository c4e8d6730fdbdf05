"""A toy conditional distribution with known modes, for tests and sanity checks of the prior and of guidance."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from controller.world import HAND_Q_LOWER, HAND_Q_UPPER

from .config import DexGenConfig, config_by_name


@dataclass
class ToyMixture:
    """Δx = scale · (u_j + shift · s₀ · v) + noise, j uniform over `num_modes` fixed ±1 patterns u_j.

    The state s is standard normal in its first `state_dims` dimensions and zero elsewhere; only s₀ moves the mode
    centres (along a fixed ±1 direction v), s₁…s₁₅ are distractors that only enter q̃. Rows with mode 1 ("precision_rotation") only use centre 0. q̃ is a fixed linear
    map of (s, Δx) squashed into the joint limits, so the inverse dynamics has something exact to learn.
    """

    config: DexGenConfig
    num_modes: int = 3
    scale_m: float = 0.02
    shift: float = 0.5
    noise: float = 0.05
    special_mode_fraction: float = 0.2
    state_dims: int = 16
    seed: int = 0

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        d = self.config.offset_dim
        self.patterns = rng.choice([-1.0, 1.0], size=(self.num_modes, d))
        self.direction = rng.choice([-1.0, 1.0], size=d)
        self._w_state = rng.normal(0, 0.3, size=(16, 16))
        self._w_offsets = rng.normal(0, 0.3 / np.sqrt(d), size=(16, d))

    def centres(self, state: np.ndarray) -> np.ndarray:
        """(B, S) -> mode centres (B, M, T, K, 3) in metres."""
        cfg = self.config
        c = self.scale_m * (self.patterns[None] + self.shift * state[:, None, :1] * self.direction)
        return c.reshape(len(state), self.num_modes, cfg.horizon, cfg.num_keypoints, 3)

    def hand_q(self, state: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        mid, half = 0.5 * (HAND_Q_UPPER + HAND_Q_LOWER), 0.5 * (HAND_Q_UPPER - HAND_Q_LOWER)
        z = state[:, :16] @ self._w_state.T + (offsets.reshape(len(state), -1) / self.scale_m) @ self._w_offsets.T
        return mid + 0.8 * half * np.tanh(z)

    def sample(self, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        cfg = self.config
        state = np.zeros((n, cfg.state_dim), dtype=np.float32)
        state[:, :self.state_dims] = rng.standard_normal((n, self.state_dims))
        mode = (rng.random(n) < self.special_mode_fraction).astype(np.int64)
        which = np.where(mode == 1, 0, rng.integers(0, self.num_modes, size=n))
        centres = self.centres(state)[np.arange(n), which]
        offsets = centres + self.scale_m * self.noise * rng.standard_normal(centres.shape)
        return {"state": state, "mode": mode, "keypoint_offsets": offsets.astype(np.float32),
                "hand_q_target": self.hand_q(state, offsets).astype(np.float32), "which": which}


def train_toy_policy(steps: int = 800, batch_size: int = 256, lr: float = 3e-3, num_samples: int = 8192,
                     seed: int = 0, precision: str = "fp32"):
    """Train the `toy` config on ToyMixture for a few hundred steps (seconds on one core); returns (policy, toy, result).

    Results are cached per argument set, so tests in one process train once.
    """
    return _train_toy_cached(steps, batch_size, lr, num_samples, seed, precision)


@lru_cache(maxsize=4)
def _train_toy_cached(steps: int, batch_size: int, lr: float, num_samples: int, seed: int, precision: str):
    # deferred: they pull in torch, tqdm, which importing this module does not need
    from .data import InMemoryDataset
    from .train import TrainConfig, train

    cfg = config_by_name("toy")
    toy = ToyMixture(cfg, seed=seed)
    data = toy.sample(num_samples, np.random.default_rng(seed))
    data.pop("which")
    result = train(cfg, InMemoryDataset(data, batch_size=batch_size, seed=seed),
                   train_config=TrainConfig(steps=steps, lr=lr, warmup_steps=50, ema_decay=0.99, progress=False,
                                            seed=seed))
    return result.policy(seed=seed, precision=precision), toy, result
