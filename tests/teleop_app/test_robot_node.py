"""Robot node in a second process over a real Zenoh session: command in -> state out; stale stream -> hold; bad input survives."""
import contextlib
import subprocess
import sys
import time

import numpy as np
import pytest

from controller.world import DEFAULT_HAND_Q, HAND_Q_LOWER, HAND_Q_UPPER, HandKinematics
from helpers import wait_for
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.nodes.robot import decide
from teleop_app.topology import NODE_TABLE, TopologyConfig


@pytest.fixture(scope="module")
def rig():
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    proc = subprocess.Popen(
        [sys.executable, "-m", "teleop_app.cli", "node", "robot", "--base-port", str(topo.base_port), "--insecure",
         "--set", "world.with_arm=true"],
    )
    bus = Bus(topo.bus_for("driver"), node="driver")
    state = bus.latest(keys.ROBOT_STATE)
    health = bus.latest(keys.health("robot"))
    pub = bus.publisher(keys.TELEOP_COMMAND)
    config = bus.publisher(keys.APP_CONFIG)
    try:
        assert wait_for(lambda: state.get(0.5), 30.0) is not None, "robot node never published state"
        # A robot holds until it has an app/config (see tests/faults): give it one, assist off.
        assert config.wait_matched(5.0)
        config.publish(assist=False, guidance_strength=1.0, ddim_steps=10, mode="default", input_source="live",
                       object_name="cube_large", estop=False)
        assert wait_for(lambda: (s := state.get(0.5)) is not None and s["safety"]["config"] == "current", 5.0)
        yield topo, bus, state, health, pub, proc
    finally:
        bus.close()
        proc.terminate()
        proc.wait(10)


# The console's app/config fields but the object and extra (reset_seq), which the in-process tests vary.
CONSOLE_FIELDS = dict(assist=False, guidance_strength=1.0, ddim_steps=10, mode="default", input_source="synthetic",
                      estop=False)


@contextlib.contextmanager
def _robot_node_in_process(**cfg):
    """(node, bus, config): a RobotNode (mocap wrist, cube_large; cfg: more RobotNodeConfig fields) on its own bus in
    this process, a driver's bus beside it, and that bus's app/config publisher, matched with the node."""
    from controller.world import WorldConfig
    from teleop_app.nodes.robot import RobotNode, RobotNodeConfig

    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    with Bus(topo.bus_for("robot"), node="robot") as robot_bus, Bus(topo.bus_for("driver"), node="driver") as bus:
        node = RobotNode(RobotNodeConfig(world=WorldConfig(with_arm=False, object_name="cube_large"),
                                         heartbeat_hz=0.5, **cfg), robot_bus)
        config = bus.publisher(keys.APP_CONFIG)
        assert config.wait_matched(5.0)
        yield node, bus, config


def command(q, arm_q=None):
    kin = HandKinematics()
    fields = dict(glove_seq=0, hand_q_target=q, keypoints=kin.keypoints(np.clip(q, HAND_Q_LOWER, HAND_Q_UPPER)),
                  wrist_pos=np.array([0.4, 0.0, 0.5]), wrist_quat=np.array([1.0, 0, 0, 0]))
    if arm_q is not None:
        fields["arm_q_target"] = arm_q
    return fields


def test_command_in_state_out_then_stale_hold(rig):
    _, _, state, _, pub, proc = rig
    assert pub.wait_matched(5.0)
    target = np.linspace(0.1, 0.5, 16)
    target = np.clip(target, HAND_Q_LOWER + 0.05, HAND_Q_UPPER - 0.05)
    deadline = time.monotonic() + 5.0
    seen = None
    while time.monotonic() < deadline:  # a live stream at 50 Hz
        pub.publish(**command(target))
        s = state.get(0.2)
        if s is not None and s["command_source"] == "teleop" and np.allclose(s["hand_q_target"], target, atol=1e-6):
            seen = s
            break
        time.sleep(0.02)
    assert seen is not None, "the commanded target never showed up in robot/state"
    assert seen["stale"] is False
    # The hand moves toward the target.
    moved = wait_for(lambda: (s := state.get(0.2)) is not None and np.abs(s["hand_q"] - target).max() < 0.15, 5.0)
    assert moved
    # Stop publishing: within ~200 ms the node reports stale and holds the last target.
    time.sleep(0.4)
    s = state.get(0.2)
    assert s["stale"] is True and s["command_source"] == "hold"
    assert np.allclose(s["hand_q_target"], target, atol=1e-6)
    assert s["stale_holds"] >= 1 and s["stale_holds"] > seen["stale_holds"]  # counted for the console's warning
    assert proc.poll() is None


def test_saturated_command_is_clamped(rig):
    _, _, state, _, pub, _ = rig
    crazy = np.full(16, 10.0)
    for _ in range(100):
        pub.publish(**command(crazy))
        s = state.get(0.2)
        if s is not None and s["command_source"] == "teleop" and np.allclose(s["hand_q_target"], HAND_Q_UPPER):
            break
        time.sleep(0.02)
    assert np.allclose(s["hand_q_target"], HAND_Q_UPPER)
    assert np.all(s["hand_q"] <= HAND_Q_UPPER + 0.02)


def test_garbage_is_counted_and_node_survives(rig):
    _, _, state, health, pub, proc = rig
    for payload in (b"\x00garbage", b"\x81\xa6schema\xa4nope", b""):
        pub.put_raw(payload)
    def rejected():
        hb = health.get(2.0)
        if hb is None:
            return None
        c = hb["counters"].get(keys.TELEOP_COMMAND, {})
        return c if c.get("rejected_total", 0) >= 3 else None
    counts = wait_for(rejected, 10.0)
    assert counts is not None, f"heartbeat never counted the rejections: {health.get()}"
    assert proc.poll() is None
    assert state.get(0.5) is not None  # still publishing


def test_decide_rules():
    teleop = {"hand_q_target": np.ones(16), "wrist_pos": np.zeros(3), "wrist_quat": np.array([1.0, 0, 0, 0])}
    action = {"hand_q_target": np.full(16, 2.0)}
    cfg = {"assist": True, "estop": False}
    d = decide(teleop, action, cfg, default_assist=False)
    assert d.source == "controller" and d.hand_q[0] == 2.0
    d = decide(teleop, None, cfg, default_assist=False)  # assist on, controller silent -> hold, not raw teleop
    assert d.source == "hold" and d.stale and d.hand_q is None
    d = decide(teleop, action, {"assist": False, "estop": False}, default_assist=True)
    assert d.source == "teleop" and d.hand_q[0] == 1.0
    d = decide(teleop, action, {"assist": False, "estop": True}, default_assist=False)
    assert d.source == "estop" and d.hand_q is None and d.arm_q is None and d.wrist_pose is None


def test_follows_the_consoles_object_and_reset_without_jumping_the_hand():
    from controller.world import DEFAULT_HAND_Q

    with _robot_node_in_process(reset_hold_s=0.2) as (node, bus, config):
        teleop = bus.publisher(keys.TELEOP_COMMAND)
        assert teleop.wait_matched(5.0)

        def send(object_name, reset_seq):
            sent = config.publish(**CONSOLE_FIELDS, object_name=object_name, extra={"reset_seq": reset_seq})
            assert wait_for(lambda: (m := node.bus.last_received(keys.APP_CONFIG)) is not None and m["seq"] == sent["seq"], 5.0)

        send("cube_large", 3)  # the first config is the baseline: no reset
        s = node.tick()
        assert node.resets == 0 and s["object_name"] == "cube_large"
        # The mocap wrist's pose travels in the state (the console draws the hand there).
        np.testing.assert_allclose(s["hand_base_pos"], node.world.hand_base_pose()[0])
        assert s["hand_base_quat"].shape == (4,)
        curled = np.clip(DEFAULT_HAND_Q + 0.6, HAND_Q_LOWER, HAND_Q_UPPER)
        teleop.publish(**command(curled))
        assert wait_for(lambda: node.bus.last_received(keys.TELEOP_COMMAND, 0.2) is not None, 5.0)
        for _ in range(60):  # the target eases there at the hand's rated speed (tests/faults/test_limits.py)
            teleop.publish(**command(curled))
            s = node.tick()
            if np.allclose(s["hand_q_target"], curled):
                break
        assert s["command_source"] == "teleop" and np.allclose(s["hand_q_target"], curled)
        # Another object: the world is rebuilt with it, in its reset pose, and holds it for reset_hold_s.
        send("ball", 3)
        s = node.tick()
        assert s["object_name"] == "ball" and node.world.cfg.object_name == "ball" and node.resets == 1
        assert s["command_source"] == "reset" and np.allclose(s["hand_q_target"], DEFAULT_HAND_Q)
        assert np.abs(s["hand_q"] - DEFAULT_HAND_Q).max() < 0.05, "the hand jumped away from the reset pose"
        # Reset (reset_seq goes up): same object, reset again; an unknown object is refused and kept.
        for _ in range(30):  # past the hold: the command applies again
            teleop.publish(**command(curled))
            s = node.tick()
        assert s["command_source"] == "teleop"
        send("ball", 4)
        s = node.tick()
        assert node.resets == 2 and s["command_source"] == "reset" and np.allclose(s["hand_q_target"], DEFAULT_HAND_Q)
        send("no_such_object", 4)
        s = node.tick()
        assert s["object_name"] == "ball" and node.resets == 2
        send("ball", 0)  # a fresh console counting from 0: not a reset
        node.tick()
        assert node.resets == 2


def test_reset_mid_run_keeps_real_time():
    """A reset sets sim time back to 0; the pacing must re-anchor, not run flat out to catch up (issue 15, item 3)."""
    import threading

    with _robot_node_in_process(speed=1.0) as (node, _, config):
        base = dict(CONSOLE_FIELDS, object_name="cube_large")
        config.publish(**base, extra={"reset_seq": 0})
        runner = threading.Thread(target=node.run, daemon=True)
        runner.start()
        try:
            time.sleep(2.5)  # 2.5 s of sim time to "catch up" on after the reset, on the old pacing
            assert node.resets == 0
            config.publish(**base, extra={"reset_seq": 1})
            assert wait_for(lambda: node.resets == 1, 5.0)
            wall0, sim0 = time.monotonic(), node.world.sim_time_s
            time.sleep(1.5)
            rtf = (node.world.sim_time_s - sim0) / (time.monotonic() - wall0)
        finally:
            node.stop()
            runner.join(10)
        assert 0.8 < rtf < 1.2, f"real-time factor {rtf:.2f} after a reset (sim time fast-forwarded)"


def test_command_age_counts_from_the_glove_frames_own_stamp_where_the_clocks_agree():
    """Issue 24 item 7: the chained age (glove_age_s + since arrival) misses the hops glove -> retargeter -> robot;
    the frame's own stamp has them. It is taken only within clocks_agree_s of the chained age."""
    from teleop_app.nodes.robot_safety import stream_age_s

    now_ns, wall = 10_000_000_000, 1000.0
    msg = {"glove_age_s": 0.150, "glove_t_s": wall - 0.185}  # 150 ms chained + 35 ms of hops
    assert stream_age_s(msg, now_ns, now_ns) == pytest.approx(0.150)  # no wall clock given: chained
    assert stream_age_s(msg, now_ns, now_ns, wall, clocks_agree_s=0.05) == pytest.approx(0.185)
    assert stream_age_s(msg, now_ns, now_ns, wall, clocks_agree_s=0.0) == pytest.approx(0.150)
    behind = {"glove_age_s": 0.150, "glove_t_s": wall - 5.0}  # the glove's clock far behind: not compared
    assert stream_age_s(behind, now_ns, now_ns, wall, clocks_agree_s=0.05) == pytest.approx(0.150)
    ahead = {"glove_age_s": 0.150, "glove_t_s": wall + 1.0}
    assert stream_age_s(ahead, now_ns - 20_000_000, now_ns, wall, clocks_agree_s=0.05) == pytest.approx(0.170)


def test_the_estop_state_file_missing_unreadable_and_kept(tmp_path, rig_state_dir):
    """A rig that never had an e-stop starts released; a file it cannot read starts it ENGAGED (it cannot know);
    an in-process chain on a MemoryBus keeps no file at all."""
    from teleop_app.bus.memory import MemoryBus
    from teleop_app.nodes.estop_state import UNREADABLE_ORIGIN, EstopState, load_estop_state, save_estop_state
    from teleop_app.nodes.robot import RobotNode, RobotNodeConfig
    from teleop_app.nodes.robot_safety import EstopLatch

    path = tmp_path / "rig" / "estop.json"
    assert load_estop_state(path) == EstopState()
    path.parent.mkdir()
    path.write_text("{not json")
    assert load_estop_state(path) == EstopState(True, UNREADABLE_ORIGIN, {})
    save_estop_state(path, EstopState(True, "console:1:a", {"console:1:a": 7}))
    latch = EstopLatch(path)
    assert latch.snapshot()[:2] == (True, "console:1:a")
    latch.update({"estop": False, "seq": 7, "extra": {"origin": "console:1:a"}})  # not after its e-stop
    assert latch.snapshot()[0]
    latch.update({"estop": False, "seq": 8, "extra": {"origin": "console:1:a"}})
    latch.persist()
    assert not latch.snapshot()[0] and load_estop_state(path) == EstopState()
    RobotNode(RobotNodeConfig(), MemoryBus()).tick()
    assert list(rig_state_dir.iterdir()) == []


def test_each_hold_names_its_cause_and_the_late_node():
    """Issue 25.4: the robot's state carries the reason code of each hold and the counts per reason, so the page can
    say what the log says (input late vs. nothing sent vs. the guidance service late)."""
    with _robot_node_in_process() as (node, bus, config):
        teleop = bus.publisher(keys.TELEOP_COMMAND)
        assert teleop.wait_matched(5.0)
        sent = config.publish(**CONSOLE_FIELDS, object_name="cube_large")
        assert wait_for(lambda: (m := node.bus.last_received(keys.APP_CONFIG)) is not None and m["seq"] == sent["seq"], 5.0)
        q = np.clip(DEFAULT_HAND_Q, HAND_Q_LOWER, HAND_Q_UPPER)

        def follow():
            for _ in range(100):
                teleop.publish(**command(q))
                time.sleep(0.01)
                if (s := node.tick())["command_source"] == "teleop":
                    return s
            raise AssertionError("the robot never followed the teleop command")

        def hold_after(send_old: bool):
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                if send_old:  # commands keep coming, but from a glove frame 0.3 s old: the input is late
                    teleop.publish(**command(q), glove_age_s=0.3)
                time.sleep(0.02)
                if (s := node.tick())["stale"]:
                    return s
            raise AssertionError("the robot never held")

        follow()
        s = hold_after(send_old=True)
        assert s["safety"]["stale_reason"] == "teleop_input_old"
        causes = s["safety"]["stale_causes"]
        assert causes["teleop_input_old"]["holds"] == 1 and causes["teleop_input_old"]["late"] == "input"
        follow()
        s = hold_after(send_old=False)  # nothing comes at all
        assert s["safety"]["stale_reason"] == "teleop_missing"
        # Assist on: the hand follows the controller's action; then actions stop while teleop commands stay fresh:
        # the guidance service is the late node.
        action = bus.publisher(keys.CONTROLLER_ACTION)
        assert action.wait_matched(5.0)
        sent = config.publish(**{**CONSOLE_FIELDS, "assist": True}, object_name="cube_large")
        assert wait_for(lambda: (m := node.bus.last_received(keys.APP_CONFIG)) is not None and m["seq"] == sent["seq"], 5.0)
        for _ in range(100):
            teleop.publish(**command(q))
            action.publish(command_seq=0, hand_q_target=q, keypoint_offsets=np.zeros((2, 8, 3)), input_offsets=np.zeros((2, 8, 3)),
                           assist=True, guidance_strength=1.0, ddim_steps=10, latency_ms=5.0)
            time.sleep(0.01)
            if node.tick()["command_source"] == "controller":
                break
        else:
            raise AssertionError("the robot never followed the controller")
        for _ in range(300):
            teleop.publish(**command(q))
            time.sleep(0.01)
            if (s := node.tick())["stale"]:
                break
        assert s["stale"] and s["safety"]["stale_reason"] == "action_missing"
        causes = s["safety"]["stale_causes"]
        assert causes["action_missing"]["late"] == "guidance" and sum(c["holds"] for c in causes.values()) == 3
        assert "late: guidance" in causes["action_missing"]["why"]


def test_a_holds_reason_judges_the_input_age_as_the_decision_does():
    """The hold's reason (and its log line's input age) uses the frame's own stamp where the clocks agree, as the
    freshness rule that made the robot hold: before, it counted the chained age only, and said "120 ms old" of a
    command the robot had refused as older than 200 ms."""
    from teleop_app.nodes.robot import RobotNodeConfig
    from teleop_app.nodes.robot_safety import stream_age_s
    from teleop_app.nodes.stale_causes import check_stream, describe

    agree = RobotNodeConfig().clocks_agree_s
    now_ns, now_wall = time.monotonic_ns(), time.time()
    msg = {"glove_age_s": 0.15, "glove_t_s": now_wall - 0.24}  # the stamp says 240 ms; the hops' sum says 150 ms

    class Reader:
        def get_stamped(self, _max_age_s):
            return msg, now_ns

    decided = stream_age_s(msg, now_ns, now_ns, now_wall, agree)
    assert decided == pytest.approx(0.24, abs=0.005)  # over the 200 ms limit: what the robot held for
    check = check_stream(Reader(), 0.2, now_ns, now_wall, agree)
    assert check.state == "input_old" and check.age_ms == pytest.approx(240.0, abs=5.0)
    assert "input 240 ms old" in describe("teleop_input_old", 0.2, check)
