"""The echo process both bus benches talk to, the robot_state they send, and their two-node rig (with or without the
bus identity)."""
from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from teleop_app import profiling
from teleop_app.benchmarks import check_secure
from teleop_app.bus import Bus, BusConfig, decode, encode, find_free_base_port, keys, make, zenoh_refusals
from teleop_app.bus.security import role_auth

BLOCK = zenoh.CongestionControl.BLOCK
NODES = ("bench", "echo")

def bench_pair(rig: str, secure: str) -> tuple[BusConfig, BusConfig, str | None]:
    """(this process's, the echo's) bus configs on free ports, and the credentials folder to delete after (or None).
    secure: "off", "usrpwd" (Zenoh user-password + ACL) or "tls" (usrpwd + TLS + ACL, the CLI's default), both ends
    as the admin role with credentials of their own."""
    check_secure(secure)
    base = find_free_base_port(len(NODES))
    bench_cfg = BusConfig.for_node("bench", NODES, base_port=base, rig=rig)
    echo_cfg = BusConfig.for_node("echo", NODES, base_port=base, rig=rig)
    if secure == "off":
        return bench_cfg, echo_cfg, None
    creds = tempfile.mkdtemp(prefix="dexgen-bench-")
    auth = role_auth(rig, "admin", Path(creds), tls=secure == "tls")
    return bench_cfg.secured(auth), echo_cfg.secured(auth), creds


def robot_state_msg(seq: int) -> dict[str, Any]:
    """A realistic robot/state message (float32 arrays, as the robot node sends them)."""
    f32 = np.float32
    q = np.linspace(-0.5, 0.5, 16, dtype=f32)
    return make(
        "robot_state", t_s=time.time(), seq=seq, sim_time_s=seq * 0.01,
        hand_q=q, hand_qd=q * 0.1, hand_q_target=q + 0.01,
        keypoints=np.full((8, 3), 0.05, f32), arm_q=np.zeros(7, f32), arm_q_target=np.zeros(7, f32),
        object_name="cube", object_pos=np.array([0.0, 0.0, 0.1], f32), object_quat=np.array([1, 0, 0, 0], f32),
        contacts={"thumb": 0.0, "index": 0.2}, command_source="controller", stale=False,
    )


def echo_main(cfg: dict[str, Any], count_refusals: bool = False) -> None:
    """Echo side: pings come back as pongs (decoded, validated, re-encoded); burst messages are decoded, validated, counted.
    With count_refusals it reads Zenoh's log for refusals, as a node of a secured rig does (what that costs)."""
    if count_refusals:
        zenoh_refusals.watch()
    bus = Bus(BusConfig.from_dict(cfg), node="echo")
    ctl_key, report_key = keys.key(keys.BENCH_CTL, bus.rig), keys.key(keys.BENCH_REPORT, bus.rig)
    pong = bus.publisher(keys.BENCH_PONG, reliable_block=True)
    report = bus.session.declare_publisher(report_key, congestion_control=BLOCK)
    state = {"expected": -1, "count": 0, "t_first": 0.0, "t_last": 0.0}
    lock, done = threading.Lock(), threading.Event()

    def send_report(kind: str) -> None:
        with lock:
            body = {"kind": kind, "count": state["count"], "span_s": state["t_last"] - state["t_first"]}
        report.put(encode(body))

    def on_burst(_msg: dict[str, Any]) -> None:
        now = time.perf_counter()
        with lock:
            if state["count"] == 0:
                state["t_first"] = now
            state["count"] += 1
            state["t_last"] = now
            complete = state["count"] == state["expected"]
        if complete:
            send_report("complete")

    def on_ctl(sample: Any) -> None:
        cmd = decode(sample.payload.to_bytes())
        if cmd.get("cmd") == "arm":
            with lock:
                state.update(expected=int(cmd["n"]), count=0, t_first=0.0, t_last=0.0)
            send_report("armed")
        elif cmd.get("cmd") == "report":
            send_report("partial")
        elif cmd.get("cmd") == "quit":
            done.set()

    # The subscription already decoded and validated the ping; a node would now act on it and encode its answer.
    bus.subscribe(keys.BENCH_PING, lambda msg: pong.put_raw(encode(msg, checked=True)))
    bus.subscribe(keys.BENCH_BURST, on_burst)
    raw_pong = bus.session.declare_publisher(keys.key(keys.BENCH_RAW_PONG, bus.rig), congestion_control=BLOCK)
    raw_sub = bus.session.declare_subscriber(keys.key(keys.BENCH_RAW_PING, bus.rig), lambda s: raw_pong.put(s.payload))
    ctl_sub = bus.session.declare_subscriber(ctl_key, on_ctl)
    done.wait(120.0)
    for h in (ctl_sub, raw_sub, raw_pong, report):
        h.undeclare()
    bus.close()
    profiling.dump_if_active("echo")


