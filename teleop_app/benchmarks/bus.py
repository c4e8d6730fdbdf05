"""Bus benchmark: round-trip latency and a BLOCK burst between this process and a spawned echo process over real Zenoh on loopback."""
from __future__ import annotations

import multiprocessing as mp
import os
import shutil
import threading
import time
from dataclasses import dataclass
from importlib import metadata
from typing import Any, ClassVar

import numpy as np

from teleop_app import profiling
from teleop_app.benchmarks import ProcessBenchConfig, at_most, with_targets
from teleop_app.benchmarks.echo import BLOCK, bench_pair, echo_main, robot_state_msg
from teleop_app.bus import Bus, decode, encode, keys

RTT_P99_TARGET_US = 1000.0
RTT_OVER_RAW_TARGET = 2.0  # our round trip p99 over plain Zenoh's, the same sessions in the same run
_WARMUP = 100


def _percentile_us(ns: list[int], q: float) -> float:
    return float(np.percentile(np.asarray(ns, dtype=np.float64), q) / 1000.0)


@dataclass
class Config(ProcessBenchConfig):
    """`secure`: both ends' bus identity, what the security costs a round trip (the plain-Zenoh round trip runs on the
    same sessions, so it is always in the same mode); `profile`: both processes, this one's bus callbacks and the
    echo's."""
    n_rtt: int = 2000  # round trips to time
    burst: int = 10000  # messages in the BLOCK burst
    timeout_s: float = 60.0
    # The echo reads Zenoh's log for refusals as the nodes of a secured rig do (teleop_app.bus.zenoh_refusals):
    # what that costs a round trip.
    count_refusals: bool = False
    SHORT: ClassVar[dict] = {"n_rtt": 1000, "burst": 5000}  # under `dexgen bench all`


def run(cfg: Config) -> dict[str, Any]:
    """Round-trip latency (n_rtt ping/pongs) and a BLOCK burst of `burst` messages against an echo process."""
    n_rtt, burst, timeout_s = cfg.n_rtt, cfg.burst, cfg.timeout_s
    rig = f"bench{os.getpid()}"  # a rig of its own so a running app never sees bench traffic
    profile_dir = profiling.activate(cfg.profile_dir) if cfg.profile else None
    bench_cfg, echo_cfg, creds = bench_pair(rig, cfg.secure)
    ctx = mp.get_context("spawn")
    echo = ctx.Process(target=echo_main, args=(echo_cfg.to_dict(), cfg.count_refusals), daemon=True)
    echo.start()
    bus = Bus(bench_cfg, node="bench")
    try:
        result = profiling.wrap(_measure)(bus, n_rtt, burst, timeout_s)
        result["secure"] = cfg.secure
        result["count_refusals"] = cfg.count_refusals
        result["rtt_p99_over_raw"] = round(result["rtt_p99_us"] / result["raw_rtt_p99_us"], 2)
        targets = {"rtt_p99_us": at_most(result["rtt_p99_us"], RTT_P99_TARGET_US),
                   "rtt_p99_over_raw": at_most(result["rtt_p99_over_raw"], RTT_OVER_RAW_TARGET),
                   "lost": at_most(result["lost"], 0)}
    finally:
        try:
            bus.session.put(keys.key(keys.BENCH_CTL, rig), encode({"cmd": "quit"}), congestion_control=BLOCK)
        finally:
            bus.close()
            echo.join(timeout=5.0)
            if echo.is_alive():
                echo.terminate()
            if creds is not None:
                shutil.rmtree(creds, ignore_errors=True)
    if profile_dir is not None:
        profiling.dump(profile_dir, "bench")
        result["profile"] = profiling.summarize(profile_dir)
    return with_targets(result, targets)


def _raw_rtts(bus: Bus, n: int, payload: bytes, deadline: float) -> list[int]:
    """Ping/pong of opaque bytes on the same session and peer: what Zenoh and Python callbacks cost without our codec."""
    evt = threading.Event()
    sub = bus.session.declare_subscriber(keys.key(keys.BENCH_RAW_PONG, bus.rig), lambda _s: evt.set())
    pub = bus.session.declare_publisher(keys.key(keys.BENCH_RAW_PING, bus.rig), congestion_control=BLOCK)
    out: list[int] = []
    try:
        while True:  # first pong proves both directions are matched
            evt.clear()
            pub.put(payload)
            if evt.wait(0.05):
                break
            if time.monotonic() > deadline:
                raise RuntimeError("no raw pong from the echo process")
        for i in range(_WARMUP + n):
            evt.clear()
            t0 = time.perf_counter_ns()
            pub.put(payload)
            if not evt.wait(1.0):
                raise RuntimeError("raw pong lost")
            if i >= _WARMUP:
                out.append(time.perf_counter_ns() - t0)
    finally:
        sub.undeclare()
        pub.undeclare()
    return out


STOPPED_AFTER_S = 3.0  # a burst whose count has not grown for this long (in fresh reports) is over


def _burst(ctl: Any, pub: Any, msgs: list[bytes], reports: list[dict[str, Any]], evt: threading.Event) -> tuple[int, float, float]:
    """Arm the echo's counter, send every message, wait until the count completes or stops growing.

    Returns (received, seconds to send, seconds until the echo had them all or stopped receiving).
    """
    evt.clear()
    ctl.put(encode({"cmd": "arm", "n": len(msgs)}))
    if not evt.wait(5.0):
        raise RuntimeError("echo never armed the burst")
    if not pub.wait_matched(5.0):
        raise RuntimeError("echo never subscribed to the burst")
    evt.clear()
    reports.clear()
    t0 = time.perf_counter()
    for payload in msgs:
        pub.put_raw(payload)
    t_send = time.perf_counter() - t0
    # "Stopped growing" must be seen in fresh answers over a few seconds: on a loaded machine the echo can stall for
    # a second, and a stale report (or none) is not evidence that messages were dropped.
    last, unchanged_since = -1, time.perf_counter()
    while True:
        if evt.wait(0.5) and reports and reports[-1]["kind"] == "complete":
            return len(msgs), t_send, time.perf_counter() - t0
        evt.clear()
        n_reports = len(reports)
        ctl.put(encode({"cmd": "report"}))
        answered = evt.wait(5.0) and len(reports) > n_reports
        if reports and reports[-1]["kind"] == "complete":
            return len(msgs), t_send, time.perf_counter() - t0
        if not answered:
            if time.perf_counter() - unchanged_since > 30.0:
                raise RuntimeError("the echo process stopped answering during the burst")
            continue  # the echo is busy (or stalled): ask again
        count = int(reports[-1]["count"])
        now = time.perf_counter()
        if count != last:
            last, unchanged_since = count, now
        elif now - unchanged_since >= STOPPED_AFTER_S:  # no growth in fresh answers: the rest were dropped
            return count, t_send, float(reports[-1]["span_s"])


def _measure(bus: Bus, n_rtt: int, burst: int, timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    pong_seq = [-1]
    pong_evt = threading.Event()

    def on_pong(msg: dict[str, Any]) -> None:
        pong_seq[0] = msg["seq"]
        pong_evt.set()

    reports: list[dict[str, Any]] = []
    report_evt = threading.Event()

    def on_report(sample: Any) -> None:
        reports.append(decode(sample.payload.to_bytes()))
        report_evt.set()

    bus.subscribe(keys.BENCH_PONG, on_pong)
    report_sub = bus.session.declare_subscriber(keys.key(keys.BENCH_REPORT, bus.rig), on_report)
    ping = bus.publisher(keys.BENCH_PING, reliable_block=True)
    if not ping.wait_matched(timeout_s):
        raise RuntimeError("echo process never subscribed")

    # Until the echo's pong publisher has matched us, pongs go nowhere: retry the first ping until one returns.
    seq = 0
    while True:
        pong_evt.clear()
        ping.put(robot_state_msg(seq))
        if pong_evt.wait(0.05) and pong_seq[0] == seq:
            break
        seq += 1
        if time.monotonic() > deadline:
            raise RuntimeError("no pong from the echo process")

    msg_bytes = len(encode(robot_state_msg(0)))
    rtts: list[int] = []
    for i in range(_WARMUP + n_rtt):
        seq += 1
        msg = robot_state_msg(seq)  # built before the clock starts: we time the bus and codec, not make()
        pong_evt.clear()
        t0 = time.perf_counter_ns()
        ping.put_raw(encode(msg, checked=True))  # as a Publisher sends what make() built
        while not (pong_evt.wait(1.0) and pong_seq[0] == seq):
            pong_evt.clear()
            if time.monotonic() > deadline:
                raise RuntimeError(f"pong {seq} never came back")
        if i >= _WARMUP:
            rtts.append(time.perf_counter_ns() - t0)

    raw = _raw_rtts(bus, n_rtt, encode(robot_state_msg(0)), deadline)

    ctl = bus.session.declare_publisher(keys.key(keys.BENCH_CTL, bus.rig), congestion_control=BLOCK)
    msgs = [encode(robot_state_msg(i)) for i in range(burst)]  # pre-encoded: the burst measures the bus
    block_pub = bus.publisher(keys.BENCH_BURST, reliable_block=True)
    drop_pub = bus.publisher(keys.BENCH_BURST, reliable_block=False)
    received, t_send, t_burst = _burst(ctl, block_pub, msgs, reports, report_evt)
    drop_received, _, _ = _burst(ctl, drop_pub, msgs, reports, report_evt)
    ctl.undeclare()
    report_sub.undeclare()

    p99 = _percentile_us(rtts, 99)
    lost = burst - received
    return {
        "transport": "zenoh peer, tcp loopback, two processes",
        "zenoh_version": _version("eclipse-zenoh"),
        "msg_schema": "robot_state",
        "msg_bytes": msg_bytes,
        "n_rtt": n_rtt,
        "rtt_p50_us": round(_percentile_us(rtts, 50), 1),
        "rtt_p90_us": round(_percentile_us(rtts, 90), 1),
        "rtt_p99_us": round(p99, 1),
        "rtt_max_us": round(max(rtts) / 1000.0, 1),
        "raw_rtt_p50_us": round(_percentile_us(raw, 50), 1),
        "raw_rtt_p99_us": round(_percentile_us(raw, 99), 1),
        "burst": burst,
        "burst_congestion_control": "BLOCK",
        "received": received,
        "lost": lost,
        "burst_send_s": round(t_send, 4),
        "burst_s": round(t_burst, 4),
        "burst_msgs_per_s": round(received / t_burst, 1) if received else 0.0,
        "drop_burst_lost": burst - drop_received,
    }


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None

