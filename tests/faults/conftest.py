"""Fixtures of the fault suite (issue 16): a robot node in this process on a real bus."""
import pytest

from controller.world import WorldConfig
from faults_helpers import RobotRig
from teleop_app.bus import Bus, find_free_base_port
from teleop_app.topology import NODE_TABLE, TopologyConfig


@pytest.fixture
def robot_rig():
    """make(with_arm=..., **RobotNodeConfig fields) -> RobotRig; everything closed at the end."""
    from teleop_app.nodes.robot import RobotNode, RobotNodeConfig

    opened = []

    def make(with_arm=True, **cfg):
        topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
        robot_bus = Bus(topo.bus_for("robot"), node="robot")
        bus = Bus(topo.bus_for("driver"), node="driver")
        opened.extend([bus, robot_bus])
        node = RobotNode(RobotNodeConfig(world=WorldConfig(with_arm=with_arm, object_name="cube_large"),
                                         heartbeat_hz=0.5, **cfg), robot_bus)
        return RobotRig(robot_bus, bus, node)

    yield make
    for b in opened:
        b.close()
