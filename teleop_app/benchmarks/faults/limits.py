"""Limits and hold (issue 16 items 3, 4): teleop targets far beyond the joint ranges and the mocap wrist's box keep the
simulated joints and wrist within range and rated speed; "hold" with assist on and no controller holds the arm."""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from controller.world import ARM_Q_LOWER, ARM_Q_UPPER, ARM_QD_MAX, HAND_Q_LOWER, HAND_Q_UPPER, HAND_QD_MAX
from teleop_app.benchmarks.faults.report import fault_result
from teleop_app.benchmarks.faults.rig import STATE_DT_S, Rig, command_fields, state_rates
from teleop_app.nodes.lifecycle import Pacer
from teleop_app.nodes.robot_safety import SafetyConfig

SPEED_TOLERANCE = 1.05  # simulated joint/wrist speed may exceed the rated one by the servo's lag this much
PAST_RANGE_TOLERANCE_RAD = 0.01  # MuJoCo's joint limits are stiff constraints, not walls
WRIST_BOX_MIN = np.array(SafetyConfig().wrist_min_m)  # the robot's default workspace and wrist speed
WRIST_BOX_MAX = np.array(SafetyConfig().wrist_max_m)
WRIST_SPEED_M_S = SafetyConfig().wrist_speed_m_s


def _rogue_commands(rig: Rig, seconds: float, fields_at: Callable[[int], dict[str, Any]]) -> float:
    """Publish teleop commands at 100 Hz as a faulty source would (the glove is paused first, so they are the only
    ones); returns the monotonic start time."""
    rig.glove.pause()
    time.sleep(1.2)  # the retargeter's stream has ended: the robot takes a new publisher (restart_after_s)
    rig.teleop.wait_matched(5.0)
    t0 = time.monotonic()
    pacer = Pacer(100.0)
    for k in range(int(seconds * 100)):
        rig.teleop.publish(**fields_at(k))
        time.sleep(pacer.delay())
    return t0


def fault_arm_beyond_limits(rig: Rig, seconds: float = 2.0) -> dict[str, Any]:
    """Teleop arm targets 10x beyond the joint limits, flipping side every 0.5 s, and hand targets 5 rad beyond."""
    console = rig.console("console")
    console.send(estop=False, assist=False)

    def fields(k: int) -> dict[str, Any]:
        side = (k // 50) % 2
        return command_fields(np.where(side, HAND_Q_UPPER + 5, HAND_Q_LOWER - 5),
                              np.where(side, ARM_Q_UPPER * 10, ARM_Q_LOWER * 10))

    t0 = _rogue_commands(rig, seconds, fields)
    states = [m for _, m in rig.log.since(t0) if m["command_source"] == "teleop"]
    if len(states) < 20:
        return fault_result(3, "arm_beyond_limits", "the arm and hand stay within position and rated speed", False,
                            states=len(states))
    qd, _ = state_rates(states, "arm_q")
    _, target_steps = state_rates(states, "arm_q_target")
    _, hand_steps = state_rates(states, "hand_q_target")
    hand_qd, _ = state_rates(states, "hand_q")
    arm_q, hand_q = np.array([s["arm_q"] for s in states]), np.array([s["hand_q"] for s in states])
    past = float(max(np.max(arm_q - ARM_Q_UPPER), np.max(ARM_Q_LOWER - arm_q), 0.0))
    hand_past = float(max(np.max(hand_q - HAND_Q_UPPER), np.max(HAND_Q_LOWER - hand_q), 0.0))
    speed_ratio = float(np.max(qd / ARM_QD_MAX))
    hand_speed_ratio = float(np.max(hand_qd / HAND_QD_MAX))
    target_ratio = float(np.max(target_steps / (ARM_QD_MAX * STATE_DT_S)))
    hand_ratio = float(np.max(hand_steps / (HAND_QD_MAX * STATE_DT_S)))
    # The simulated joints themselves (issue 24 item 4), not only their targets: within rated speed and range.
    held = (speed_ratio <= SPEED_TOLERANCE and hand_speed_ratio <= SPEED_TOLERANCE and target_ratio <= 1.0 + 1e-6
            and hand_ratio <= 1.0 + 1e-6 and past <= PAST_RANGE_TOLERANCE_RAD and hand_past <= PAST_RANGE_TOLERANCE_RAD)
    return fault_result(3, "arm_beyond_limits", "arm and hand joints within their ranges and rated speeds",
                        held, None, arm_speed_over_rated=round(speed_ratio, 3), arm_target_step_over_rated=round(target_ratio, 3),
                        hand_target_step_over_rated=round(hand_ratio, 3), arm_past_limit_rad=round(past, 4),
                        arm_target_step_max_rad=round(float(np.max(target_steps)), 4),
                        hand_joint_speed_over_rated=round(hand_speed_ratio, 3), hand_joint_past_range_rad=round(hand_past, 4))


def fault_hold_with_assist_and_no_controller(rig: Rig, seconds: float = 1.0) -> dict[str, Any]:
    """Assist on and no controller action (no guidance node): "hold" must hold the arm too, while teleop moves it."""
    console = rig.console("console")
    console.send(estop=False, assist=True)
    home = np.array([0.0, 0.0, 0.0, -np.pi / 2, 0.0, np.pi / 2, -np.pi / 4])
    t0 = _rogue_commands(rig, seconds, lambda k: command_fields(np.zeros(16), home + 0.4 * np.sin(k / 20.0)))
    states = [m for _, m in rig.log.since(t0 + 0.1)]
    console.send(assist=False)
    sources = sorted({m["command_source"] for m in states})
    drift = float(np.max(np.abs(np.array([m["arm_q_target"] for m in states]) - states[0]["arm_q_target"]))) \
        if states else None
    said_hold = [m for m in states if m["command_source"] == "hold"]
    held = bool(states) and len(said_hold) == len(states) and drift is not None and drift < 1e-6
    return fault_result(4, "hold_means_hand_and_arm", "while the state says hold, the arm does not follow teleop", held,
                        None, arm_target_drift_rad=None if drift is None else round(drift, 4), sources=sources)


def fault_wrist_beyond_workspace(seconds: float = 1.5) -> dict[str, Any]:
    """Mocap wrist (--no-arm): wrist targets 5 m away, flipping side and orientation every 0.5 s."""
    rig = Rig(with_arm=False, retargeter=False)
    try:
        console = rig.console("console")
        console.send(estop=False)

        def fields(k: int) -> dict[str, Any]:
            side = (k // 50) % 2
            return command_fields(np.zeros(16), wrist_pos=(5.0, 5.0, 5.0) if side else (-5.0, -5.0, -5.0),
                                  wrist_quat=(0.0, 1.0, 0.0, 0.0) if side else (1.0, 0.0, 0.0, 0.0))

        t0 = _rogue_commands(rig, seconds, fields)
        states = [m for _, m in rig.log.since(t0) if m["command_source"] == "teleop"]
    finally:
        rig.close()
    if len(states) < 20:
        return fault_result(3, "wrist_beyond_workspace", "the mocap wrist stays in its box at its speed limit", False)
    pos = np.array([s["hand_base_pos"] for s in states])
    sim_t = np.array([s["sim_time_s"] for s in states])
    dt = np.diff(sim_t)
    ok = dt > 0
    speed = float(np.max(np.linalg.norm(np.diff(pos, axis=0)[ok], axis=1) / dt[ok]))
    outside = float(max(np.max(pos - WRIST_BOX_MAX), np.max(WRIST_BOX_MIN - pos), 0.0))
    held = speed <= WRIST_SPEED_M_S * SPEED_TOLERANCE and outside <= 0.01
    return fault_result(3, "wrist_beyond_workspace", f"the mocap wrist stays in its box (1 cm) at <= {WRIST_SPEED_M_S:g} m/s", held, None,
                        wrist_speed_max_m_s=round(speed, 3), outside_box_m=round(outside, 4))
