"""Clutch and finger pause in the retargeter node (app_config extra.clutch_engaged / extra.fingers_paused): with the
clutch out the wrist target holds while the operator's hand moves; clutch in re-anchors, so the target resumes from
where it was held, without a jump; paused fingers hold their targets while the wrist still drives."""
import dataclasses
import time

import numpy as np
import pytest

from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.glove.scripts import named_script
from teleop_app.glove.synthetic import SyntheticSource
from teleop_app.nodes.retargeter import RetargeterNode, RetargeterNodeConfig
from teleop_app.topology import NODE_TABLE, TopologyConfig
from web.settings import ConsoleSettings


@pytest.fixture
def rig():
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    node_bus = Bus(topo.bus_for("retargeter"), node="retargeter")
    glove_bus = Bus(topo.bus_for("input"), node="input")
    console_bus = Bus(topo.bus_for("console"), node="console")
    node = RetargeterNode(RetargeterNodeConfig(with_arm=False), node_bus)
    glove = glove_bus.publisher(keys.GLOVE_FRAME)
    config = console_bus.publisher(keys.APP_CONFIG)
    assert glove.wait_matched(5.0) and config.wait_matched(5.0)
    yield node, glove, config
    for b in (node_bus, glove_bus, console_bus):
        b.close()


class _Operator:
    """Glove frames of the demo script (open 0-2 s, ..., power grasp 5-8 s) with the wrist sliding along world +x."""

    def __init__(self, glove):
        self.glove = glove
        self.source = SyntheticSource(named_script("demo"))
        self.seq = 0
        self.x = 0.0

    def send(self, node, dx=0.0, t_script=None):
        self.seq += 1
        self.x += dx
        f = self.source.sample(t_script if t_script is not None else 0.5 + 0.02 * self.seq, seq=self.seq,
                               t_s=time.time())
        msg = dataclasses.replace(f, wrist_pos=f.wrist_pos * 0 + np.array([0.4 + self.x, 0.0, 0.2])).to_message()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            self.glove.put(msg)
            time.sleep(0.01)
            out = node.tick(0.01)
            if out is not None and out["glove_seq"] == self.seq:
                return out
        raise AssertionError(f"glove frame {self.seq} never became a command")


def _set(node, config, **extra):
    config.publish(**ConsoleSettings(input_source="live", **extra).app_config_fields("test"))
    want = (extra.get("clutch_engaged", True), extra.get("fingers_paused", False))
    deadline = time.monotonic() + 3.0
    while node.operator_switches() != want:
        assert time.monotonic() < deadline, "app_config never reached the retargeter"
        time.sleep(0.01)


def test_clutch_holds_the_wrist_and_reengaging_reanchors_without_a_jump(rig):
    node, glove, config = rig
    op = _Operator(glove)
    _set(node, config, clutch_engaged=True)
    start = op.send(node)["wrist_pos"].copy()
    moved = op.send(node, dx=0.03)["wrist_pos"]
    assert moved[0] - start[0] == pytest.approx(0.03, abs=2e-3)  # engaged: the target follows the hand

    _set(node, config, clutch_engaged=False)
    held = op.send(node, dx=0.05)["wrist_pos"].copy()
    for _ in range(3):  # the operator moves their hand back 15 cm: the robot does not follow
        out = op.send(node, dx=-0.05)
        assert np.allclose(out["wrist_pos"], held, atol=1e-9)
    assert np.allclose(held, moved, atol=1e-9)  # held where the clutch went out

    _set(node, config, clutch_engaged=True)
    again = op.send(node)["wrist_pos"]
    assert np.allclose(again, held, atol=1e-6), "re-engaging jumped"
    after = op.send(node, dx=0.02)["wrist_pos"]
    assert after[0] - held[0] == pytest.approx(0.02, abs=2e-3)  # and follows the hand from there


def test_paused_fingers_hold_their_targets_while_the_wrist_drives(rig):
    node, glove, config = rig
    op = _Operator(glove)
    _set(node, config)
    open_q = op.send(node, t_script=0.5)["hand_q_target"].copy()
    _set(node, config, fingers_paused=True)
    paused = op.send(node, t_script=0.5, dx=0.02)
    held_q = paused["hand_q_target"].copy()
    for t in (6.5, 7.0):  # the glove closes into a power grasp: the paused hand does not
        out = op.send(node, t_script=t, dx=0.02)
        assert np.allclose(out["hand_q_target"], held_q)
    assert out["wrist_pos"][0] - paused["wrist_pos"][0] == pytest.approx(0.04, abs=3e-3)
    _set(node, config, fingers_paused=False)
    closed = op.send(node, t_script=7.0)["hand_q_target"]
    assert np.abs(closed - open_q).max() > 0.3  # following again
