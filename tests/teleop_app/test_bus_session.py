"""Real Zenoh sessions across spawned processes: two-way flow, a 3-node mesh without gossip, a complete BLOCK burst, wire garbage."""
from __future__ import annotations

import multiprocessing as mp
import os
import queue
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from helpers import wait_for
from teleop_app.bus import Bus, BusConfig, encode, find_free_base_port, keys
from teleop_app.bus.examples import example

CTX = mp.get_context("spawn")  # fork would copy zenoh's runtime threads into the child
START_TIMEOUT_S = 30.0  # spawning imports numpy and zenoh; generous on a loaded 2-core machine


def _rig() -> str:
    return f"test{os.getpid()}x{time.monotonic_ns() % 100000}"


def _cfg(name: str, nodes: list[str], base: int, rig: str) -> dict[str, Any]:
    return BusConfig.for_node(name, nodes, base_port=base, rig=rig).to_dict()


class _Child:
    """A spawned bus node, terminated at exit whatever happened."""

    def __init__(self, target: Any, *args: Any) -> None:
        self.q: Any = CTX.Queue()
        self.p = CTX.Process(target=target, args=(*args, self.q), daemon=True)
        self.p.start()

    def get(self, timeout_s: float = START_TIMEOUT_S) -> Any:
        try:
            return self.q.get(timeout=timeout_s)
        except queue.Empty:
            raise AssertionError(f"child {self.p.pid} said nothing in {timeout_s} s (alive={self.p.is_alive()})") from None

    def close(self) -> None:
        self.p.join(timeout=5.0)
        if self.p.is_alive():
            self.p.terminate()
            self.p.join(timeout=2.0)


# ---------------------------------------------------------------- child processes (module level: spawn imports them)


def _retargeter_child(cfg: dict[str, Any], q: Any) -> None:
    """Answers each glove frame with a teleop command carrying its seq and wrist position."""
    bus = Bus(BusConfig.from_dict(cfg), node="retargeter")
    out = bus.publisher(keys.TELEOP_COMMAND)
    done = threading.Event()

    def on_frame(m: dict[str, Any]) -> None:
        out.put(example("teleop_command", seq=m["seq"], glove_seq=m["seq"], wrist_pos=m["wrist_pos"], glove_t_s=m["t_s"]))
        if m["seq"] == 19:
            done.set()

    bus.subscribe(keys.GLOVE_FRAME, on_frame)
    out.wait_matched(START_TIMEOUT_S)
    q.put("ready")
    done.wait(START_TIMEOUT_S)
    time.sleep(0.2)  # let the last reply leave before the session closes
    bus.close()


def _mesh_child(cfg: dict[str, Any], name: str, others: list[str], q: Any) -> None:
    """Heartbeats and listens; reports which peers it heard and how many Zenoh peers it is linked to."""
    bus = Bus(BusConfig.from_dict(cfg), node=name)
    heard: set[str] = set()
    all_heard = threading.Event()

    def on_beat(m: dict[str, Any]) -> None:
        heard.add(m["node"])
        if set(others) <= heard:
            all_heard.set()

    bus.subscribe(keys.HEALTH_ALL, on_beat)
    bus.start_heartbeat(rate_hz=20.0)
    all_heard.wait(START_TIMEOUT_S)
    q.put({"node": name, "heard": sorted(heard - {name}), "peers": len(list(bus.session.info.peers_zid()))})
    time.sleep(1.0)  # keep beating so the others can hear us too
    bus.close()


def _burst_child(cfg: dict[str, Any], n: int, q: Any) -> None:
    bus = Bus(BusConfig.from_dict(cfg), node="robot")
    pub = bus.publisher(keys.ROBOT_STATE, reliable_block=True)
    if not pub.wait_matched(START_TIMEOUT_S):
        q.put("no match")
        return
    base = example("robot_state")
    t0 = time.perf_counter()
    for i in range(n):
        pub.put(dict(base, seq=i))
    q.put(("sent", time.perf_counter() - t0))
    time.sleep(0.5)  # BLOCK guarantees the queue, not that close() waits for it to drain
    bus.close()


def _garbage_child(cfg: dict[str, Any], q: Any) -> None:
    bus = Bus(BusConfig.from_dict(cfg), node="vandal")
    pub = bus.publisher(keys.ROBOT_STATE, reliable_block=True)
    pub.wait_matched(START_TIMEOUT_S)
    rng = np.random.default_rng(7)
    good = example("robot_state")
    for i in range(50):
        kind = i % 5
        if kind == 0:
            pub.put_raw(rng.bytes(64))
        elif kind == 1:
            pub.put_raw(encode(good)[:100])
        elif kind == 2:
            pub.put_raw(encode(dict(good, v=2)))
        elif kind == 3:
            pub.put_raw(encode(dict(good, hand_q=np.full(16, np.nan, np.float32))))
        else:
            pub.put_raw(encode(dict(good, keypoints=np.zeros((7, 3), np.float32))))
    for i in range(10):
        pub.put(dict(good, seq=100 + i))
    q.put("sent")
    time.sleep(0.5)
    bus.close()


# ---------------------------------------------------------------- tests


def test_messages_flow_both_ways() -> None:
    nodes, base, rig = ["glove", "retargeter"], find_free_base_port(2), _rig()
    bus = Bus(BusConfig.from_dict(_cfg("glove", nodes, base, rig)), node="glove")
    replies: list[dict[str, Any]] = []
    bus.subscribe(keys.TELEOP_COMMAND, replies.append)
    child = _Child(_retargeter_child, _cfg("retargeter", nodes, base, rig))
    try:
        pub = bus.publisher(keys.GLOVE_FRAME)
        assert pub.wait_matched(START_TIMEOUT_S)
        assert child.get() == "ready"
        sent = [pub.publish(**{k: v for k, v in example("glove_frame", seed=i).items() if k not in ("schema", "v", "seq")})
                for i in range(20)]
        assert wait_for(lambda: len(replies) == 20, 10.0), len(replies)
        assert [r["glove_seq"] for r in replies] == list(range(20))
        for s, r in zip(sent, replies):
            np.testing.assert_array_equal(r["wrist_pos"], s["wrist_pos"])
            assert r["wrist_pos"].dtype == np.float32 and r["glove_t_s"] == s["t_s"]
        assert bus.counters()[keys.TELEOP_COMMAND]["accepted"] == 20
    finally:
        child.close()
        bus.close()


def test_three_node_mesh_every_pair() -> None:
    nodes, base, rig = ["a", "b", "c"], find_free_base_port(3), _rig()
    # Start the later nodes first: a dial to a port that is not listening yet must simply be retried.
    children = [_Child(_mesh_child, _cfg(n, nodes, base, rig), n, [m for m in nodes if m != n]) for n in ("c", "b")]
    bus = Bus(BusConfig.from_dict(_cfg("a", nodes, base, rig)), node="a")
    heard: set[str] = set()
    bus.subscribe(keys.HEALTH_ALL, lambda m: heard.add(m["node"]))
    bus.start_heartbeat(rate_hz=20.0)
    try:
        reports = {r["node"]: r for r in (c.get() for c in children)}
        assert wait_for(lambda: {"b", "c"} <= heard, 10.0), heard
        assert reports["b"]["heard"] == ["a", "c"] and reports["c"]["heard"] == ["a", "b"]
        # one Zenoh link per pair and no more: each node is linked to exactly the two others
        assert reports["b"]["peers"] == 2 and reports["c"]["peers"] == 2
        assert len(list(bus.session.info.peers_zid())) == 2
        beats = bus.counters()["health/b"]
        assert beats["rejected_total"] == 0 and beats["accepted"] > 0
    finally:
        for c in children:
            c.close()
        bus.close()


def test_block_burst_arrives_complete() -> None:
    n = 3000
    nodes, base, rig = ["recorder", "robot"], find_free_base_port(2), _rig()
    bus = Bus(BusConfig.from_dict(_cfg("recorder", nodes, base, rig)), node="recorder")
    seqs: list[int] = []
    bus.subscribe(keys.ROBOT_STATE, lambda m: seqs.append(m["seq"]))
    child = _Child(_burst_child, _cfg("robot", nodes, base, rig), n)
    try:
        msg = child.get()
        assert msg[0] == "sent", msg
        assert wait_for(lambda: len(seqs) >= n, 15.0), len(seqs)
        assert seqs == list(range(n))  # complete and in order
        c = bus.counters()[keys.ROBOT_STATE]
        assert c["received"] == n and c["rejected_total"] == 0
    finally:
        child.close()
        bus.close()


def test_malformed_wire_messages_counted_and_subscriber_survives() -> None:
    nodes, base, rig = ["robot", "vandal"], find_free_base_port(2), _rig()
    bus = Bus(BusConfig.from_dict(_cfg("robot", nodes, base, rig)), node="robot")
    good: list[int] = []
    sub = bus.subscribe(keys.ROBOT_STATE, lambda m: good.append(m["seq"]))
    lv = bus.latest(keys.ROBOT_STATE)
    child = _Child(_garbage_child, _cfg("vandal", nodes, base, rig))
    try:
        assert child.get() == "sent"
        assert wait_for(lambda: len(good) == 10, 10.0), good
        assert good == list(range(100, 110))
        sub_counts = sub.counters()[keys.ROBOT_STATE]
        assert sub_counts["received"] == 60 and sub_counts["accepted"] == 10 and sub_counts["rejected_total"] == 50
        rej = sub_counts["rejected"]
        assert rej["schema.wrong_version"] == 10 and rej["schema.non_finite"] == 10 and rej["schema.wrong_shape"] == 10
        assert rej.get("codec.malformed", 0) + rej.get("schema.not_a_map", 0) >= 10
        # lv is its own subscription: it may still be storing the last messages when `good` has all ten.
        assert wait_for(lambda: (lv.get(max_age_s=5.0) or {}).get("seq") == 109, 5.0), lv.get(max_age_s=5.0)
    finally:
        child.close()
        bus.close()


def test_publisher_refuses_invalid_and_schema_less_topics() -> None:
    bus = Bus(BusConfig(rig=_rig()), node="solo")
    try:
        pub = bus.publisher(keys.APP_CONFIG)
        assert pub.reliable_block  # config BLOCKs by default
        assert not bus.publisher(keys.ROBOT_STATE).reliable_block
        with pytest.raises(ValueError):
            bus.publisher(keys.BENCH_CTL)
        with pytest.raises(ValueError):
            bus.publisher(keys.ALL)
        # An invalid message is a failed publish, counted and logged, never an exception that kills the node.
        assert pub.publish(assist=True) is None
        assert pub.counts()["publish_failed"] == {"schema.missing_field": 1}
        assert bus.counters()[keys.APP_CONFIG]["publish_failed_total"] == 1
        assert not pub.matched
    finally:
        bus.close()


def test_gossip_off_means_no_transitive_links() -> None:
    """b and c dial only a: with gossip off they never meet, and peers do not route, so c never hears b."""
    base, rig = find_free_base_port(3), _rig()
    a = Bus(BusConfig(rig=rig, listen=[f"tcp/127.0.0.1:{base}"]), node="a")
    b = Bus(BusConfig(rig=rig, listen=[f"tcp/127.0.0.1:{base + 1}"], connect=[f"tcp/127.0.0.1:{base}"]), node="b")
    c = Bus(BusConfig(rig=rig, listen=[f"tcp/127.0.0.1:{base + 2}"], connect=[f"tcp/127.0.0.1:{base}"]), node="c")
    got = {"a": 0, "c": 0}
    try:
        a.subscribe(keys.ROBOT_STATE, lambda m: got.__setitem__("a", got["a"] + 1))
        c.subscribe(keys.ROBOT_STATE, lambda m: got.__setitem__("c", got["c"] + 1))
        pub = b.publisher(keys.ROBOT_STATE)
        assert pub.wait_matched(5.0)
        time.sleep(0.3)
        for i in range(10):
            pub.put(example("robot_state", seq=i))
        assert wait_for(lambda: got["a"] == 10, 5.0)
        time.sleep(0.1)
        assert got["c"] == 0
        assert len(list(c.session.info.peers_zid())) == 1
    finally:
        for x in (a, b, c):
            x.close()


def test_bench_smoke() -> None:
    from teleop_app.benchmarks.bus import Config, run

    r = run(Config(n_rtt=200, burst=2000))
    assert r["lost"] == 0 and r["received"] == 2000
    assert 0 < r["rtt_p50_us"] <= r["rtt_p99_us"] and r["burst_msgs_per_s"] > 0


def test_bench_states_the_round_trip_over_plain_zenoh_and_profiles_both_processes(tmp_path, monkeypatch) -> None:
    """Issue 26: the round trip p99 over plain Zenoh's (same sessions, same run) is a target; profile=true writes
    one cProfile file per process whose callbacks (Zenoh's threads) show the codec and the schema checks."""
    import pstats

    from teleop_app import profiling
    from teleop_app.benchmarks.bus import Config, run

    monkeypatch.delenv(profiling.ENV, raising=False)
    r = run(Config(n_rtt=200, burst=500, profile=True, profile_dir=str(tmp_path)))
    monkeypatch.delenv(profiling.ENV, raising=False)  # activate() set it for this process and its children
    assert r["rtt_p99_over_raw"] == round(r["rtt_p99_us"] / r["raw_rtt_p99_us"], 2)
    assert r["targets"]["rtt_p99_over_raw"]["target"] == "<= 2.0"
    files = sorted(p.name.split("-")[0] for p in tmp_path.glob("*.pstats"))
    assert files == ["bench", "echo"], files
    for path in tmp_path.glob("*.pstats"):
        funcs = {f"{Path(f).name}:{name}" for f, _line, name in pstats.Stats(str(path)).stats}
        assert {"typed_decode.py:decode_validated", "typed_decode.py:_accept", "node.py:_on_sample"} <= funcs, (path.name, funcs)
    assert set(r["profile"]["files"]) == {p.name for p in tmp_path.glob("*.pstats")}
