"""Helpers of the fault suite (issue 16): waiting, app/config and teleop command fields, a robot node rig, the bench rig
(teleop_app/benchmarks/faults/rig.py, shared with `dexgen bench faults`)."""
import functools
from contextlib import contextmanager

import numpy as np

import helpers
from controller.world import HAND_Q_LOWER, HAND_Q_UPPER, HandKinematics
from teleop_app.benchmarks.faults.rig import Rig, config_fields  # noqa: F401 - config_fields: the rig's app_config
from teleop_app.benchmarks.faults.rig import command_fields as rig_command_fields
from teleop_app.bus import keys

# The fault tests tick the node inside the predicate: poll at 200 Hz, so a few ticks take milliseconds.
wait_for = functools.partial(helpers.wait_for, period_s=0.005)


def command_fields(hand_q, arm_q=None, wrist_pos=(0.45, 0.0, 0.5), wrist_quat=(1.0, 0.0, 0.0, 0.0), **extra):
    """The rig's teleop command, with the keypoints of the (clipped) hand pose."""
    keypoints = HandKinematics().keypoints(np.clip(hand_q, HAND_Q_LOWER, HAND_Q_UPPER))
    return rig_command_fields(hand_q, arm_q, wrist_pos, wrist_quat, keypoints=keypoints, **extra)


class RobotRig:
    """A RobotNode on its own bus slot, ticked by the test, and a driver bus publishing to it."""

    def __init__(self, robot_bus, bus, node):
        self.robot_bus, self.bus, self.node = robot_bus, bus, node
        self.teleop = bus.publisher(keys.TELEOP_COMMAND)
        self.action = bus.publisher(keys.CONTROLLER_ACTION)
        self.config = bus.publisher(keys.APP_CONFIG)
        assert self.teleop.wait_matched(5.0) and self.config.wait_matched(5.0) and self.action.wait_matched(5.0)

    def send_config(self, **kw):
        sent = self.config.publish(**config_fields(**kw))
        assert wait_for(lambda: (m := self.node.bus.last_received(keys.APP_CONFIG)) is not None and m["seq"] == sent["seq"], 5.0)
        return sent

    def send_teleop(self, *args, **kw):
        sent = self.teleop.publish(**command_fields(*args, **kw))
        assert wait_for(lambda: (m := self.node.bus.last_received(keys.TELEOP_COMMAND)) is not None and m["seq"] == sent["seq"], 5.0)
        return sent


@contextmanager
def faults_rig(**kw):
    """The fault bench's rig (robot and retargeter processes under a Launcher); closed on exit."""
    rig = Rig(**kw)
    try:
        yield rig
    finally:
        rig.close()
