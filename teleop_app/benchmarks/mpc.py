"""MPC expert planning cost: ms per control step on one core, the real-time factor, and the overhead of the planner
over the physics it rolls out (both measured in the same run, so the ratio holds on any CPU). With `compare`, a second
planner (MPCConfig overrides, e.g. the non-robust one: ["noise_draws=0"]) plans from the same states every 5th
step, so the two planners' costs are paired. The ratios and `plan_cpu_ms_*` are the planning thread's CPU time (one
core's cost even on a loaded machine); `plan_ms_*` and `real_time_factor` are wall time."""

from __future__ import annotations

import logging
import platform
import time
from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from controller.experts.anygrasp_env import AnygraspTask, goal_features
from controller.experts.loading import grasp_cache, task_config
from controller.experts.mpc import MPCConfig, MPCExpert, action_noise_model
from controller.grasps import SHIPPED_GRASP_DIR
from teleop_app.benchmarks import UsageError, at_most, with_targets
from teleop_app.overrides import apply_overrides

log = logging.getLogger(__name__)

# The planner may cost at most this much more than the bare physics of its rollouts (mj_step of the same number of
# steps from the same states): what is left for Python (candidates, controls, cost) must stay small.
OVERHEAD_TARGET = 1.5


@dataclass
class Config:
    seconds: float = 10.0  # simulated seconds of one episode (cube_large, randomization on, random moving wrist)
    seed: int = 0
    rollouts: int = MPCConfig.rollouts
    horizon_steps: int = MPCConfig.horizon_steps
    mpc: tuple[str, ...] = ()  # MPCConfig overrides of the acting planner (after rollouts, horizon_steps)
    compare: tuple[str, ...] | None = None  # MPCConfig overrides of a second planner timed on the same states
    SHORT: ClassVar[dict] = {"seconds": 3.0}  # under `dexgen bench all`


def _bare_physics_ms(task: AnygraspTask, model: mujoco.MjModel, rollouts: int, nstep: int) -> float:
    """ms for `rollouts` trajectories of `nstep` plain mj_step calls of `model` (the planner's), each from the task's
    present state: the planner's physics without the planner."""
    m, d = model, task.world.data
    scratch = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION.value
    state = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state, spec)
    t0 = time.thread_time()  # CPU time: the same clock as the planner's plan_cpu_ms
    for _ in range(rollouts):
        mujoco.mj_setState(m, scratch, state, spec)
        mujoco.mj_step(m, scratch, nstep=nstep)
    return 1e3 * (time.thread_time() - t0)


def run(cfg: Config) -> dict:
    """One episode of the MPC expert acting; every 5th step also the bare physics of one plan's rollouts."""
    task = AnygraspTask(task_config("cube_large", cfg.seconds, True, "random", cfg.seed),
                        grasp_cache("cube_large", SHIPPED_GRASP_DIR, cfg.seed), seed=cfg.seed)
    base = MPCConfig(rollouts=cfg.rollouts, horizon_steps=cfg.horizon_steps)
    try:
        acting = apply_overrides(base, list(cfg.mpc))
        other = None if cfg.compare is None else apply_overrides(base, list(cfg.compare))
    except ValueError as exc:
        raise UsageError(f"MPCConfig override: {exc}") from None
    mpc = MPCExpert(cfg=acting)
    task.reset()
    mpc.attach(task, seed=cfg.seed)
    second = None
    if other is not None:
        second = MPCExpert(cfg=other)
        second.attach(task, seed=cfg.seed)
    plan_model = mpc.plan_model
    nstep = cfg.horizon_steps * max(1, round(task.world.cfg.control_dt_s / plan_model.opt.timestep))  # per rollout
    noisy = action_noise_model(task.world)[0] > 0 and acting.noise_draws > 0
    trajectories = cfg.rollouts * (acting.noise_draws if noisy else 1)
    bare, plan, compared = [], [], []
    while True:
        w = task.world
        obs = w.history.flat()
        pos, quat = w.object_pose_in_hand()
        if task.steps % 5 == 0:  # side by side, so machine load hits both alike
            bare.append(_bare_physics_ms(task, plan_model, trajectories, nstep))
            g = goal_features(obs, pos, quat, *task.goal)
            q = mpc.act(obs, g)
            plan.append(mpc.last_plan_cpu_ms)
            if second is not None:  # plans from the same state; its targets are not applied
                second.act(obs, g)
                compared.append(second.last_plan_cpu_ms)
        else:
            q = mpc.act(obs, goal_features(obs, pos, quat, *task.goal))
        info = task.step_targets(q)
        if info.dropped or info.timeout:
            break
    stats = mpc.planning_stats()
    overhead = float(np.median(np.asarray(plan) / np.asarray(bare)))  # paired: each plan against its own physics
    result = {
        "plan_ms_p50": stats["plan_ms_p50"], "plan_ms_p99": stats["plan_ms_p99"],
        "plan_cpu_ms_p50": stats["plan_cpu_ms_p50"], "plan_cpu_ms_p99": stats["plan_cpu_ms_p99"],
        "real_time_factor": stats["real_time_factor"],
        "cpu_real_time_factor": float(100.0 / max(stats["plan_cpu_ms_p50"], 1e-9)),
        "bare_physics_ms_p50": float(np.median(bare)), "planner_over_physics": overhead,
        "physics_steps_per_plan": nstep * trajectories, "rollouts": cfg.rollouts, "horizon_s": stats["horizon_s"],
        "control_steps": stats["calls"], "dropped": bool(info.dropped),
        "mujoco": mujoco.__version__, "cpu": platform.processor() or platform.machine(),
        "noise_draws": acting.noise_draws, "plan_timestep_s": acting.plan_timestep_s or float(task.world.model.opt.timestep),
    }
    if second is not None:
        result["compare_plan_cpu_ms_p50"] = float(np.median(compared))
        result["plan_over_compare"] = float(np.median(np.asarray(plan) / np.asarray(compared)))  # paired
    log.info("mpc bench: %.1f ms per plan (p99 %.1f), real-time factor %.2f, %.2fx the bare physics",
             result["plan_ms_p50"], result["plan_ms_p99"], result["real_time_factor"], overhead)
    return with_targets(result, {"planner_over_physics": at_most(overhead, OVERHEAD_TARGET)})
