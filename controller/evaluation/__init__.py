"""Evaluation of DexGen in simulation: suboptimal experts with and without the controller."""
from .noisy import NoisyEvalConfig, run_noisy_eval

__all__ = ["NoisyEvalConfig", "run_noisy_eval"]
