"""Evaluation of DexGen in simulation: suboptimal experts with and without the controller."""
from .noisy import NoisyEvalConfig, run_noisy_eval
from .rollout import NoisyExpert, PlainExpert, SlowExpert, make_suboptimal, run_trial
from .sim import SimEvalConfig, run_sim_eval

__all__ = ["NoisyEvalConfig", "NoisyExpert", "PlainExpert", "SimEvalConfig", "SlowExpert", "make_suboptimal",
           "run_noisy_eval", "run_sim_eval", "run_trial"]
