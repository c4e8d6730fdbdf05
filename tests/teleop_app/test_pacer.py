"""Pacer: waits a period per tick; a loop that falls behind restarts from now instead of bursting to catch up."""
import time

from teleop_app.nodes.lifecycle import Pacer


def test_delay_is_one_period_and_behind_means_no_burst():
    pacer = Pacer(100.0)
    first = pacer.delay()
    assert 0.0 < first <= 0.01
    time.sleep(0.05)  # five periods late
    assert pacer.delay() == 0.0
    assert 0.005 < pacer.delay() <= 0.01  # the next tick is a period from the late one, not an instant catch-up
    pacer.restart()
    assert 0.005 < pacer.delay() <= 0.01
