"""Experts for the pretraining data: the Anygrasp-to-Anygrasp task, its reward, PPO, pi_exp, a scripted expert, styles."""

# What the CLI, the docs and the tests import from the package; the rest is imported from its module.
from .anygrasp_env import ACTOR_OBS_DIM, AnygraspConfig, AnygraspEnv, AnygraspTask, WristConfig, goal_features
from .policy import ExpertPolicy, ScriptedExpert, default_cache, evaluate
from .ppo import PPO, PPO_CONFIGS, cpu_config, gae, paper_config, train
from .rewards import RewardConfig, goal_reward, regularization_reward, style_reward
from .styles import STYLES, get_style

__all__ = [
    "ACTOR_OBS_DIM", "AnygraspConfig", "AnygraspEnv", "AnygraspTask", "ExpertPolicy", "PPO", "PPO_CONFIGS",
    "RewardConfig", "STYLES", "ScriptedExpert", "WristConfig", "cpu_config", "default_cache", "evaluate", "gae",
    "get_style", "goal_features", "goal_reward", "paper_config", "regularization_reward", "style_reward", "train",
]
