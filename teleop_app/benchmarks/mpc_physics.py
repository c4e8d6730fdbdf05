"""The physics of the MPC's rollouts under other planning timesteps and solver options: ms per rollout of the
horizon and how far the object ends from where the world's own settings put it.

States come from one held episode (cube_large, randomization, random moving wrist). Per state, every variant rolls
out the same `rollouts` plans (hold plus Gaussian target offsets) over `horizon_s` with `mujoco.rollout` on a copy
of the world's model with its options changed; variants take turns state by state, so machine load hits all alike.
`speedup` is the shipped variant's ms over the variant's, in the same run.
"""
from __future__ import annotations

import copy
import logging
import time
from dataclasses import dataclass, field
from typing import ClassVar

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from controller.experts.anygrasp_env import AnygraspTask
from controller.experts.loading import grasp_cache, task_config
from controller.grasps import SHIPPED_GRASP_DIR
from controller.world import HAND_Q_LOWER, HAND_Q_UPPER
from teleop_app.benchmarks import UsageError, with_targets

log = logging.getLogger(__name__)

_SPEC = int(mujoco.mjtState.mjSTATE_CTRL.value | mujoco.mjtState.mjSTATE_MOCAP_POS.value
            | mujoco.mjtState.mjSTATE_MOCAP_QUAT.value | mujoco.mjtState.mjSTATE_XFRC_APPLIED.value)
_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
_ENUMS = {"solver": {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG,
                     "pgs": mujoco.mjtSolver.mjSOL_PGS},
          "cone": {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}}
_NUMBERS = ("timestep", "iterations", "ls_iterations", "tolerance", "impratio", "noslip_iterations")


@dataclass
class Config:
    seed: int = 0
    states: int = 10  # states along the held episode, one every control step from its start
    rollouts: int = 8  # plans per state (the MPC's default)
    horizon_s: float = 0.2  # the MPC's default horizon
    repeats: int = 3  # each variant rolls out each state this many times; the median counts
    # name -> MjOption settings; "shipped" (the world's own options) is always run as the reference
    variants: dict = field(default_factory=lambda: {
        "dt_3ms": ["timestep=0.003"], "dt_4ms": ["timestep=0.004"], "cg": ["solver=cg"], "pgs": ["solver=pgs"],
        "iterations_10": ["iterations=10"], "pyramidal": ["cone=pyramidal"], "impratio_1": ["impratio=1"]})
    SHORT: ClassVar[dict] = {"states": 2, "repeats": 1}


def variant_model(model: mujoco.MjModel, settings: list[str]) -> mujoco.MjModel:
    """A copy of `model` with MjOption settings like "timestep=0.004", "solver=cg", "cone=pyramidal"."""
    m = copy.copy(model)
    for item in settings:
        key, _, text = item.partition("=")
        key = key.strip()
        if key in _ENUMS:
            if text not in _ENUMS[key]:
                raise UsageError(f"{key} must be one of {sorted(_ENUMS[key])}, got {text!r}")
            setattr(m.opt, key, _ENUMS[key][text])
        elif key in _NUMBERS:
            value = float(text)
            setattr(m.opt, key, int(value) if key.endswith("iterations") else value)
        else:
            raise UsageError(f"unknown option {key!r} in {item!r}; known: {sorted(_ENUMS) + list(_NUMBERS)}")
    if m.opt.timestep <= 0:
        raise UsageError(f"timestep must be > 0, got {m.opt.timestep}")
    return m


def _states(cfg: Config) -> tuple[AnygraspTask, list[tuple[np.ndarray, np.ndarray]]]:
    """(task, [(full physics state, user inputs)]) along an episode held still."""
    task = AnygraspTask(task_config("cube_large", 60.0, True, "random", cfg.seed),
                        grasp_cache("cube_large", SHIPPED_GRASP_DIR, cfg.seed), seed=cfg.seed)
    task.reset()
    m, d = task.world.model, task.world.data
    out = []
    while len(out) < cfg.states:
        full, user = np.empty(mujoco.mj_stateSize(m, _FULL)), np.empty(mujoco.mj_stateSize(m, _SPEC))
        mujoco.mj_getState(m, d, full, _FULL)
        mujoco.mj_getState(m, d, user, _SPEC)
        out.append((full, user))
        info = task.step_targets(task.world.hand_target)
        if info.dropped:
            task.reset()
    return task, out


def _controls(task: AnygraspTask, user: np.ndarray, nstep: int, offsets: np.ndarray) -> np.ndarray:
    """(rollouts, nstep, nuser): the held targets plus each plan's offset, the wrist and force as they are."""
    m, lay = task.world.model, task.world.layout
    ctrl0 = mujoco.mj_stateSize(m, _SPEC & (mujoco.mjtState.mjSTATE_CTRL.value - 1))
    c = np.broadcast_to(user, (len(offsets), nstep, len(user))).copy()
    held = user[ctrl0 + lay.hand_actuators]
    c[:, :, ctrl0 + lay.hand_actuators] = np.clip(held + offsets, HAND_Q_LOWER, HAND_Q_UPPER)[:, None, :]
    return c


def run(cfg: Config) -> dict:
    if cfg.states < 1 or cfg.rollouts < 1 or cfg.repeats < 1 or cfg.horizon_s <= 0:
        raise UsageError("states, rollouts and repeats must be >= 1 and horizon_s > 0")
    task, states = _states(cfg)
    base = task.world.model
    variants = {"shipped": base, **{name: variant_model(base, list(s)) for name, s in cfg.variants.items()}}
    offsets = np.random.default_rng(cfg.seed).normal(0.0, 0.04, size=(cfg.rollouts, 16))
    runner = mj_rollout.Rollout(nthread=0)
    datas = {name: [mujoco.MjData(m)] for name, m in variants.items()}
    o = task.world.layout.object_qpos
    q0 = mujoco.mj_stateSize(base, _FULL & (mujoco.mjtState.mjSTATE_QPOS.value - 1))
    ms = {name: [] for name in variants}
    dev = {name: [] for name in variants}
    for full, user in states:
        ends = {}
        for _ in range(cfg.repeats):
            for name, m in variants.items():
                nstep = max(1, round(cfg.horizon_s / m.opt.timestep))
                control = _controls(task, user, nstep, offsets)
                t0 = time.perf_counter()
                out, _ = runner.rollout(m, datas[name], full[None], control, control_spec=_SPEC)
                ms[name].append(1e3 * (time.perf_counter() - t0) / cfg.rollouts)
                ends[name] = out[:, -1, q0 + o:q0 + o + 3]
        for name in variants:
            dev[name].append(1e3 * float(np.median(np.linalg.norm(ends[name] - ends["shipped"], axis=-1))))
    runner.close()
    ref = float(np.median(ms["shipped"]))
    rows = {name: {"ms_per_rollout_p50": float(np.median(ms[name])), "speedup": ref / float(np.median(ms[name])),
                   "object_deviation_mm_median": float(np.median(dev[name])),
                   "physics_steps": max(1, round(cfg.horizon_s / m.opt.timestep)), "settings": cfg.variants.get(name, [])}
            for name, m in variants.items()}
    for name, r in rows.items():
        log.info("mpc physics %-14s %.2f ms per %.2f s rollout (%.2fx), object %.2f mm from shipped", name,
                 r["ms_per_rollout_p50"], cfg.horizon_s, r["speedup"], r["object_deviation_mm_median"])
    return with_targets({"variants": rows, "horizon_s": cfg.horizon_s, "rollouts": cfg.rollouts,
                         "states": cfg.states, "mujoco": mujoco.__version__}, {})
