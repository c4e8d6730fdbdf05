"""E-stop and ordering (issue 16 item 1): an E-STOP holds whatever the seq or session of the messages around it (a
relaunched console, a peer's huge seq, out of order), and only a publisher that saw it, in order, releases it."""
from __future__ import annotations

import time
from typing import Any

from teleop_app.benchmarks.faults.report import elapsed_ms, fault_result, round_ms
from teleop_app.benchmarks.faults.rig import Rig, config_fields, is_estop
from teleop_app.bus import keys

ESTOP_PROMISE_MS = 100.0


def fault_estop_after_console_restart(rig: Rig) -> dict[str, Any]:
    """A console ran a while (seq 30), was killed and relaunched (a new session, seq from 0): its E-STOP holds."""
    old = rig.console("console-before-kill")
    for _ in range(30):
        old.send(estop=False)
    time.sleep(0.2)
    new = rig.console("console-relaunched")
    t0 = time.monotonic()
    new.send(estop=True)
    t = rig.log.wait(is_estop, t0, 2.0)
    new.send(estop=False)
    rig.log.wait(lambda m: not is_estop(m), time.monotonic(), 2.0)
    reaction = None if t is None else (t - t0) * 1e3
    return fault_result(1, "estop_after_console_restart", "E-STOP from a relaunched console (seq from 0) holds the robot",
                        reaction is not None and reaction <= ESTOP_PROMISE_MS, reaction)


def fault_estop_after_peer_huge_seq(rig: Rig) -> dict[str, Any]:
    """A peer once sent seq 2**40 with t_s a million seconds ahead; the console's E-STOP still holds."""
    console = rig.console("console")
    console.send(estop=False)
    peer = rig.bus.publisher(keys.APP_CONFIG)
    peer.wait_matched(5.0)
    peer.publish(**config_fields(estop=False), seq=2**40, t_s=time.time() + 1e6)
    time.sleep(0.2)
    t0 = time.monotonic()
    console.send(estop=True)
    t = rig.log.wait(is_estop, t0, 2.0)
    console.send(estop=False)
    rig.log.wait(lambda m: not is_estop(m), time.monotonic(), 2.0)
    peer.close()
    reaction = None if t is None else (t - t0) * 1e3
    return fault_result(1, "estop_after_peer_huge_seq", "a peer's huge seq / future t_s does not lock out an E-STOP",
                        reaction is not None and reaction <= ESTOP_PROMISE_MS, reaction)


def fault_estop_out_of_order(rig: Rig) -> dict[str, Any]:
    """An E-STOP that arrives with a lower seq than its publisher's last message is honoured all the same."""
    console = rig.console("console")
    console.send(estop=False, seq=100)
    time.sleep(0.2)
    t0 = time.monotonic()
    console.pub.publish(**config_fields(estop=True, origin=console.origin), seq=50)
    t = rig.log.wait(is_estop, t0, 2.0)
    console.send(estop=False, seq=101)
    rig.log.wait(lambda m: not is_estop(m), time.monotonic(), 2.0)
    reaction = None if t is None else (t - t0) * 1e3
    return fault_result(1, "estop_out_of_order", "an E-STOP is honoured regardless of its order",
                        reaction is not None and reaction <= ESTOP_PROMISE_MS, reaction)


def fault_release_by_unaware_console(rig: Rig, hold_s: float = 1.0) -> dict[str, Any]:
    """Console A holds an E-STOP; console B, which never saw it (a stale republish), sends estop=False: still held."""
    a, b = rig.console("console-a"), rig.console("console-b")
    t0 = time.monotonic()
    a.send(estop=True)
    engaged = rig.log.wait(is_estop, t0, 2.0)
    t1 = time.monotonic()
    b.send(estop=False)
    time.sleep(hold_s)
    after = rig.log.since(t1 + 0.05)
    released = [m for _, m in after if not is_estop(m)]
    a.send(estop=False)
    rig.log.wait(lambda m: not is_estop(m), time.monotonic(), 2.0)
    return fault_result(1, "release_by_unaware_console", "only a publisher that saw the E-STOP can release it",
                        engaged is not None and bool(after) and not released, None,
                        states_released=len(released), states_checked=len(after))


def fault_stale_release_after_delay(rig: Rig, wait_s: float = 1.2, hold_s: float = 1.0) -> dict[str, Any]:
    """A console engages with seq 10; after wait_s (past the 1 s publisher-restart rule) a release with seq 8 from the
    same console arrives: still held. Its release with seq 11 then releases it."""
    console = rig.console("console")
    t0 = time.monotonic()
    console.pub.publish(**config_fields(estop=True, origin=console.origin), seq=10)
    engaged = rig.log.wait(is_estop, t0, 2.0)
    time.sleep(wait_s)
    t1 = time.monotonic()
    console.pub.publish(**config_fields(estop=False, origin=console.origin), seq=8)
    time.sleep(hold_s)
    after = rig.log.since(t1 + 0.05)
    released = [m for _, m in after if not is_estop(m)]
    t2 = time.monotonic()
    console.pub.publish(**config_fields(estop=False, origin=console.origin), seq=11)
    t_release = rig.log.wait(lambda m: not is_estop(m), t2, 2.0)
    return fault_result(1, "stale_release_after_delay", f"a release older (by seq) than its console's E-STOP is refused "
                        f"after {wait_s} s too; a later one releases", engaged is not None and bool(after) and not released
                        and t_release is not None, None, states_released=len(released), states_checked=len(after),
                        release_in_order_ms=round_ms(elapsed_ms(t_release, t2)))
