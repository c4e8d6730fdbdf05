"""Start a set of nodes under the Launcher and log the robot's state once a second while they run (`dexgen run`,
`dexgen sim`)."""
from __future__ import annotations

import logging
from collections.abc import Callable

log = logging.getLogger(__name__)


def launch(nodes: list, topo, duration_s: float | None, on_tick: Callable[[], None] | None = None) -> int:
    """Start `nodes` under the Launcher, report the robot state while they run (and call `on_tick` as often, about
    5 times a second), stop them on a signal."""
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.launcher import LaunchConfig, Launcher
    from teleop_app.nodes.lifecycle import stop_on_signals

    launcher = Launcher(LaunchConfig(nodes=nodes, topology=topo,
                                     log_level=logging.getLevelName(logging.getLogger().level)))
    stop_on_signals(launcher.stop)
    monitor = StateMonitor(topo)

    def tick() -> None:
        monitor.report()
        if on_tick is not None:
            on_tick()

    try:
        launcher.run(duration_s, on_tick=tick)
    finally:
        monitor.close()
    return 0


class StateMonitor:
    """Joins the bus and logs one line a second about the robot: phase source, object height, contacts."""

    def __init__(self, topo) -> None:
        import time

        # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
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
