"""Helpers of the fault suite (issue 16): waiting, app/config and teleop command fields, a robot node rig, the bench rig."""
import functools
from contextlib import contextmanager

import numpy as np

import helpers
from controller.world import HAND_Q_LOWER, HAND_Q_UPPER, HandKinematics
from teleop_app.benchmarks.faults import config_fields  # noqa: F401 - the rig's app_config, shared with the bench
from teleop_app.bus import keys

# The fault tests tick the node inside the predicate: poll at 200 Hz, so a few ticks take milliseconds.
wait_for = functools.partial(helpers.wait_for, period_s=0.005)


def command_fields(hand_q, arm_q=None, wrist_pos=(0.45, 0.0, 0.5), wrist_quat=(1.0, 0.0, 0.0, 0.0), **extra):
    kin = HandKinematics()
    fields = dict(glove_seq=0, hand_q_target=np.asarray(hand_q, float),
                  keypoints=kin.keypoints(np.clip(hand_q, HAND_Q_LOWER, HAND_Q_UPPER)),
                  wrist_pos=np.asarray(wrist_pos, float), wrist_quat=np.asarray(wrist_quat, float), **extra)
    if arm_q is not None:
        fields["arm_q_target"] = np.asarray(arm_q, float)
    return fields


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
    from teleop_app.benchmarks.faults import Rig

    rig = Rig(**kw)
    try:
        yield rig
    finally:
        rig.close()
