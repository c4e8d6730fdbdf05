"""Plain Zenoh between two processes, measured beside a bench: what the bus's own work is judged against.

`ZenohFloor` spawns the bus bench's echo process on a two-node rig of its own (same security mode as the bench's
nodes) and, from a thread, sends opaque bytes (the 879-byte robot_state payload) that the echo returns untouched,
one every `interval_s`, so it samples the same machine and load as the bench without loading it much. One way is
half a round trip: a put, the wire, a Python callback on the other side.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import shutil
import threading
import time
from typing import Any

import numpy as np
import zenoh

from teleop_app.benchmarks.echo import bench_pair, echo_main, robot_state_msg
from teleop_app.bus import Bus, encode, keys


def percentiles_us(ns: list[int]) -> dict[str, float | int | None]:
    if not ns:
        return {"n": 0, "p50_us": None, "p99_us": None}
    a = np.asarray(ns, dtype=np.float64) / 1e3
    return {"n": len(ns), "p50_us": round(float(np.percentile(a, 50)), 1), "p99_us": round(float(np.percentile(a, 99)), 1)}


class ZenohFloor:
    """Paced raw ping/pong against an echo process; `start()`, then `stop()` returns the round trips' figures."""

    def __init__(self, secure: str = "off", interval_s: float = 0.005) -> None:
        self.secure = secure
        self.interval_s = interval_s
        self._rig = f"floor{os.getpid()}"
        bench_cfg, echo_cfg, self._creds = bench_pair(self._rig, secure)
        self._echo = mp.get_context("spawn").Process(target=echo_main, args=(echo_cfg.to_dict(),), daemon=True)
        self._echo.start()
        self._bus = Bus(bench_cfg, node="bench")
        self._payload = encode(robot_state_msg(0))
        self._evt = threading.Event()
        self._sub = self._bus.session.declare_subscriber(keys.key(keys.BENCH_RAW_PONG, self._rig),
                                                         lambda _s: self._evt.set())
        self._pub = self._bus.session.declare_publisher(keys.key(keys.BENCH_RAW_PING, self._rig),
                                                        congestion_control=zenoh.CongestionControl.BLOCK)
        self._rtts: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="zenoh-floor", daemon=True)

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        """Until a first pong proves both directions matched."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._evt.clear()
            self._pub.put(self._payload)
            if self._evt.wait(0.05):
                return
            if time.monotonic() > deadline:
                raise RuntimeError("no raw pong from the echo process")

    def start(self) -> None:
        self.wait_ready()
        self._thread.start()

    def reset(self) -> None:
        """Forget the round trips so far (start measuring now)."""
        self._rtts = []

    def _run(self) -> None:
        while not self._stop.is_set():
            self._evt.clear()
            t0 = time.perf_counter_ns()
            self._pub.put(self._payload)
            if self._evt.wait(1.0):
                self._rtts.append(time.perf_counter_ns() - t0)
            self._stop.wait(self.interval_s)

    def stop(self) -> dict[str, Any]:
        """Stop, close, and return {"rtt": {n, p50_us, p99_us}, "one_way_p50_us", "secure"}."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        rtts = list(self._rtts)
        try:
            self._bus.session.put(keys.key(keys.BENCH_CTL, self._rig), encode({"cmd": "quit"}),
                                  congestion_control=zenoh.CongestionControl.BLOCK)
        finally:
            for h in (self._sub, self._pub):
                h.undeclare()
            self._bus.close()
            self._echo.join(timeout=5.0)
            if self._echo.is_alive():
                self._echo.terminate()
            if self._creds is not None:
                shutil.rmtree(self._creds, ignore_errors=True)
        rtt = percentiles_us(rtts)
        one_way = None if rtt["p50_us"] is None else round(rtt["p50_us"] / 2, 1)
        return {"rtt": rtt, "one_way_p50_us": one_way, "secure": self.secure, "interval_s": self.interval_s}
