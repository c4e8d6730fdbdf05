"""Items 3, 4 and 14 (resume) of issue 16: whatever the source, the robot node keeps the arm within its joint limits,
rated speeds and accelerations, the mocap wrist in its box at its speed, the hand at its rated speed; "hold" holds hand
and arm; a resumed stream eases back instead of jumping. Each runs a RobotNode on a real bus, ticked here."""
import time

import numpy as np
import pytest

from controller import world
from faults_helpers import config_fields, wait_for
from teleop_app.benchmarks import limits as limits_bench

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
    # The simulated fingers themselves, not only their targets (issue 24 item 4).
    hand_qd = _steps(states, "hand_q") / DT
    assert np.all(hand_qd <= world.HAND_QD_MAX * 1.05), f"simulated hand speed {np.max(hand_qd / world.HAND_QD_MAX):.2f}x"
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


@pytest.mark.parametrize("sequence", ["random_every_0.2s", "hand_flip_1s", "flip_0.3s", "wrist_low_every_0.5s",
                                      "wrist_random_every_0.2s"])
def test_the_worst_target_sequences_keep_the_simulated_joints_within_rated_speed_and_off_the_table(sequence):
    """Through the robot's own limits, read after every physics step: joints ≤ 1.05× rated and ≤ 0.01 rad past
    their ranges, and the hand never touches the table (before: 6.2× and 0.12 rad with the hand struck on it)."""
    cfg = limits_bench.Config()
    targets, with_arm = limits_bench.sequences(cfg)[sequence]
    worst = limits_bench.run_sequence(targets, 3.0, 0, cfg.safety, with_arm)
    assert worst["hand_speed_over_rated"] <= 1.05, worst
    assert worst["arm_speed_over_rated"] <= 1.05, worst
    assert worst["past_range_rad"] <= 0.01, worst
    assert worst["ticks_touching_table"] == 0 and worst["min_clearance_m"] > 0.0, worst


def test_the_robot_node_keeps_the_hand_above_the_table(robot_rig):
    """Random arm targets far beyond the limits, held 0.2 s each, drive the hand towards the table: the robot
    node brakes in time (`table_clearance` in the state) and the hand never touches it."""
    rig = robot_rig(with_arm=True)
    rig.send_config()
    rng = np.random.default_rng(3)
    states, touched = [], 0
    for k in range(300):
        if k % 20 == 0:
            arm = rng.uniform(world.ARM_Q_LOWER * 10, world.ARM_Q_UPPER * 10)
            hand = rng.uniform(world.HAND_Q_LOWER - 1, world.HAND_Q_UPPER + 1)
        rig.send_teleop(hand, arm_q=arm)
        states.append(rig.node.tick())
        touched += rig.node.world.contacts_summary()["hand_on_table"]
    acted = set().union(*(s["safety"]["limited"] for s in states))
    assert "table_clearance" in acted
    assert states[-1]["safety"]["limit_counts"]["table_clearance"] > 0
    assert touched == 0
    qd = _steps(states, "arm_q") / DT
    assert np.all(qd <= world.ARM_QD_MAX * 1.05), f"simulated arm speed {np.max(qd / world.ARM_QD_MAX):.2f}x rated"


def test_the_mocap_wrist_target_changes_speed_within_its_acceleration_limits():
    """Random wrist poses every tick: the target's linear and angular speed change by ≤ the wrist's acceleration limits (4 m/s², 8 rad/s²) (a
    speed that flipped at once shook the fingers to 2.4× their rated speed)."""
    from controller.world.transforms import quat_conjugate, quat_multiply, quat_to_rotvec
    from teleop_app.nodes.robot_safety import SafetyConfig, WristLimiter

    cfg, dt = SafetyConfig(), 0.01
    wrist = WristLimiter(cfg)
    wrist.reset(np.array([0.5, 0.0, 0.6]), np.array([1.0, 0, 0, 0]))
    rng = np.random.default_rng(0)
    v_prev = w_prev = np.zeros(3)
    for _ in range(300):
        quat = rng.normal(size=4)
        base_pos, base_quat = wrist.base_pos.copy(), wrist.base_quat.copy()
        (pos, q), _ = wrist.limit(rng.uniform(-1, 2, size=3), quat / np.linalg.norm(quat), dt)
        wrist.commit(dt)
        v = (pos - base_pos) / dt
        w = quat_to_rotvec(quat_multiply(quat_conjugate(base_quat), q)) / dt
        assert np.linalg.norm(v) <= cfg.wrist_speed_m_s + 1e-9 and np.linalg.norm(w) <= cfg.wrist_turn_speed_rad_s + 1e-9
        assert np.linalg.norm(v - v_prev) <= cfg.wrist_accel_m_s2 * dt + 1e-9
        # w is in each step's own base frame; consecutive frames differ by ≤ 0.025 rad: ≤ 0.07 rad/s of slack.
        assert np.linalg.norm(w - w_prev) <= cfg.wrist_turn_accel_rad_s2 * dt + 0.07
        assert np.all(pos >= np.asarray(cfg.wrist_min_m) - 1e-9) and np.all(pos <= np.asarray(cfg.wrist_max_m) + 1e-9)
        v_prev, w_prev = v, w
