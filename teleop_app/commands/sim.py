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
    from teleop_app.launcher import LaunchConfig, Launcher, NodeSpec
    from teleop_app.nodes.lifecycle import stop_on_signals

    topo = topology_from_args(args)
    # No console here: the robot runs on its own defaults rather than holding for an app/config.
    robot = [f"world.object_name={args.object}", f"world.with_arm={args.with_arm}", "require_config=false", *args.set]
    launcher = Launcher(LaunchConfig(
        nodes=[NodeSpec("robot", robot), NodeSpec("driver")], topology=topo,
        log_level=logging.getLevelName(logging.getLogger().level),
    ))
    stop_on_signals(launcher.stop)
    monitor = StateMonitor(topo)
    try:
        launcher.run(args.duration, on_tick=monitor.report)
    finally:
        monitor.close()
    return 0


class StateMonitor:
    """Joins the bus and logs one line a second about the robot: phase source, object height, contacts."""

    def __init__(self, topo) -> None:
        import time

        from teleop_app.bus import Bus, keys

        self._time = time.monotonic
        self._bus = Bus(topo.bus_joining(), node="sim-monitor")
        self._state = self._bus.latest(keys.ROBOT_STATE)
        self._last = 0.0

    def report(self) -> None:
        now = self._time()
        if now - self._last < 1.0:
            return
        self._last = now
        s = self._state.get(max_age_s=1.0)
        if s is None:
            log.info("sim: waiting for robot state ...")
            return
        c = s["contacts"]
        tips = sum(bool(x) for x in c.get("fingertip_contact", []))
        log.info("sim: t=%.1f s  source=%s  %s at z=%.3f m  touching hand %s (palm %s, fingertips %d/4)",
                 s["sim_time_s"], s["command_source"], s["object_name"], s["object_pos"][2],
                 "yes" if c.get("hand_object_contact") else "no", "yes" if c.get("palm_contact") else "no", tips)

    def close(self) -> None:
        self._bus.close()
