"""Process lifecycle shared by nodes: the node protocol, stop cleanly on SIGINT/SIGTERM (and close), pace a
fixed-rate loop."""
from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

# A thread that wants the GIL waits up to this long for a thread running Python to give it up (CPython's default is
# 5 ms). A node's bus callbacks (Zenoh's threads) and its loop share one GIL: a command arriving while the loop
# computes would wait that long, so node processes (`dexgen node`) ask for 0.5 ms.
NODE_SWITCH_INTERVAL_S = 0.0005


class Node(Protocol):
    """What every node class offers (robot, input, retargeter, guidance, recorder, console, driver).

    `Node(cfg, bus)` builds it from its config dataclass on a `Bus` or a `MemoryBus`; its inputs are that bus's
    topics (an in-process chain puts them with `MemoryBus.put`). `tick(...)` runs one period and returns what it
    published (retargeter, guidance, robot); `run()` loops ticks until `stop()`; `close()` releases what it holds.
    `teleop_app.topology.NODE_SERVERS` says which class and config each table node runs.
    """

    def __init__(self, cfg: Any, bus: Any) -> None: ...

    def run(self) -> Any: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


class Pacer:
    """Fixed-rate loop timing: `delay()` is the wait until the next tick. A loop that falls behind restarts from
    now instead of catching up with a burst of ticks."""

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self._next = time.monotonic()

    def delay(self) -> float:
        self._next += self.period
        delay = self._next - time.monotonic()
        if delay <= 0:
            self._next = time.monotonic()
            return 0.0
        return delay

    def restart(self) -> None:
        """The next tick is a period from now (e.g. after an event woke the loop early)."""
        self._next = time.monotonic()


# A node started by the Launcher finds the launcher's pid here: it ends when that process is gone (a Ctrl-C, a closed
# terminal or a SIGKILL of the launcher), since it runs in a session of its own (LaunchConfig.own_sessions).
SUPERVISOR_ENV = "DEXGEN_SUPERVISOR_PID"
_PR_SET_PDEATHSIG = 1


def end_with_supervisor() -> None:
    """Under a Launcher: have the kernel send this process SIGTERM when the launcher dies (PR_SET_PDEATHSIG, Linux),
    which the node's own handler turns into a stop; if it is gone already, stop now. Elsewhere: nothing."""
    pid = os.environ.get(SUPERVISOR_ENV)
    if not pid or not sys.platform.startswith("linux"):
        return
    if ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        logging.getLogger(__name__).warning("node: cannot ask to end with the launcher (errno %d)", ctypes.get_errno())
    if os.getppid() != int(pid):  # it died before the request was in place
        os.kill(os.getpid(), signal.SIGTERM)


def lower_priority(nice: int) -> bool:
    """Run this process `nice` steps lower in CPU priority (0: as it is): every thread it has now (a Bus's Zenoh
    threads among them) and, when it leads a session of its own (the Launcher's nodes), its autogroup, which is what
    the kernel weighs against other sessions where autogroup scheduling is on (most desktops). Lowering needs no
    privilege. Returns whether it was applied; a refusal is logged and the node runs on."""
    if nice <= 0 or not sys.platform.startswith("linux"):
        return False
    log = logging.getLogger(__name__)
    try:
        for tid in os.listdir("/proc/self/task"):
            # PRIO_PROCESS with a thread id sets that thread (Linux); each keeps its own nice
            os.setpriority(os.PRIO_PROCESS, int(tid), min(19, os.getpriority(os.PRIO_PROCESS, int(tid)) + nice))
    except OSError as exc:
        log.warning("node: cannot lower its CPU priority (%s)", exc)
        return False
    group = Path("/proc/self/autogroup")
    if os.getsid(0) == os.getpid() and group.exists():  # never the group of the terminal that started us
        try:
            current = int(group.read_text().split("nice")[-1])
            group.write_text(str(min(19, current + nice)))
        except (OSError, ValueError) as exc:
            log.warning("node: cannot lower its session's CPU priority (%s)", exc)
    return True


def stop_on_signals(stop: Callable[[], None]) -> None:
    """Call `stop()` on SIGINT/SIGTERM (only possible from the main thread; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop())


def run_until_stopped(node: Node) -> Any:
    """Run a node until SIGINT/SIGTERM (or until its run() returns), then close it; returns what run() returned."""
    stop_on_signals(node.stop)
    try:
        return node.run()
    finally:
        node.close()
