"""Camera input end to end: the real hand video -> input node (MediaPipe) -> glove/frame -> retargeter -> robot, each
its own process over Zenoh; the robot's hand targets follow the video's hand. And a camera that cannot be used
leaves the input node running, saying why, with nothing published (so the robot holds)."""
import threading
import time

import numpy as np

from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.launcher import LaunchConfig, Launcher, NodeSpec
from teleop_app.nodes.input import InputNode, InputNodeConfig
from teleop_app.topology import NODE_TABLE, TopologyConfig


def test_video_hand_drives_the_robot_hand(hand_video):
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    launcher = Launcher(LaunchConfig(
        nodes=[NodeSpec("robot", ["world.with_arm=false", "require_config=false"]),  # no console in this rig
               NodeSpec("input", ["source=camera", f"camera.video={hand_video}", "camera.loop=true"]),
               NodeSpec("retargeter", ["with_arm=false"])],
        topology=topo, restart=False,
    ))
    bus = Bus(topo.bus_joining(), node="test")
    gloves, commands, states, health = [], [], [], []
    bus.subscribe(keys.GLOVE_FRAME, lambda m: gloves.append((m["source"], m.get("handedness"), m["seq"])))
    bus.subscribe(keys.TELEOP_COMMAND, lambda m: commands.append(m["hand_q_target"]))
    bus.subscribe(keys.ROBOT_STATE, lambda m: states.append((m["command_source"], m["hand_q_target"])))
    bus.subscribe(keys.health("input"), lambda m: health.append(m["status"]))
    runner = threading.Thread(target=launcher.run, kwargs={"duration_s": 120.0})
    runner.start()

    def teleop_targets():
        return np.array([s[1] for s in list(states) if s[0] == "teleop"]).reshape(-1, 16)

    # Until the robot has executed the hand's motion (the video's pinches), or 100 s on a crawling machine.
    deadline = time.monotonic() + 100.0
    while time.monotonic() < deadline and runner.is_alive():
        t = teleop_targets()
        if len(t) > 50 and np.ptp(t, axis=0).max() > 0.3 and len(gloves) > 20:
            break
        time.sleep(0.5)
    launcher.stop()
    runner.join(30)
    bus.close()
    assert not runner.is_alive()
    assert len(gloves) > 20, f"only {len(gloves)} glove frames from the video"
    assert {g[0] for g in gloves} == {"camera:video:human_hand_video.mp4"} and {g[1] for g in gloves} == {"right"}
    assert any(s.startswith("ok: video human_hand_video.mp4") and "tracking" in s for s in health), health[-3:]
    assert len(commands) > 20
    # The robot executes the retargeted targets, and they move with the hand (the video's pinches).
    targets = teleop_targets()
    assert len(targets) > 20
    assert np.ptp(targets, axis=0).max() > 0.3, np.ptp(targets, axis=0)


def test_an_absent_camera_keeps_the_input_node_up_and_silent():
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    with Bus(topo.bus_for("retargeter"), node="retargeter") as sub_bus, \
            Bus(topo.bus_for("input"), node="input") as bus:
        got = []
        sub_bus.subscribe(keys.GLOVE_FRAME, got.append)
        cfg = InputNodeConfig(source="camera", duration_s=0.6, heartbeat_hz=0, follow_config=False)
        cfg.camera.device = 57
        node = InputNode(cfg, bus, lenient=True)
        assert node.status.startswith("error: camera") and "no camera at device 57" in node.status
        stats = node.run()
        node.close()
    assert stats.published == 0 and got == []
