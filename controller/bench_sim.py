"""Simulation speed benchmark: hand + arm + object stepped single-threaded, reported as a realtime factor."""

from __future__ import annotations

import argparse
import json
import logging
import platform
import sys
import time

import mujoco
import numpy as np

from controller.world import ARM_HOME_Q, DEFAULT_HAND_Q, World, WorldConfig

log = logging.getLogger(__name__)

# A power grasp the hand cycles to and from, so fingers move, saturate and touch things during the run.
_CLOSED_Q = np.array([0.0, 1.4, 0.8, 0.6] * 3 + [1.396, 0.6, 1.0, 1.0])


def run_bench(seconds: float = 5.0, with_arm: bool = True, object_name: str = "cube_large") -> dict:
    """Step `seconds` of simulated time at the control rate with moving targets; return speed figures."""
    world = World(WorldConfig(with_arm=with_arm, object_name=object_name))
    n_control = max(1, int(round(seconds / world.cfg.control_dt_s)))
    contacts = []
    wall0 = time.perf_counter()
    for k in range(n_control):
        t = world.sim_time_s
        blend = 0.5 - 0.5 * np.cos(2 * np.pi * t / 2.0)  # open -> closed -> open every 2 s
        world.set_hand_target(DEFAULT_HAND_Q + blend * (_CLOSED_Q - DEFAULT_HAND_Q))
        if with_arm:
            world.set_arm_target(ARM_HOME_Q + 0.1 * np.sin(2 * np.pi * t / 3.0))
        world.step()
        contacts.append(world.data.ncon)
    wall = time.perf_counter() - wall0
    sim = world.sim_time_s
    steps = n_control * world.substeps_per_control
    result = {
        "realtime_factor": sim / wall,
        "physics_dt_s": float(world.model.opt.timestep),
        "control_dt_s": world.cfg.control_dt_s,
        "substeps_per_control": world.substeps_per_control,
        "steps_per_s": steps / wall,
        "sim_seconds": sim,
        "wall_seconds": wall,
        "mean_contacts": float(np.mean(contacts)),
        "with_arm": with_arm,
        "object_name": object_name,
        "nv": int(world.model.nv),
        "integrator": world.cfg.integrator,
        "mujoco": mujoco.__version__,
        "cpu": platform.processor() or platform.machine(),
    }
    log.info("sim bench: %.1fx realtime, %.0f steps/s", result["realtime_factor"], result["steps_per_s"])
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--no-arm", action="store_true", help="mocap wrist instead of the Panda")
    parser.add_argument("--object", default="cube_large")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = run_bench(args.seconds, with_arm=not args.no_arm, object_name=args.object)
    if args.json:
        sys.stdout.write(json.dumps(result, indent=2) + "\n")
    else:
        for key, value in result.items():
            sys.stdout.write(f"{key}: {value}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
