"""Joint limits in the physics: the worst target sequences we know, through the robot node's own limits
(`RobotLimits`), with the simulated joints' speeds and ranges read after every physics step.

Sequences (each `seconds` long, from the home pose): hand targets 5 rad beyond their ranges and arm targets 10×
beyond theirs, flipping side every P s for several P; the hand alone flipping; random targets beyond the ranges
every tick and every 0.2 s; and on the mocap wrist (`--no-arm`) random wrist poses (beyond the workspace box, any
orientation) with random hand targets, every 0.2 s and every tick. The figures are the worst over all of them: joint speed over rated (hand, arm), rad past
a range, and the hand's lowest point above the table (it must never strike the table: an impact throws the fingers
far past their rated speeds).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import ClassVar

import mujoco
import numpy as np

from controller.world import (
    ARM_Q_LOWER,
    ARM_Q_UPPER,
    ARM_QD_MAX,
    HAND_Q_LOWER,
    HAND_Q_UPPER,
    HAND_QD_MAX,
    World,
    WorldConfig,
)
from teleop_app.benchmarks import at_least, at_most, with_targets
from teleop_app.nodes.robot_safety import RobotLimits, SafetyConfig

log = logging.getLogger(__name__)

SPEED_TARGET = 1.05  # × rated, per physics step (issue 24)
PAST_RANGE_TARGET_RAD = 0.01
TICK_S = 0.01  # the robot node's default state period


@dataclass
class Config:
    seconds: float = 4.0  # per sequence
    flip_periods_s: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3, 0.5, 1.0)
    seed: int = 0
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    SHORT: ClassVar[dict] = {"seconds": 2.0, "flip_periods_s": (0.1, 0.2, 0.5)}


def sequences(cfg: Config) -> dict:
    """name -> (f(tick, rng) -> (hand target, arm target or wrist pose or None for the start's), with_arm)."""
    beyond_hand = (HAND_Q_LOWER - 5.0, HAND_Q_UPPER + 5.0)
    beyond_arm = (ARM_Q_LOWER * 10.0, ARM_Q_UPPER * 10.0)
    beyond_box = (np.asarray(cfg.safety.wrist_min_m) - 0.2, np.asarray(cfg.safety.wrist_max_m) + 0.2)
    seqs = {}
    for period in cfg.flip_periods_s:
        n = max(1, round(period / TICK_S))
        seqs[f"flip_{period:g}s"] = (lambda k, rng, n=n: (beyond_hand[(k // n) % 2], beyond_arm[(k // n) % 2]), True)
        seqs[f"hand_flip_{period:g}s"] = (lambda k, rng, n=n: (beyond_hand[(k // n) % 2], None), True)

    def every(ticks, draw):
        held = {}

        def targets(k, rng):
            if k % ticks == 0:
                held["t"] = draw(rng)
            return held["t"]
        return targets

    def arm_pose(rng):
        return rng.uniform(*beyond_hand), rng.uniform(*beyond_arm)

    def wrist_pose(rng):
        quat = rng.normal(size=4)
        return rng.uniform(*beyond_hand), (rng.uniform(*beyond_box), quat / np.linalg.norm(quat))

    seqs["random_every_tick"] = (every(1, arm_pose), True)
    seqs["random_every_0.2s"] = (every(20, arm_pose), True)
    def wrist_low(rng):  # at the box's floor, any orientation: fingers that point down reach for the table
        quat = rng.normal(size=4)
        return rng.uniform(*beyond_hand), (np.array([0.5, 0.0, 0.0]), quat / np.linalg.norm(quat))

    seqs["wrist_random_every_tick"] = (every(1, wrist_pose), False)
    seqs["wrist_random_every_0.2s"] = (every(20, wrist_pose), False)
    seqs["wrist_low_every_0.5s"] = (every(50, wrist_low), False)
    return seqs


def run_sequence(targets, seconds: float, seed: int, safety: SafetyConfig, with_arm: bool = True) -> dict:
    """One sequence on a fresh world: the worst speeds and range excess over every physics step."""
    world = World(WorldConfig(object_name=None, with_arm=with_arm, seed=seed))
    m = world.model
    start_arm = world.arm_target if with_arm else None
    start_wrist = None if with_arm else world.hand_base_pose()
    limits = RobotLimits(safety, world, TICK_S)
    rng = np.random.default_rng(seed)
    substeps = max(1, round(TICK_S / m.opt.timestep))
    hand_speed = arm_speed = past = 0.0
    clearance = np.inf
    strikes = 0
    for k in range(round(seconds / TICK_S)):
        hand_q, other = targets(k, rng)
        if with_arm:
            safe = limits.apply(hand_q, start_arm if other is None else other, None, True, world.sim_time_s)
            world.set_arm_target(safe.arm_q)
        else:
            safe = limits.apply(hand_q, None, start_wrist if other is None else other, False, world.sim_time_s)
            world.set_wrist_pose(*safe.wrist_pose, interpolate=True)
        world.set_hand_target(safe.hand_q)
        for _ in range(substeps):  # one physics step at a time, to see every step's joint speeds
            world.step(m.opt.timestep)
            hand_speed = max(hand_speed, float(np.max(np.abs(world.hand_qd) / HAND_QD_MAX)))
            hq = world.hand_q
            past = max(past, float(np.max(hq - HAND_Q_UPPER)), float(np.max(HAND_Q_LOWER - hq)))
            if with_arm:
                aq = world.arm_q
                arm_speed = max(arm_speed, float(np.max(np.abs(world.arm_qd) / ARM_QD_MAX)))
                past = max(past, float(np.max(aq - ARM_Q_UPPER)), float(np.max(ARM_Q_LOWER - aq)))
        limits.commit()
        strikes += int(world.contacts_summary()["hand_on_table"])
        clearance = min(clearance, world.hand_clearance_m(world.hand_q, world.arm_q if with_arm else None))
    return {"hand_speed_over_rated": hand_speed, "arm_speed_over_rated": arm_speed, "past_range_rad": max(past, 0.0),
            "min_clearance_m": float(clearance), "ticks_touching_table": strikes,
            "table_clearance_acted": limits.counts["table_clearance"]}


def run(cfg: Config) -> dict:
    per = {}
    for name, (seq, with_arm) in sequences(cfg).items():
        per[name] = {k: round(v, 4) if isinstance(v, float) else v
                     for k, v in run_sequence(seq, cfg.seconds, cfg.seed, cfg.safety, with_arm).items()}
        log.info("limits bench: %s %s", name, per[name])

    arm = {n: per[n] for n, (_, with_arm) in sequences(cfg).items() if with_arm}
    mocap = {n: per[n] for n in per if n not in arm}

    def worst(group, key, fn=max):
        name = fn(group, key=lambda n: group[n][key])
        return group[name][key], name

    result: dict = {}
    targets = {}
    for prefix, group in (("", arm), ("mocap_", mocap)):  # the Panda (dexgen run's default), the mocap wrist
        hand, hand_at = worst(group, "hand_speed_over_rated")
        past, past_at = worst(group, "past_range_rad")
        clear, clear_at = worst(group, "min_clearance_m", min)
        result.update({
            f"{prefix}hand_speed_over_rated": hand, f"{prefix}hand_speed_worst_sequence": hand_at,
            f"{prefix}past_range_rad": past, f"{prefix}past_range_worst_sequence": past_at,
            f"{prefix}min_clearance_m": clear, f"{prefix}min_clearance_sequence": clear_at,
            f"{prefix}ticks_touching_table": sum(p["ticks_touching_table"] for p in group.values()),
        })
        targets.update({f"{prefix}hand_speed_over_rated": at_most(hand, SPEED_TARGET),
                        f"{prefix}past_range_rad": at_most(past, PAST_RANGE_TARGET_RAD),
                        f"{prefix}min_clearance_m": at_least(clear, 0.0)})
    arm_speed, arm_at = worst(arm, "arm_speed_over_rated")
    result.update({"arm_speed_over_rated": arm_speed, "arm_speed_worst_sequence": arm_at, "sequences": per,
                   "seconds_each": cfg.seconds, "mujoco": mujoco.__version__})
    targets["arm_speed_over_rated"] = at_most(arm_speed, SPEED_TARGET)
    return with_targets(result, targets)
