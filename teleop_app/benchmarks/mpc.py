"""MPC expert planning cost: ms per control step on one core, the real-time factor, and the overhead of the planner
over the physics it rolls out (both measured in the same run, so the ratio holds on any CPU)."""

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
from controller.experts.mpc import MPCConfig, MPCExpert
from controller.grasps import SHIPPED_GRASP_DIR
from teleop_app.benchmarks import at_most, with_targets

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
    SHORT: ClassVar[dict] = {"seconds": 3.0}  # under `dexgen bench all`


def _bare_physics_ms(task: AnygraspTask, rollouts: int, nstep: int) -> float:
    """ms for `rollouts` trajectories of `nstep` plain mj_step calls, each from the task's present state: the
    planner's physics without the planner."""
    m, d = task.world.model, task.world.data
    scratch = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION.value
    state = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state, spec)
    t0 = time.perf_counter()
    for _ in range(rollouts):
        mujoco.mj_setState(m, scratch, state, spec)
        mujoco.mj_step(m, scratch, nstep=nstep)
    return 1e3 * (time.perf_counter() - t0)


def run(cfg: Config) -> dict:
    """One episode of the MPC expert acting; every 5th step also the bare physics of one plan's rollouts."""
    task = AnygraspTask(task_config("cube_large", cfg.seconds, True, "random", cfg.seed),
                        grasp_cache("cube_large", SHIPPED_GRASP_DIR, cfg.seed), seed=cfg.seed)
    mpc = MPCExpert(cfg=MPCConfig(rollouts=cfg.rollouts, horizon_steps=cfg.horizon_steps))
    task.reset()
    mpc.attach(task, seed=cfg.seed)
    nstep = cfg.horizon_steps * task.world.substeps_per_control  # per rollout
    bare, plan = [], []
    while True:
        w = task.world
        obs = w.history.flat()
        pos, quat = w.object_pose_in_hand()
        if task.steps % 5 == 0:  # side by side, so machine load hits both alike
            bare.append(_bare_physics_ms(task, cfg.rollouts, nstep))
            q = mpc.act(obs, goal_features(obs, pos, quat, *task.goal))
            plan.append(mpc.last_plan_ms)
        else:
            q = mpc.act(obs, goal_features(obs, pos, quat, *task.goal))
        info = task.step_targets(q)
        if info.dropped or info.timeout:
            break
    stats = mpc.planning_stats()
    overhead = float(np.median(np.asarray(plan) / np.asarray(bare)))  # paired: each plan against its own physics
    result = {
        "plan_ms_p50": stats["plan_ms_p50"], "plan_ms_p99": stats["plan_ms_p99"],
        "real_time_factor": stats["real_time_factor"],
        "bare_physics_ms_p50": float(np.median(bare)), "planner_over_physics": overhead,
        "physics_steps_per_plan": nstep * cfg.rollouts, "rollouts": cfg.rollouts, "horizon_s": stats["horizon_s"],
        "control_steps": stats["calls"], "dropped": bool(info.dropped),
        "mujoco": mujoco.__version__, "cpu": platform.processor() or platform.machine(),
    }
    log.info("mpc bench: %.1f ms per plan (p99 %.1f), real-time factor %.2f, %.2fx the bare physics",
             result["plan_ms_p50"], result["plan_ms_p99"], result["real_time_factor"], overhead)
    return with_targets(result, {"planner_over_physics": at_most(overhead, OVERHEAD_TARGET)})
