"""What the diagnostics share: the episode setup, the controllers (hold still, scripted, MPC), one episode's loop,
the summary of a set of episodes, and the task's perturbations as named switches.

An episode here is exactly an `eval noisy` reference episode of the same seed (the same AnygraspTask config, task
seed and expert seed), run in this process: no DexGen, no worker pool.
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np

from controller.experts.anygrasp_env import AnygraspConfig, AnygraspTask, goal_features
from controller.experts.loading import grasp_cache, task_config
from controller.grasps import SHIPPED_GRASP_DIR
from controller.grasps.hold import CLOSING_DIRECTION
from teleop_app.overrides import apply_overrides

log = logging.getLogger(__name__)

CONTROLLERS: tuple[str, ...] = ("hold", "scripted", "mpc")

# Each perturbation of the task as AnygraspConfig overrides that switch it off; "all" keeps every one, "none" switches
# all five off (the domain-randomized model — mass, friction, scale, gains — stays in both).
PERTURBATIONS: dict[str, tuple[str, ...]] = {
    "all": (),
    "no_random_force": ("randomization.random_force_scales=[0.0]",),
    "no_action_noise": ("randomization.action_noise_std=0",),
    "no_wrist_motion": ("wrist.moving=false",),
    "no_obs_noise": ("randomization.joint_obs_noise_white_std=0", "randomization.joint_obs_noise_episode_std=0"),
    "palm_up": ("wrist.orientation=palm_up",),
}
PERTURBATIONS["none"] = tuple(o for name, ovr in PERTURBATIONS.items() if name != "all" for o in ovr)


@dataclass
class Setup:
    """The episodes a diagnostic runs: seeds seed .. seed+episodes-1, as `eval noisy` numbers them."""

    object_name: str = "cube_large"
    seed: int = 0
    episodes: int = 6
    episode_len_s: float = 20.0
    wrist_orientation: str = "random"  # random | palm_up | tilted
    domain_randomization: bool = True
    grasp_cache_dir: str = SHIPPED_GRASP_DIR
    # MPCConfig overrides for the MPC controller, e.g. ["rollouts=16", "w_grip=0"]
    mpc: tuple[str, ...] = field(default_factory=tuple)
    # AnygraspConfig overrides for every episode (before a diagnostic's own), e.g. ["randomization.action_noise_std=0"]
    task: tuple[str, ...] = field(default_factory=tuple)


def check_setup(s: Setup, controllers: tuple[str, ...] = ()) -> None:
    """ValueError for a setting no episode can run with; callers check before the first episode."""
    if s.episodes < 1 or s.episode_len_s <= 0:
        raise ValueError(f"need episodes >= 1 and episode_len_s > 0, got {s.episodes}, {s.episode_len_s}")
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown:
        raise ValueError(f"unknown controllers {unknown}; known: {CONTROLLERS}")
    mpc_config(s.mpc)  # a wrong MPC key fails here, not after the first hold-still episodes
    check_overrides(s, {"task": s.task})


def mpc_config(overrides: tuple[str, ...] | list[str]):
    from controller.experts.mpc import MPCConfig

    return apply_overrides(MPCConfig(), list(overrides))


def episode_config(s: Setup, episode: int, overrides: tuple[str, ...] | list[str] = ()) -> AnygraspConfig:
    """The task config of `eval noisy`'s episode `episode` (seed s.seed + episode), with `s.task`'s AnygraspConfig
    overrides and then `overrides`."""
    cfg = task_config(s.object_name, s.episode_len_s, s.domain_randomization, s.wrist_orientation, s.seed + episode)
    return apply_overrides(cfg, list(s.task) + list(overrides))


def check_overrides(s: Setup, conditions: dict[str, tuple[str, ...] | list[str]]) -> None:
    """ValueError naming the condition whose AnygraspConfig override is wrong."""
    for name, overrides in conditions.items():
        try:
            episode_config(s, 0, overrides)
        except ValueError as exc:
            raise ValueError(f"condition {name!r}: {exc}") from None


class Hold:
    """Hold still: keep the start targets, optionally pressed `squeeze_rad` further along the closing direction
    (reached at the task's 0.1 rad per step, then held)."""

    def __init__(self, squeeze_rad: float = 0.0) -> None:
        self.squeeze_rad = float(squeeze_rad)
        self._targets = None

    def start(self, task: AnygraspTask, seed: int) -> None:
        self._targets = task.world.hand_target + self.squeeze_rad * CLOSING_DIRECTION

    def targets(self, task: AnygraspTask) -> np.ndarray:
        return self._targets


class Expert:
    """An expert of `controller.experts` (scripted, MPC): attached to the task, acting on its observations."""

    def __init__(self, expert) -> None:
        self.expert = expert

    def start(self, task: AnygraspTask, seed: int) -> None:
        self.expert.attach(task, seed=seed)

    def targets(self, task: AnygraspTask) -> np.ndarray:
        w = task.world
        obs = w.history.flat()
        pos, quat = w.object_pose_in_hand()
        return self.expert.act(obs, goal_features(obs, pos, quat, *task.goal))


def make_controller(name: str, s: Setup):
    from controller.experts.mpc import MPCExpert
    from controller.experts.policy import ScriptedExpert

    if name == "hold":
        return Hold()
    if name == "scripted":
        return Expert(ScriptedExpert(s.object_name))
    if name == "mpc":
        return Expert(MPCExpert(s.object_name, mpc_config(s.mpc)))
    raise ValueError(f"unknown controller {name!r}; known: {CONTROLLERS}")


def grip_rad(task: AnygraspTask) -> float:
    """How hard the fingers press: Σ (target − q) along the closing direction (the MPC's grip term)."""
    return float((task.world.hand_target - task.world.hand_q) @ CLOSING_DIRECTION)


def run_episode(task_cfg: AnygraspConfig, cache, controller, seed: int) -> dict:
    """Reset a task of `task_cfg` (task seed `seed`), let `controller` act until a drop or the time limit.

    Returns duration_s, dropped, goals, start_redraws, the first goal's errors at its draw (pos mm, rot rad, ‖Δq‖
    rad), the mean grip over the episode and, for the MPC, its median planning ms."""
    task = AnygraspTask(task_cfg, cache, seed=seed)
    task.reset()
    controller.start(task, seed)
    pos_err, rot_err, q_err = task.goal_errors()
    grips = []
    while True:
        info = task.step_targets(controller.targets(task))
        grips.append(grip_rad(task))
        if info.dropped or info.timeout:
            break
    stats = getattr(getattr(controller, "expert", None), "planning_stats", None)
    plan = stats() if stats is not None else {"calls": 0}
    return {"duration_s": task.steps * task_cfg.control_dt_s, "dropped": bool(info.dropped),
            "goals": task.goals_reached, "start_redraws": task.start_redraws,
            "first_goal": {"pos_mm": 1e3 * pos_err, "rot_rad": rot_err, "dq_rad": float(np.linalg.norm(q_err))},
            "grip_rad": float(np.mean(grips)),
            "plan_ms_p50": plan["plan_ms_p50"] if plan["calls"] else None}


def run_episodes(s: Setup, controller_name: str, overrides: tuple[str, ...] | list[str] = (),
                 controller_factory=None, label: str = "") -> list[dict]:
    """Episodes 0 .. s.episodes-1 of `s` with one controller (a fresh one per episode) and AnygraspConfig
    overrides; `label` names the condition in the log."""
    cache = grasp_cache(s.object_name, s.grasp_cache_dir, s.seed)
    rows = []
    for e in range(s.episodes):
        controller = controller_factory() if controller_factory else make_controller(controller_name, s)
        row = run_episode(episode_config(s, e, overrides), cache, controller, s.seed + e)
        row["episode"] = e
        rows.append(row)
        log.info("%s %s episode %d: %.1f s%s, %d goals", controller_name, label, e, row["duration_s"],
                 " (dropped)" if row["dropped"] else "", row["goals"])
    return rows


def summary(rows: list[dict]) -> dict:
    """Mean and median hold, drop rate, goals per episode, start redraws (and the MPC's plan ms) of a set."""
    dur = np.array([r["duration_s"] for r in rows])
    plan = [r["plan_ms_p50"] for r in rows if r.get("plan_ms_p50") is not None]
    return {"episodes": len(rows), "mean_hold_s": float(dur.mean()), "median_hold_s": float(np.median(dur)),
            "drop_rate": float(np.mean([r["dropped"] for r in rows])),
            "goals_per_episode": float(np.mean([r["goals"] for r in rows])),
            "start_redraws": int(sum(r["start_redraws"] for r in rows)),
            "mean_grip_rad": float(np.mean([r["grip_rad"] for r in rows])),
            "plan_ms_median": float(np.median(plan)) if plan else None}


def setup_dict(s: Setup) -> dict:
    return dataclasses.asdict(s)


def base_setup(s: Setup, **changes) -> Setup:
    """The Setup part of a diagnostic's Config (its own fields dropped), with `changes`."""
    return Setup(**{**{f.name: getattr(s, f.name) for f in dataclasses.fields(Setup)}, **changes})
