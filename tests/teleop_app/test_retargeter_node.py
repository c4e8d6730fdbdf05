"""Retargeter node on a real Zenoh session: good frames become commands; NaN, time going back and jumps are rejected
and counted while the last good command holds; a silent glove stops the commands (so the robot holds)."""
import time

import numpy as np
import pytest

from controller.world import HAND_Q_LOWER, HAND_Q_UPPER
from teleop_app.bus import Bus, encode, find_free_base_port, keys
from teleop_app.glove.scripts import named_script
from teleop_app.glove.synthetic import SyntheticSource
from teleop_app.nodes.retargeter import RetargeterNode, RetargeterNodeConfig
from teleop_app.topology import NODE_TABLE, TopologyConfig


@pytest.fixture
def rig():
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    node_bus = Bus(topo.bus_for("retargeter"), node="retargeter")
    glove_bus = Bus(topo.bus_for("input"), node="input")
    node = RetargeterNode(RetargeterNodeConfig(with_arm=False), node_bus)
    pub = glove_bus.publisher(keys.GLOVE_FRAME)
    assert pub.wait_matched(5.0)
    source = SyntheticSource(named_script("power_grasp"))
    yield node, pub, source
    node_bus.close()
    glove_bus.close()


def send_until_seen(node, pub, msg, timeout_s=3.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.put(msg)
        time.sleep(0.02)
        out = node.tick(0.01)
        if out is not None and out["glove_seq"] == msg["seq"]:
            return out
    return None


def rejected(node, reason):
    return node.bus.counters().get(keys.GLOVE_FRAME, {}).get("rejected", {}).get(reason, 0)


def test_good_then_bad_frames(rig):
    node, pub, source = rig
    now = time.time()
    good = source.sample(1.0, seq=1, t_s=now).to_message()
    out = send_until_seen(node, pub, good)
    assert out is not None, "a good glove frame never became a teleop command"
    assert np.all(out["hand_q_target"] >= HAND_Q_LOWER) and np.all(out["hand_q_target"] <= HAND_Q_UPPER)
    assert out["keypoints"].shape == (8, 3)
    last_q = out["hand_q_target"].copy()

    # NaN keypoints, a frame from the past, and a 50 cm wrist jump: all rejected, all counted.
    nan = source.sample(1.1, seq=2, t_s=now + 0.1).to_message()
    nan["keypoints"] = nan["keypoints"].copy()
    nan["keypoints"][3, 1] = np.nan
    pub.put_raw(encode(nan))
    past = source.sample(1.1, seq=3, t_s=now - 5.0).to_message()
    pub.put(past)
    jump = source.sample(1.1, seq=4, t_s=now + 0.2).to_message()
    jump["wrist_pos"] = jump["wrist_pos"] + np.array([0.5, 0.0, 0.0], dtype=np.float32)
    pub.put(jump)
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and not (
        rejected(node, "schema.non_finite") and rejected(node, "stale.time") and rejected(node, "jump.wrist")
    ):
        time.sleep(0.02)
    counts = node.bus.counters()[keys.GLOVE_FRAME]["rejected"]
    assert counts.get("stale.time") == 1 and counts.get("jump.wrist") == 1, counts
    assert sum(v for k, v in counts.items() if k.startswith("schema.")) == 1, counts
    out = node.tick(0.01)  # the last good command holds
    assert out is not None and out["glove_seq"] == 1 and np.allclose(out["hand_q_target"], last_q)

    # The glove goes silent: after stale_after_s the node stops commanding.
    time.sleep(node.cfg.stale_after_s + 0.05)
    assert node.tick(0.01) is None


def test_hand_command_follows_the_glove_frame_times(rig):
    """The node hands the retargeter each frame's time: a fist made between two 60 Hz frames is commanded at the
    hand's rated speed, not in one jump."""
    node, _, _ = rig
    open_hand, fist = SyntheticSource(named_script("open")), SyntheticSource(named_script("power_grasp"))
    now = time.time()
    node.on_frame(open_hand.sample(1.0, seq=1, t_s=now).to_message())
    q0 = node.hand_result.q.copy()
    node.on_frame(fist.sample(1.0, seq=2, t_s=now + 1 / 60).to_message())
    vmax = node.retargeter.config.max_joint_speed_rad_s
    assert np.abs(node.hand_result.q - q0).max() <= vmax / 60 + 1e-9
    assert np.abs(node.hand_result.q_solved - q0).max() > vmax / 60  # the solution itself jumped


def test_mocap_wrist_is_anchored_at_the_robots_reported_hand_pose():
    """No arm: the first frame calibrates against the hand base pose in robot/state (palm down stays palm down)."""
    from teleop_app.bus.examples import example

    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    node_bus, glove_bus = Bus(topo.bus_for("retargeter"), node="retargeter"), Bus(topo.bus_for("input"), node="input")
    robot_bus = Bus(topo.bus_for("robot"), node="robot")
    try:
        node = RetargeterNode(RetargeterNodeConfig(with_arm=False), node_bus)
        pub, state_pub = glove_bus.publisher(keys.GLOVE_FRAME), robot_bus.publisher(keys.ROBOT_STATE)
        assert pub.wait_matched(5.0) and state_pub.wait_matched(5.0)
        base_pos, palm_down = np.array([0.5, 0.1, 0.7]), np.array([0.0, 1.0, 0.0, 0.0])  # 180° about x
        deadline = time.monotonic() + 5.0
        while node.bus.last_received(keys.ROBOT_STATE, 0.5) is None and time.monotonic() < deadline:
            msg = dict(example("robot_state"), seq=int(time.monotonic() * 1e3), t_s=time.time(),
                       hand_base_pos=base_pos, hand_base_quat=palm_down)
            state_pub.put(msg)
            time.sleep(0.05)
        source = SyntheticSource(named_script("power_grasp"))
        out = send_until_seen(node, pub, source.sample(1.0, seq=1, t_s=time.time()).to_message())
        assert out is not None
        np.testing.assert_allclose(out["wrist_pos"], base_pos, atol=1e-6)
        assert abs(abs(float(np.dot(out["wrist_quat"], palm_down))) - 1.0) < 1e-6
    finally:
        for b in (node_bus, glove_bus, robot_bus):
            b.close()


class _SleepyWake:
    """An Event whose wait() always sleeps its whole timeout: a loop thread the scheduler does not run promptly."""

    def __init__(self):
        import threading

        self._e = threading.Event()

    def set(self):
        self._e.set()

    def clear(self):
        self._e.clear()

    def is_set(self):
        return self._e.is_set()

    def wait(self, timeout=None):
        time.sleep(min(timeout or 0.0, 0.5))
        return self._e.is_set()


def test_running_node_commands_a_frame_on_the_thread_that_delivered_it(rig):
    """Issue 26: a new frame is commanded at once on the bus thread, not handed to the loop's thread (whose wake-up
    waits for the scheduler); the loop's own filler commands run at 2 Hz here and its wake-up is slowed to 0.5 s."""
    import threading

    node, pub, source = rig
    node.cfg.rate_hz = 2.0
    node.wake = _SleepyWake()
    loop = threading.Thread(target=node.run, daemon=True)
    loop.start()
    try:
        now = time.time()
        frames = (source.sample(k * 0.02, seq=k, t_s=now + k * 0.02).to_message() for k in range(10_000))
        for _ in range(50):  # 1 s of frames: the first anchors the wrist (left to the loop), the rest follow
            pub.put(next(frames))
            time.sleep(0.02)
        before, lags_ms = node.published, []
        for _ in range(50):
            msg = next(frames)
            t0 = time.monotonic()
            pub.put(msg)
            while node.commanded_glove_seq != msg["seq"] and time.monotonic() - t0 < 1.0:
                time.sleep(0.001)
            lags_ms.append((time.monotonic() - t0) * 1e3)
            time.sleep(0.02)
        # 50 frames in ~1.1 s: (nearly) every one commanded at once; the 2 Hz filler alone would give ~2.
        assert node.published - before >= 45, node.published - before
        assert sorted(lags_ms)[len(lags_ms) // 2] < 50.0, lags_ms
    finally:
        node.stop()
        loop.join(timeout=3.0)


def test_a_bus_thread_behind_its_glove_lets_the_loop_command_the_newest_frame(rig):
    """Commanding on the bus thread must not queue frames behind it: with retarget() slower than the glove's frame
    interval, the newest frame is commanded soon after it is sent (not after every frame queued before it)."""
    import threading

    node, pub, source = rig
    slow = node.retargeter.retarget

    def retarget_slowly(*args, **kwargs):
        time.sleep(0.03)  # 30 ms per frame, frames every 10 ms
        return slow(*args, **kwargs)

    node.retargeter.retarget = retarget_slowly
    loop = threading.Thread(target=node.run, daemon=True)
    loop.start()
    try:
        now = time.time()
        last = None
        for k in range(100):  # 1 s of frames at 100 Hz
            last = source.sample(k * 0.01, seq=k, t_s=now + k * 0.01).to_message()
            pub.put(last)
            time.sleep(0.01)
        t0 = time.monotonic()
        while node.commanded_glove_seq != last["seq"] and time.monotonic() - t0 < 5.0:
            time.sleep(0.002)
        lag_s = time.monotonic() - t0
        # Every frame commanded in turn would take 3 s and end ~2 s late; the newest comes within a few commands.
        assert node.commanded_glove_seq == last["seq"] and lag_s < 0.4, lag_s
    finally:
        node.stop()
        loop.join(timeout=3.0)
