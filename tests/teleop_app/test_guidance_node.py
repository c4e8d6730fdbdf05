"""Guidance service on a real Zenoh session: robot state + teleop command in, a guided controller action out;
a missing checkpoint leaves the node up and silent (so the robot holds)."""
import time

import numpy as np
import pytest

from controller.model import GuidanceSettings
from controller.world import DEFAULT_HAND_Q, HAND_Q_LOWER, HAND_Q_UPPER, HandKinematics
from helpers import save_toy_checkpoint
from teleop_app.bus import Bus, MemoryBus, find_free_base_port, keys
from teleop_app.nodes.guidance import GuidanceNode, GuidanceNodeConfig
from teleop_app.topology import NODE_TABLE, TopologyConfig


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    import torch

    torch.manual_seed(0)
    return save_toy_checkpoint(tmp_path_factory.mktemp("ckpt"))


def robot_state(q):
    kin = HandKinematics()
    return dict(sim_time_s=0.0, hand_q=q, hand_qd=np.zeros(16), hand_q_target=q, keypoints=kin.keypoints(q),
                arm_q=np.zeros(7), arm_q_target=np.zeros(7), object_name="cube_large", object_pos=np.zeros(3),
                object_quat=np.array([1.0, 0, 0, 0]), contacts={}, command_source="teleop", stale=False)


def teleop_command(q):
    return dict(glove_seq=0, hand_q_target=q, keypoints=HandKinematics().keypoints(q),
                wrist_pos=np.zeros(3), wrist_quat=np.array([1.0, 0, 0, 0]))


def make_rig(ckpt):
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    node_bus = Bus(topo.bus_for("guidance"), node="guidance")
    other = Bus(topo.bus_for("robot"), node="robot")
    node = GuidanceNode(GuidanceNodeConfig(guidance=GuidanceSettings(checkpoint=str(ckpt), guidance_strength=0.5,
                                                                     ddim_steps=8)), node_bus)
    return node, node_bus, other


def feed(other, node, n=30):
    if not hasattr(other, "test_pubs"):  # one publisher per topic: a new one would restart seq and look stale
        other.test_pubs = (other.publisher(keys.ROBOT_STATE), other.publisher(keys.TELEOP_COMMAND))
    state_pub, cmd_pub = other.test_pubs
    state_pub.wait_matched(5.0)
    cmd_pub.wait_matched(5.0)
    q = np.clip(DEFAULT_HAND_Q + 0.3, HAND_Q_LOWER, HAND_Q_UPPER)
    outs = []
    for _ in range(n):
        state_pub.publish(**robot_state(DEFAULT_HAND_Q))
        cmd_pub.publish(**teleop_command(q))
        time.sleep(0.02)
        outs.append(node.tick())
    return [o for o in outs if o is not None]


def test_action_from_state_and_command(checkpoint):
    node, node_bus, other = make_rig(checkpoint)
    try:
        actions = feed(other, node)
        assert actions, "no controller action was produced"
        a = actions[-1]
        assert a["keypoint_offsets"].shape == (2, 8, 3) and a["input_offsets"].shape == (2, 8, 3)
        assert np.all(a["hand_q_target"] >= HAND_Q_LOWER - 1e-9) and np.all(a["hand_q_target"] <= HAND_Q_UPPER + 1e-9)
        assert a["guidance_strength"] == 0.5 and a["ddim_steps"] == 8 and a["latency_ms"] > 0
        # The command asks the fingers to move: its keypoint offsets are not zero.
        assert np.abs(a["input_offsets"]).max() > 1e-3
    finally:
        node_bus.close()
        other.close()


def test_inverse_dynamics_command_motion_guides_by_the_motion_the_command_causes(checkpoint):
    """command_motion="inverse_dynamics": the guidance target is the motion whose inverse dynamics is the command,
    not its FK offset; an unknown motion is refused when the node is configured."""
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    node_bus, other = Bus(topo.bus_for("guidance"), node="guidance"), Bus(topo.bus_for("robot"), node="robot")
    node = GuidanceNode(GuidanceNodeConfig(guidance=GuidanceSettings(
        checkpoint=str(checkpoint), guidance_strength=0.5, ddim_steps=8, command_motion="inverse_dynamics",
        command_squeeze=0.0, command_filter=0.0)), node_bus)
    try:
        actions = feed(other, node)
        assert actions, "no controller action was produced"
        a = actions[-1]
        command = np.clip(DEFAULT_HAND_Q + 0.3, HAND_Q_LOWER, HAND_Q_UPPER)  # what feed() sends
        expected = node.policy.motion_for_targets(node.history.flat(), command)
        np.testing.assert_allclose(a["input_offsets"], expected, atol=1e-6)
        fk = HandKinematics().keypoints(command) - HandKinematics().keypoints(DEFAULT_HAND_Q)
        assert np.abs(a["input_offsets"] - fk[None]).max() > 1e-4  # not the FK offset
    finally:
        node_bus.close()
        other.close()
    for bad, name in ((dict(command_motion="joint_space"), "command_motion"),
                      (dict(command_motion="fk", command_squeeze=0.5), "command_squeeze")):  # FK carries it already
        refused = GuidanceNode(GuidanceNodeConfig(guidance=GuidanceSettings(checkpoint=str(checkpoint), **bad)),
                               MemoryBus())
        assert refused.policy is None and name in refused.status  # up, silent, saying why


def test_missing_checkpoint_stays_up_and_silent(tmp_path):
    node, node_bus, other = make_rig(tmp_path / "nothing-here")
    try:
        assert node.policy is None
        assert feed(other, node, n=10) == []
        assert node.status.startswith("no checkpoint")
    finally:
        node_bus.close()
        other.close()


def test_assist_off_passes_raw_and_nonfinite_output_is_withheld(checkpoint):
    node, node_bus, other = make_rig(checkpoint)
    try:
        cfg_pub = other.publisher(keys.APP_CONFIG)
        cfg_pub.wait_matched(5.0)
        cfg_pub.publish(assist=False, guidance_strength=0.5, ddim_steps=8, mode="default", input_source="synthetic",
                        object_name="cube_large", estop=False)
        time.sleep(0.2)
        actions = feed(other, node, n=10)
        assert actions and actions[-1]["assist"] is False
        q_cmd = np.clip(DEFAULT_HAND_Q + 0.3, HAND_Q_LOWER, HAND_Q_UPPER)
        assert np.allclose(actions[-1]["hand_q_target"], q_cmd)
        assert np.allclose(actions[-1]["keypoint_offsets"], actions[-1]["input_offsets"])
        cfg_pub.publish(assist=True, guidance_strength=0.5, ddim_steps=8, mode="default", input_source="synthetic",
                        object_name="cube_large", estop=False)
        time.sleep(0.2)
        node.policy.act = lambda *a, **k: (np.full(16, np.nan), np.zeros((2, 8, 3)))
        assert feed(other, node, n=5) == []
        assert node.nonfinite > 0 and node.status.startswith("non-finite")
    finally:
        node_bus.close()
        other.close()
