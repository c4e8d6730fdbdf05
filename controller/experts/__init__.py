"""Experts for the pretraining data: the Anygrasp-to-Anygrasp task, its reward, PPO, pi_exp, a scripted expert, styles."""

from .anygrasp_env import (
                           ACTOR_OBS_DIM,
                           GOAL_DIM,
                           PROPRIO_DIM,
                           AnygraspConfig,
                           AnygraspEnv,
                           AnygraspTask,
                           EnvStep,
                           GoalConfig,
                           StepInfo,
                           WristConfig,
                           goal_features,
)
from .policy import (
                           Expert,
                           ExpertPolicy,
                           ScriptedExpert,
                           ScriptedExpertConfig,
                           default_cache,
                           evaluate,
                           task_config_from_dict,
)
from .ppo import PPO, PPO_CONFIGS, ActorCritic, PPOConfig, Rollout, cpu_config, gae, paper_config, train
from .rewards import RewardConfig, goal_reward, regularization_reward, style_reward, total_reward
from .styles import STYLES, Style, apply_style, get_style

__all__ = [
    "ACTOR_OBS_DIM", "ActorCritic", "AnygraspConfig", "AnygraspEnv", "AnygraspTask", "EnvStep", "Expert",
    "ExpertPolicy", "GOAL_DIM", "GoalConfig", "PPO", "PPOConfig", "PPO_CONFIGS", "PROPRIO_DIM", "RewardConfig",
    "Rollout", "STYLES", "ScriptedExpert", "ScriptedExpertConfig", "StepInfo", "Style", "WristConfig",
    "apply_style", "cpu_config", "default_cache", "evaluate", "gae", "get_style", "goal_features", "goal_reward",
    "paper_config", "regularization_reward", "style_reward", "task_config_from_dict", "total_reward", "train",
]
