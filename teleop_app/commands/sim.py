"""`dexgen sim`: the robot node plus a scripted driver (close on the cube, turn, open), each its own process."""
from __future__ import annotations

import argparse
import logging

from teleop_app.commands.node import add_topology_arguments, topology_from_args

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_topology_arguments(p)
    p.add_argument("--object", default="cube_large", help="object name (see controller.world.OBJECTS)")
    p.add_argument("--with-arm", action="store_true",
                   help="mount the hand on the Panda (default: a mocap wrist, palm up, the cube on the palm)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = until Ctrl-C)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="robot node config override")


def main(args: argparse.Namespace) -> int:
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.commands.launch import launch
    from teleop_app.launcher import NodeSpec

    topo = topology_from_args(args)
    # No console here: the robot runs on its own defaults rather than holding for an app/config.
    robot = [f"world.object_name={args.object}", f"world.with_arm={args.with_arm}", "require_config=false", *args.set]
    return launch([NodeSpec("robot", robot), NodeSpec("driver")], topo, args.duration)
