"""Simulation speed benchmark: hand + arm + object stepped single-threaded, reported as a realtime factor."""

from __future__ import annotations

import logging
import platform
import time
from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from controller.world import ARM_HOME_Q, DEFAULT_HAND_Q, World, WorldConfig
from teleop_app.benchmarks import at_least, with_targets

log = logging.getLogger(__name__)

# A power grasp the hand cycles to and from, so fingers move, saturate and touch things during the run.
_CLOSED_Q = np.array([0.0, 1.4, 0.8, 0.6] * 3 + [1.396, 0.6, 1.0, 1.0])


REALTIME_TARGET = 20.0  # the world must run this many times faster than real time (docs/world.md)


@dataclass
class Config:
    seconds: float = 10.0  # simulated seconds per round
    with_arm: bool = True  # False: mocap wrist instead of the Panda
    object_name: str = "cube_large"
    rounds: int = 7
    SHORT: ClassVar[dict] = {"seconds": 3.0}  # under `dexgen bench all`


def run(cfg: Config) -> dict:
    """Step `seconds` of simulated time per round, `rounds` times, with moving targets; median and worst speed.

    Single-threaded by construction (MuJoCo's mj_step uses one thread).
    """
    seconds, with_arm, object_name, rounds = cfg.seconds, cfg.with_arm, cfg.object_name, cfg.rounds
    world = World(WorldConfig(with_arm=with_arm, object_name=object_name))
    n_control = max(1, int(round(seconds / world.cfg.control_dt_s)))
    factors, contacts = [], []
    for _ in range(rounds):
        world.reset()
        sim0 = world.sim_time_s
        wall0 = time.perf_counter()
        for _k in range(n_control):
            t = world.sim_time_s
            blend = 0.5 - 0.5 * np.cos(2 * np.pi * t / 2.0)  # open -> closed -> open every 2 s
            world.set_hand_target(DEFAULT_HAND_Q + blend * (_CLOSED_Q - DEFAULT_HAND_Q))
            if with_arm:
                world.set_arm_target(ARM_HOME_Q + 0.1 * np.sin(2 * np.pi * t / 3.0))
            world.step()
            contacts.append(world.data.ncon)
        factors.append((world.sim_time_s - sim0) / (time.perf_counter() - wall0))
    rtf = float(np.median(factors))
    result = {
        "realtime_factor": rtf,
        "realtime_factor_min": float(np.min(factors)),
        "rounds": rounds,
        "physics_dt_s": float(world.model.opt.timestep),
        "control_dt_s": world.cfg.control_dt_s,
        "substeps_per_control": world.substeps_per_control,
        "steps_per_s": rtf / float(world.model.opt.timestep),
        "sim_seconds_per_round": n_control * world.cfg.control_dt_s,
        "mean_contacts": float(np.mean(contacts)),
        "with_arm": with_arm,
        "object_name": object_name,
        "nv": int(world.model.nv),
        "integrator": world.cfg.integrator,
        "mujoco": mujoco.__version__,
        "cpu": platform.processor() or platform.machine(),
    }
    log.info("sim bench: %.1fx realtime (median of %d), %.0f steps/s", rtf, rounds, result["steps_per_s"])
    return with_targets(result, {"realtime_factor": at_least(rtf, REALTIME_TARGET)})
