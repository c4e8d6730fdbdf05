"""The goal-conditioned expert pi_exp (PPO actor, safetensors + JSON), a scripted fallback expert, and their evaluation."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from controller.grasps import SHIPPED_GRASP_DIR, GraspCache
from controller.grasps.hold import CLOSING_DIRECTION
from controller.world import HAND_Q_LOWER, HAND_Q_UPPER
from controller.world.randomization import RandomizationConfig

from .anygrasp_env import (
    ACTOR_OBS_DIM,
    GOAL_DIM,
    LAST_HAND_Q,
    LAST_HAND_TARGET,
    PROPRIO_DIM,
    AnygraspConfig,
    AnygraspTask,
    GoalConfig,
    WristConfig,
    goal_features,
)
from .ppo import ActorCritic, RunningNorm, mlp
from .rewards import RewardConfig

log = logging.getLogger(__name__)

POLICY_FORMAT_VERSION = 1
WEIGHTS_FILE = "policy.safetensors"
CONFIG_FILE = "policy.json"


class Expert(Protocol):
    """What the data pipeline and the evaluation need: joint targets from proprioception and a relative goal."""

    object_name: str

    def attach(self, task: AnygraspTask, seed: int | None = None) -> None:
        """The task the expert acts in from now on (a privileged expert reads its simulator state; others ignore it)."""
        ...

    def act(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """obs: proprioception history (288,) or (B, 288); goal: goal_features (25,) or (B, 25) -> targets (16,)/(B, 16)."""
        ...


def _split(obs: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    obs, goal = np.asarray(obs, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    single = obs.ndim == 1
    obs, goal = np.atleast_2d(obs), np.atleast_2d(goal)
    if obs.shape[1] != PROPRIO_DIM or goal.shape[1] != GOAL_DIM or len(obs) != len(goal):
        raise ValueError(f"expected obs (B, {PROPRIO_DIM}) and goal (B, {GOAL_DIM}), got {obs.shape} and {goal.shape}")
    return obs, goal, single


class ExpertPolicy:
    """The PPO actor as a deployable policy: normalizer + MLP + action scale; targets = current targets + scale * a."""

    def __init__(self, actor: torch.nn.Sequential, norm: RunningNorm, log_std: torch.Tensor, config: dict) -> None:
        self.actor, self.norm, self.log_std = actor.eval(), norm.eval(), log_std.detach().clone()
        self.config = config
        self.object_name: str = config["object_name"]
        self.action_scale_rad: float = float(config["action_scale_rad"])

    @classmethod
    def from_actor_critic(cls, model: ActorCritic, task: AnygraspConfig, style: str = "default",
                          extra: dict | None = None) -> "ExpertPolicy":
        """Copy the actor half of a trained ActorCritic, with the task config it was trained on."""
        hidden = [m.out_features for m in model.actor if isinstance(m, torch.nn.Linear)][:-1]
        actor = mlp(ACTOR_OBS_DIM, tuple(hidden), 16)
        actor.load_state_dict(model.actor.state_dict())
        norm = RunningNorm(ACTOR_OBS_DIM, model.actor_norm.clip)
        norm.load_state_dict(model.actor_norm.state_dict())
        config = {
            "format_version": POLICY_FORMAT_VERSION,
            "kind": "ppo_actor",
            "object_name": task.object_name,
            "style": style,
            "actor_hidden": hidden,
            "activation": "elu",
            "obs": {"proprio_dim": PROPRIO_DIM, "goal_dim": GOAL_DIM,
                    "goal_layout": "object pos* - pos (3, hand frame), 6-D of R* R^T (6), q* - q_observed (16)"},
            "action": "targets = hand_target + action_scale_rad * clip(a, -1, 1)",
            "action_scale_rad": task.action_scale_rad,
            "obs_clip": model.actor_norm.clip,
            "task": dataclasses.asdict(task),
            **(extra or {}),
        }
        return cls(actor, norm, model.log_std, config)

    # ---- acting --------------------------------------------------------------------------------
    def attach(self, task: AnygraspTask, seed: int | None = None) -> None:
        """Nothing to do: the policy sees only proprioception and the goal."""

    @torch.no_grad()
    def action(self, actor_obs: np.ndarray, deterministic: bool = True,
               generator: torch.Generator | None = None) -> np.ndarray:
        """Normalized action a in [-1, 1]^16 from the actor obs (B, 313) (the env's action space)."""
        x = self.norm(torch.as_tensor(np.atleast_2d(actor_obs), dtype=torch.float32))
        mean = self.actor(x)
        if not deterministic:
            mean = mean + self.log_std.exp() * torch.randn(mean.shape, generator=generator)
        return mean.clamp(-1.0, 1.0).numpy().astype(np.float64)

    def act(self, obs: np.ndarray, goal: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Joint targets (16,) or (B, 16) from the proprioception history and goal_features."""
        obs, goal, single = _split(obs, goal)
        a = self.action(np.concatenate([obs, goal], axis=1), deterministic)
        targets = np.clip(obs[:, LAST_HAND_TARGET] + self.action_scale_rad * a, HAND_Q_LOWER, HAND_Q_UPPER)
        return targets[0] if single else targets

    # ---- files ---------------------------------------------------------------------------------
    def save(self, directory: str | Path) -> Path:
        """Write `policy.safetensors` (weights, normalizer, log std) and `policy.json` (config) into `directory`."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        tensors = {f"actor.{k}": v.contiguous() for k, v in self.actor.state_dict().items()}
        tensors.update({"obs_mean": self.norm.mean, "obs_var": self.norm.var, "log_std": self.log_std})
        save_file(tensors, str(directory / WEIGHTS_FILE))
        (directory / CONFIG_FILE).write_text(json.dumps(self.config, indent=2, default=_json_default) + "\n")
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> "ExpertPolicy":
        """Read a policy written by save(); ValueError naming the file if it is missing or inconsistent."""
        directory = Path(directory)
        cfg_path, w_path = directory / CONFIG_FILE, directory / WEIGHTS_FILE
        for p in (cfg_path, w_path):
            if not p.is_file():
                raise ValueError(f"expert policy file {p} does not exist")
        try:
            config = json.loads(cfg_path.read_text())
            tensors = load_file(str(w_path))
        except Exception as exc:  # corrupt JSON or safetensors header
            raise ValueError(f"expert policy in {directory} is unreadable: {exc}") from exc
        if config.get("format_version") != POLICY_FORMAT_VERSION:
            raise ValueError(f"{cfg_path}: format_version {config.get('format_version')}, "
                             f"expected {POLICY_FORMAT_VERSION}")
        actor = mlp(ACTOR_OBS_DIM, tuple(config["actor_hidden"]), 16)
        try:
            actor.load_state_dict({k[len("actor."):]: v for k, v in tensors.items() if k.startswith("actor.")})
        except RuntimeError as exc:
            raise ValueError(f"{w_path} does not match the config in {cfg_path}: {exc}") from exc
        norm = RunningNorm(ACTOR_OBS_DIM, float(config.get("obs_clip", 5.0)))
        norm.mean.copy_(tensors["obs_mean"])
        norm.var.copy_(tensors["obs_var"])
        return cls(actor, norm, tensors["log_std"], config)

    def task_config(self) -> AnygraspConfig:
        """The task config the policy was trained on (for evaluation under the same conditions)."""
        return task_config_from_dict(self.config["task"])


@dataclasses.dataclass
class ScriptedExpertConfig:
    """A PD-style fallback: move the targets toward the goal grasp's joints, pressed a little past them."""

    gain: float = 0.5  # fraction of the remaining target error closed per control step
    max_step_rad: float = 0.1  # per joint and control step
    squeeze_rad: float = 0.15  # added along the closing direction of the long fingers' flexions and the thumb


class ScriptedExpert:
    """No training: targets <- targets + clip(gain (q* + squeeze - targets), +-max_step); the object is not observed."""

    def __init__(self, object_name: str = "cube_large", cfg: ScriptedExpertConfig | None = None) -> None:
        self.object_name = object_name
        self.cfg = cfg or ScriptedExpertConfig()

    def attach(self, task: AnygraspTask, seed: int | None = None) -> None:
        """Nothing to do: the scripted expert sees only proprioception and the goal."""

    def act(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        obs, goal, single = _split(obs, goal)
        cfg = self.cfg
        goal_q = obs[:, LAST_HAND_Q] + goal[:, 9:25]
        desired = goal_q + cfg.squeeze_rad * CLOSING_DIRECTION
        current = obs[:, LAST_HAND_TARGET]
        step = np.clip(cfg.gain * (desired - current), -cfg.max_step_rad, cfg.max_step_rad)
        targets = np.clip(current + step, HAND_Q_LOWER, HAND_Q_UPPER)
        return targets[0] if single else targets


def task_config_from_dict(d: dict[str, Any]) -> AnygraspConfig:
    """Rebuild an AnygraspConfig from dataclasses.asdict output (JSON lists become tuples)."""
    def tuples(x: dict) -> dict:
        return {k: tuple(v) if isinstance(v, list) else v for k, v in x.items()}

    d = dict(d)
    # policy.json files written before the DR table was part of the task config have no "randomization"
    randomization = RandomizationConfig(**tuples(d.pop("randomization", {})))
    return AnygraspConfig(goal=GoalConfig(**tuples(d.pop("goal"))), wrist=WristConfig(**tuples(d.pop("wrist"))),
                          reward=RewardConfig(**tuples(d.pop("reward"))), randomization=randomization, **tuples(d))


def evaluate(policy: Expert, n_episodes: int = 20, seed: int = 0, cache: GraspCache | None = None,
             cfg: AnygraspConfig | None = None) -> dict[str, float]:
    """Run n episodes of Anygrasp-to-Anygrasp with `policy.act`.

    goal_success_rate: goals reached / goals posed (every episode poses one more goal than it reaches);
    mean_hold_duration_s: time until the drop, or the whole episode if none; goals_per_episode: goals reached.
    Without `cache`, the committed cache of the object is used, or one is generated and hold-filtered.
    """
    if cfg is None:
        cfg = policy.task_config() if isinstance(policy, ExpertPolicy) else AnygraspConfig(object_name=policy.object_name)
    cfg = dataclasses.replace(cfg, object_name=policy.object_name)
    cache = cache if cache is not None else default_cache(policy.object_name, seed)
    task = AnygraspTask(cfg, cache, seed=seed)
    goals, durations, drops, returns = [], [], [], []
    for _ in range(n_episodes):
        task.reset()
        while True:
            obs = task.world.history.flat()
            pos, quat = task.world.object_pose_in_hand()
            info = task.step_targets(policy.act(obs, goal_features(obs, pos, quat, *task.goal)))
            if info.dropped or info.timeout:
                break
        goals.append(task.goals_reached)
        durations.append(task.steps * cfg.control_dt_s)
        drops.append(info.dropped)
        returns.append(task.episode_return)
    posed = sum(goals) + n_episodes
    result = {
        "goal_success_rate": float(sum(goals) / posed),
        "mean_hold_duration_s": float(np.mean(durations)),
        "goals_per_episode": float(np.mean(goals)),
        "drop_rate": float(np.mean(drops)),
        "mean_return": float(np.mean(returns)),
        "episode_len_s": cfg.episode_len_s,
        "n_episodes": n_episodes,
    }
    log.info("evaluate %s: %s", type(policy).__name__, result)
    return result


def default_cache(object_name: str, seed: int = 0, n: int = 1500, save_dir: str | Path | None = None) -> GraspCache:
    """The committed cache (SHIPPED_GRASP_DIR/<object>.npz) if there is one, else n freshly generated grasps filtered
    by the hold check (saved under `save_dir` if given). About 1.5 min for 1500 grasps of cube_large here."""
    path = Path(SHIPPED_GRASP_DIR) / f"{object_name}.npz"
    if path.is_file():
        return GraspCache.load(path)
    # looked up at call time: tests patch it where it is defined
    from controller.grasps import GraspGenConfig, filter_by_hold, generate_grasps

    log.info("no %s; generating %d grasps of %s", path, n, object_name)
    # Mostly RRT grasps (10-30x cheaper than HeuristicSample): a dense cache gives the kNN goals near neighbours.
    cache = filter_by_hold(generate_grasps(object_name, n, GraspGenConfig(heuristic_fraction=0.1), seed=seed), seed=seed)
    if save_dir is not None:
        log.info("wrote %s", cache.save(Path(save_dir) / f"{object_name}.npz"))
    return cache


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (np.ndarray, tuple)):
        return list(np.asarray(obj).tolist()) if isinstance(obj, np.ndarray) else list(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")
