"""The console's frame rate gives way on a busy machine (teleop_app/nodes/render_pacing.py): halved while its threads
wait for a CPU, back up once they do not, never past its bounds."""
import time

import pytest

from teleop_app.nodes.render_pacing import RenderPacer, run_and_wait_ns


class Kernel:
    """schedstat as the kernel would count it: per window, ns run and ns waited."""

    def __init__(self):
        self.run = self.wait = 1
        self.now = 0.0

    def window(self, ran_ms: float, waited_ms: float) -> None:
        self.run += int(ran_ms * 1e6)
        self.wait += int(waited_ms * 1e6)
        self.now += 1.0


def test_the_rate_halves_while_the_console_waits_for_a_cpu_and_recovers_after():
    k = Kernel()
    pacer = RenderPacer(40.0, 10.0, clock=lambda: k.now, sample=lambda: (k.run, k.wait))
    k.window(300, 1)  # a free machine: full rate
    pacer.update()
    assert pacer.hz == 40.0 and not pacer.throttled
    rates = []
    for _ in range(4):  # waiting 0.6 ns per ns run: busy
        k.window(300, 180)
        pacer.update()
        rates.append(pacer.hz)
    assert rates == [20.0, 10.0, 10.0, 10.0] and pacer.throttled and pacer.period == pytest.approx(0.1)
    k.window(100, 10)  # in between: the rate stays
    pacer.update()
    assert pacer.hz == 10.0
    for want in (15.0, 22.5, 33.75, 40.0, 40.0):  # free again: back up, never past render_hz
        k.window(100, 1)
        pacer.update()
        assert pacer.hz == pytest.approx(want)


def test_the_rate_is_reconsidered_once_per_window_and_not_without_schedstat():
    k = Kernel()
    pacer = RenderPacer(40.0, 10.0, clock=lambda: k.now, sample=lambda: (k.run, k.wait))
    k.run += 100_000_000
    k.wait += 100_000_000
    k.now += 0.5  # half a window: no decision yet
    pacer.update()
    assert pacer.hz == 40.0
    k.now += 0.5
    pacer.update()
    assert pacer.hz == 20.0
    blind = RenderPacer(40.0, 10.0, clock=lambda: k.now, sample=lambda: None)  # a kernel that does not say
    k.now += 5.0
    blind.update()
    assert blind.hz == 40.0


def test_bounds_are_checked():
    with pytest.raises(ValueError, match="min_hz"):
        RenderPacer(10.0, 20.0)
    with pytest.raises(ValueError, match="relax_wait"):
        RenderPacer(40.0, 10.0, busy_wait=0.1, relax_wait=0.2)


def test_this_process_run_time_is_read_from_the_kernel():
    before = run_and_wait_ns()
    if before is None:
        pytest.skip("this kernel has no /proc/self/task/*/schedstat")
    t = time.thread_time()
    while time.thread_time() - t < 0.05:
        pass
    after = run_and_wait_ns()
    assert after[0] - before[0] >= 40_000_000 and after[1] >= before[1]
