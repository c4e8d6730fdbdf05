"""Suboptimal experts built from π_exp (the paper's simulated experiment): the plain expert, hold still, π_noisy and
π_slow. Each maps (proprioception, goal features, targets now applied) to commanded joint targets."""
from __future__ import annotations

from typing import Protocol

import numpy as np


class SuboptimalExpert(Protocol):
    def act(self, obs: np.ndarray, goal: np.ndarray, current_target: np.ndarray) -> np.ndarray:
        """(288,) proprioception, (25,) goal features, (16,) targets now applied -> (16,) commanded joint targets."""
        ...


class PlainExpert:
    """π_exp itself (the command of the α = 0 runs, where DexGen ignores it)."""

    def __init__(self, expert) -> None:
        self.expert = expert

    def act(self, obs: np.ndarray, goal: np.ndarray, current_target: np.ndarray) -> np.ndarray:
        return self.expert.act(obs, goal)


class HoldStill:
    """The *hold* reference: keep the joint targets now applied, whatever the task asks (no command at all)."""

    def act(self, obs: np.ndarray, goal: np.ndarray, current_target: np.ndarray) -> np.ndarray:
        return np.array(current_target, dtype=float)


class NoisyExpert:
    """π_noisy = π_exp + U(−a, a): uniform noise of half-width a (rad) on every joint target, drawn each step."""

    def __init__(self, expert, a_rad: float, rng: np.random.Generator) -> None:
        self.expert, self.a, self.rng = expert, float(a_rad), rng

    def act(self, obs: np.ndarray, goal: np.ndarray, current_target: np.ndarray) -> np.ndarray:
        return self.expert.act(obs, goal) + self.rng.uniform(-self.a, self.a, size=16)


class SlowExpert:
    """π_slow = U(0, a)·π_exp read on the expert's step: q̃ ← q̃ + u (π_exp(s) − q̃), one u ~ U(0, a) per step.

    The paper scales the expert's (relative) action; our experts output absolute joint targets, so the scaled thing is
    their change of the joint targets this step. a = 0 never moves the targets; a = 1 moves them at half speed on
    average (E[u] = a/2); a > 1 can overshoot the expert's step.
    """

    def __init__(self, expert, a: float, rng: np.random.Generator) -> None:
        self.expert, self.a, self.rng = expert, float(a), rng

    def act(self, obs: np.ndarray, goal: np.ndarray, current_target: np.ndarray) -> np.ndarray:
        target = self.expert.act(obs, goal)
        u = self.rng.uniform(0.0, self.a) if self.a > 0 else 0.0
        return current_target + u * (target - current_target)


SUBOPTIMAL_KINDS: dict[str, type] = {"noisy": NoisyExpert, "slow": SlowExpert}


def make_suboptimal(kind: str, expert, a: float, rng: np.random.Generator) -> SuboptimalExpert:
    try:
        return SUBOPTIMAL_KINDS[kind](expert, a, rng)
    except KeyError:
        raise ValueError(f"unknown suboptimal expert {kind!r}; known: {sorted(SUBOPTIMAL_KINDS)}") from None
