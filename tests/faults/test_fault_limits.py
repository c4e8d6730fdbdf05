"""Items 3, 4 and 14 (resume) of issue 16: whatever the source, the robot node keeps the arm within its joint limits,
rated speeds and accelerations, the mocap wrist in its box at its speed, the hand at its rated speed; "hold" holds hand
and arm; a resumed stream eases back instead of jumping. Each runs a RobotNode on a real bus, ticked here."""
import time

import numpy as np

from controller import world
from faults_helpers import config_fields, wait_for

DT = 0.01  # the robot node's default state period


def _steps(states, field):
    a = np.array([s[field] for s in states])
    return np.abs(np.diff(a, axis=0))


def test_arm_targets_ten_times_beyond_limits_stay_within_position_speed_and_acceleration(robot_rig):
    rig = robot_rig(with_arm=True)
    rig.send_config()
    states = []
    for k in range(200):  # flip between 10x the lower and 10x the upper limits every 0.4 s
        side = (k // 40) % 2
        rig.send_teleop(np.where(side, world.HAND_Q_UPPER + 5, world.HAND_Q_LOWER - 5),
                        arm_q=np.where(side, world.ARM_Q_UPPER * 10, world.ARM_Q_LOWER * 10))
        states.append(rig.node.tick())
    assert {s["command_source"] for s in states} == {"teleop"}
    steps = _steps(states, "arm_q_target")
    assert np.all(steps <= world.ARM_QD_MAX * DT + 1e-9), f"arm target stepped {steps.max():.3f} rad in one tick"
    accel = np.abs(np.diff(np.diff([s["arm_q_target"] for s in states], axis=0), axis=0)) / DT**2
    assert np.all(accel <= world.ARM_QDD_MAX + 1e-6)
    arm_q = np.array([s["arm_q"] for s in states])
    assert np.all(arm_q <= world.ARM_Q_UPPER + 0.005) and np.all(arm_q >= world.ARM_Q_LOWER - 0.005)
    qd = np.abs(np.diff(arm_q, axis=0)) / DT
    assert np.all(qd <= world.ARM_QD_MAX * 1.05), f"simulated arm speed {np.max(qd / world.ARM_QD_MAX):.2f}x rated"
    hand_steps = _steps(states, "hand_q_target")
    assert np.all(hand_steps <= world.HAND_QD_MAX * DT + 1e-9)
    # The state says which limits acted, and counts them.
    acted = set().union(*(s["safety"]["limited"] for s in states))
    assert {"arm_position", "arm_speed", "arm_acceleration", "hand_position", "hand_speed"} <= acted
    assert states[-1]["safety"]["limit_counts"]["arm_speed"] > 0


def test_controller_actions_are_limited_too(robot_rig):
    rig = robot_rig(with_arm=True)
    rig.send_config(assist=True)
    states = []
    for k in range(30):
        side = k % 2
        sent = rig.action.publish(
            command_seq=0, hand_q_target=np.where(side, world.HAND_Q_UPPER, world.HAND_Q_LOWER),
            arm_q_target=np.where(side, world.ARM_Q_UPPER, world.ARM_Q_LOWER),
            keypoint_offsets=np.zeros((2, 8, 3)), input_offsets=np.zeros((2, 8, 3)), assist=True,
            guidance_strength=1.0, ddim_steps=10, latency_ms=1.0)
        # noqa below: the lambda runs inside this iteration (wait_for), so it sees this `sent`.
        assert wait_for(lambda: (m := rig.node.bus.last_received(rig.action.topic)) is not None  # noqa: B023
                        and m["seq"] == sent["seq"], 5.0)  # noqa: B023
        states.append(rig.node.tick())
    assert {s["command_source"] for s in states} == {"controller"}
    assert np.all(_steps(states, "hand_q_target") <= world.HAND_QD_MAX * DT + 1e-9)
    assert np.all(_steps(states, "arm_q_target") <= world.ARM_QD_MAX * DT + 1e-9)


def test_mocap_wrist_stays_in_its_box_at_its_speed(robot_rig):
    rig = robot_rig(with_arm=False)
    rig.send_config()
    states = []
    for k in range(150):
        side = (k // 50) % 2
        rig.send_teleop(np.zeros(16), wrist_pos=(5.0, 5.0, 5.0) if side else (-5.0, -5.0, -5.0),
                        wrist_quat=(0.0, 1.0, 0.0, 0.0) if side else (1.0, 0.0, 0.0, 0.0))
        states.append(rig.node.tick())
    pos = np.array([s["hand_base_pos"] for s in states])
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=1) / DT
    assert speed.max() <= 1.7 * 1.05, f"the wrist moved at {speed.max():.2f} m/s"
    box_lo, box_hi = np.array(rig.node.cfg.safety.wrist_min_m), np.array(rig.node.cfg.safety.wrist_max_m)
    assert np.all(pos <= box_hi + 0.01) and np.all(pos >= box_lo - 0.01)
    acted = set().union(*(s["safety"]["limited"] for s in states))
    assert {"wrist_workspace", "wrist_speed", "wrist_turn_speed"} <= acted


def test_hold_with_assist_on_and_no_controller_holds_the_arm_too(robot_rig):
    rig = robot_rig(with_arm=True)
    rig.send_config(assist=True)  # no controller action ever comes
    states = []
    for k in range(50):
        rig.send_teleop(np.zeros(16), arm_q=world.ARM_HOME_Q + 0.5 * np.sin(k / 8.0))
        states.append(rig.node.tick())
    assert {s["command_source"] for s in states} == {"hold"}
    drift = np.abs(np.array([s["arm_q_target"] for s in states]) - states[0]["arm_q_target"]).max()
    assert drift < 1e-9, f"the arm followed teleop by {drift:.3f} rad while the state said hold"
    assert {(s["safety"]["hand"], s["safety"]["arm"]) for s in states} == {("hold", "hold")}


def test_resume_after_a_stale_hold_ramps_back(robot_rig):
    rig = robot_rig(with_arm=False)
    rig.send_config()
    open_hand = np.clip(np.zeros(16), world.HAND_Q_LOWER, world.HAND_Q_UPPER)
    for _ in range(40):
        rig.send_teleop(open_hand)
        rig.node.tick()
    time.sleep(0.3)  # the stream stops (staleness is judged on the wall clock): hold
    for _ in range(30):
        s = rig.node.tick()
    assert s["stale"] and s["command_source"] == "hold"
    curled = np.clip(open_hand + 0.68, world.HAND_Q_LOWER, world.HAND_Q_UPPER)  # where the operator's hand is on resume
    states = []
    for _ in range(60):
        rig.send_teleop(curled)
        states.append(rig.node.tick())
    steps = _steps([s] + states, "hand_q_target").max(axis=1)
    rated = world.HAND_QD_MAX[0] * DT
    assert steps.max() <= rated + 1e-9, f"the hand target jumped {steps.max():.3f} rad in one tick on resume"
    assert steps[0] <= 0.2 * rated, "the first tick after the hold is not eased"
    assert np.allclose(states[-1]["hand_q_target"], curled), "the hand did not get there"


def test_a_robot_holds_until_it_has_an_app_config(robot_rig):
    rig = robot_rig(with_arm=True)
    states = []
    for _ in range(20):  # teleop streams, but no console has said whether e-stop or assist is on
        rig.send_teleop(np.full(16, 0.3), arm_q=world.ARM_HOME_Q + 0.2)
        states.append(rig.node.tick())
    assert {s["command_source"] for s in states} == {"no_config"}
    assert np.allclose(states[-1]["arm_q_target"], world.ARM_HOME_Q) and states[-1]["safety"]["config"] == "none"
    rig.config.publish(**config_fields(estop=True))
    assert wait_for(lambda: rig.node.tick()["command_source"] == "estop", 5.0)


def test_the_stale_hold_counts_from_the_glove_frames_stamp_and_comes_at_that_moment(robot_rig):
    """Issue 24 item 7: a command whose glove frame is 130 ms old by its own stamp, but only 100 ms by the chain
    (glove_age_s: 30 ms of glove -> retargeter -> robot hops unseen), arrives; nothing follows. The robot (running
    its own loop) must publish its hold 200 ms after the frame's stamp, not 200 ms by the chained age plus up to a
    state period (before: 230 ms and more)."""
    import threading

    from faults_helpers import command_fields
    from teleop_app.bus import keys

    rig = robot_rig(with_arm=False, require_config=False)
    states = []
    rig.bus.subscribe(keys.ROBOT_STATE, states.append)
    loop = threading.Thread(target=rig.node.run, daemon=True)
    loop.start()

    def hold_after_teleop(since):
        seen = states[since:]
        start = next((i for i, m in enumerate(seen) if m["command_source"] == "teleop"), None)
        return None if start is None else next((m for m in seen[start:] if m["stale"]), None)

    try:
        late = []
        for _ in range(3):
            assert wait_for(lambda: rig.node.world.sim_time_s > 0.6, 10.0)  # past the start's reset hold
            since = len(states)
            frame_t = time.time() - 0.130
            rig.teleop.publish(**command_fields(np.zeros(16)), glove_age_s=0.100, glove_t_s=frame_t)
            assert wait_for(lambda s=since: hold_after_teleop(s) is not None, 2.0), "no teleop, then hold"
            late.append((hold_after_teleop(since)["t_s"] - frame_t) * 1e3)
            time.sleep(0.3)
    finally:
        rig.node.stop()
        loop.join(5.0)
    assert sorted(late)[1] <= 215.0, f"hold {late} ms after the frame's stamp (200 ms promised)"
