"""The console's frame rate on a loaded machine: fewer frames while the console waits for a CPU.

The page's frames are not on the hand command's path (input -> retargeter -> guidance -> robot, 200 ms from glove
frame to applied target), but at 40 Hz the console and the browser drawing them take more CPU than any node on it.
When the machine has none to spare, the frames give way: the console draws fewer of them, and the browser redraws
less. Its priority stays as it is, so an E-STOP from the page is handled as promptly as ever (lowering the console's
CPU priority instead kept the command's deadline too, but made the page's E-STOP 200-300 ms slower under the same
load: docs/benchmarks.md, "Holds under load").

Contention is read from the kernel: per thread, the time it was runnable but waited for a CPU (the second field of
/proc/self/task/TID/schedstat), over the time it ran. A kernel without that file leaves the rate at its maximum.
"""
from __future__ import annotations

import os
import time
from collections.abc import Callable


def run_and_wait_ns() -> tuple[int, int] | None:
    """(ns on a CPU, ns runnable waiting for one) summed over this process's threads, or None where the kernel does
    not say (no schedstat)."""
    run = wait = 0
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return None
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/schedstat") as f:
                fields = f.read().split()
        except OSError:  # a thread that ended meanwhile, or no schedstat
            continue
        if len(fields) >= 2:
            run += int(fields[0])
            wait += int(fields[1])
    return (run, wait) if run else None


class RenderPacer:
    """The frame rate: `max_hz` while the console's threads wait less than `relax_wait` ns per ns they run; halved
    (down to `min_hz`) each `window_s` they wait more than `busy_wait`; back up ×1.5 per window once they wait less
    than `relax_wait` again.

    Args:
        max_hz: the rate with CPU to spare (the console's render_hz); min_hz: the lowest it goes.
        busy_wait, relax_wait: waiting per running ns above which the machine counts as busy, below which as free.
        window_s: how often the rate is reconsidered.
        clock, sample: injectable for tests (time.monotonic and run_and_wait_ns).
    """

    def __init__(self, max_hz: float, min_hz: float = 5.0, busy_wait: float = 0.25, relax_wait: float = 0.05,
                 window_s: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 sample: Callable[[], tuple[int, int] | None] = run_and_wait_ns) -> None:
        if not 0 < min_hz <= max_hz:
            raise ValueError(f"need 0 < min_hz <= max_hz, got {min_hz} and {max_hz}")
        if not 0 <= relax_wait < busy_wait:
            raise ValueError(f"need 0 <= relax_wait < busy_wait, got {relax_wait} and {busy_wait}")
        self.max_hz, self.min_hz = float(max_hz), float(min_hz)
        self.busy_wait, self.relax_wait, self.window_s = busy_wait, relax_wait, window_s
        self._clock, self._sample = clock, sample
        self.hz = self.max_hz
        self.wait_per_run = 0.0  # the last window's waiting per running ns
        self._last = sample()
        self._next = clock() + window_s

    @property
    def period(self) -> float:
        return 1.0 / self.hz

    @property
    def throttled(self) -> bool:
        return self.hz < self.max_hz

    def update(self) -> None:
        """Once per frame: every window_s, reconsider the rate from the window's waiting."""
        now = self._clock()
        if now < self._next:
            return
        self._next = now + self.window_s
        current = self._sample()
        if current is None or self._last is None:
            self._last = current
            return
        ran, waited = current[0] - self._last[0], current[1] - self._last[1]
        self._last = current
        if ran <= 0:
            return
        self.wait_per_run = waited / ran
        if self.wait_per_run > self.busy_wait:
            self.hz = max(self.min_hz, self.hz / 2.0)
        elif self.wait_per_run < self.relax_wait:
            self.hz = min(self.max_hz, self.hz * 1.5)
