"""Recording under faults (issue 16, items 8 and 9): a file cut at a record boundary reads as unclosed, not "ok";
appending keeps one close record at the end; the console says when the recorder stops."""
from __future__ import annotations

import os
import resource
import threading
import time

from helpers import wait_for
from node_process import Heartbeats, start_node, stop_node
from teleop_app.benchmarks.faults.recorder import start_recorder_with_file_limit
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.bus.examples import example
from teleop_app.nodes.console import ConsoleNode, ConsoleNodeConfig
from teleop_app.recording import RecordingHeader, RecordingReader, RecordingWriter, read_recording
from teleop_app.topology import NODE_TABLE, TopologyConfig


def _write(path, n: int) -> list[int]:
    """A closed recording of n robot_state records; returns each record's start offset."""
    with RecordingWriter(path, RecordingHeader(source="test")) as w:
        for i in range(n):
            w.write(keys.ROBOT_STATE, example("robot_state", seq=i))
    return [r.offset for r in read_recording(path).records]


def test_closed_file_reads_ok_and_a_cleanly_cut_one_reads_unclosed(tmp_path):
    path = tmp_path / "a.dgrec"
    offsets = _write(path, 10)
    rec = read_recording(path)
    assert rec.ok and rec.closed and len(rec.records) == 10
    # Cut exactly at a record boundary (what a killed writer leaves between two records): no torn bytes at all.
    os.truncate(path, offsets[7])
    rec = read_recording(path)
    assert len(rec.records) == 7 and not rec.closed
    assert not rec.ok and [i.kind for i in rec.issues] == ["unclosed"]
    assert "close record" in str(rec.issues[0])
    # Cut without the close record only (the whole data intact): still not ok, the reader cannot know.
    path2 = tmp_path / "b.dgrec"
    _write(path2, 3)
    with RecordingReader(path2) as reader:
        list(reader)
        close_at = reader.close_offset
    assert close_at is not None and close_at < path2.stat().st_size
    os.truncate(path2, close_at)
    rec2 = read_recording(path2)
    assert len(rec2.records) == 3 and [i.kind for i in rec2.issues] == ["unclosed"]


def test_append_to_a_closed_file_moves_its_close_record_to_the_end(tmp_path):
    path = tmp_path / "a.dgrec"
    _write(path, 5)
    with RecordingWriter(path, RecordingHeader(source="other"), append=True) as w:
        assert w.header.source == "test"  # the file's own header is kept
        for i in range(5, 8):
            w.write(keys.ROBOT_STATE, example("robot_state", seq=i))
    rec = read_recording(path)
    assert rec.ok and rec.closed
    assert [r.message["seq"] for r in rec.records] == list(range(8))


def test_killed_recorder_process_leaves_an_unclosed_file_and_a_stopped_one_a_closed_file(tmp_path):
    base = find_free_base_port(len(NODE_TABLE))
    bus = Bus(TopologyConfig(base_port=base).bus_joining(), node="faults")
    try:
        pub = bus.publisher(keys.ROBOT_STATE)
        for name, stop in (("killed.dgrec", "kill"), ("stopped.dgrec", "term")):
            proc = start_node("recorder", base, [f"root={tmp_path}", f"out={name}"], tmp_path / f"{name}.log")
            assert pub.wait_matched(30.0)
            for i in range(30):
                pub.put(example("robot_state", seq=i))
                time.sleep(0.01)
            time.sleep(0.5)
            if stop == "kill":
                proc.kill()
                proc.wait()
            else:
                stop_node(proc)
            assert wait_for(lambda: not pub.matched, 10.0)
            rec = read_recording(tmp_path / name)
            assert len(rec.records) >= 25
            if stop == "kill":
                assert not rec.ok and not rec.closed and rec.issues[-1].kind in ("unclosed", "truncated")
            else:
                assert rec.ok and rec.closed
    finally:
        bus.close()


def test_console_shows_that_recording_stopped(tmp_path):
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    console_bus = Bus(topo.bus_for("console"), node="console")
    cfg = ConsoleNodeConfig(port=0, state_file="", adopt_wait_s=0.1, study="", heartbeat_stale_s=1.0, status_hz=10.0)
    node = ConsoleNode(cfg, console_bus)
    t = threading.Thread(target=node.run, daemon=True)
    t.start()
    proc = start_node("recorder", topo.base_port, [f"root={tmp_path}", "out=s.dgrec"], tmp_path / "rec.log")
    try:
        line = lambda: node.app.status.line.content  # noqa: E731
        assert wait_for(lambda: "recorder" in node.app.status.table.content, 30.0), "no recorder heartbeat seen"
        assert "Recording stopped" not in line()
        proc.kill()
        proc.wait()
        assert wait_for(lambda: "Recording stopped" in line(), 10.0), line()
    finally:
        if proc.poll() is None:
            proc.kill()
        node.stop()
        t.join(5)
        node.close()
        console_bus.close()


def test_a_recorder_that_cannot_write_says_so_in_red_and_keeps_what_it_received(tmp_path):
    """Issue 24 item 5: the recorder process's disk fills; its heartbeat turns to an error at once, the console's
    status line shows it in red, the file holds every record before the fault (no torn one), and when space comes
    back the records received meanwhile are written too: nothing is lost."""
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    robot_bus = Bus(topo.bus_for("robot"), node="robot")  # the recorder dials it, as it dials the rig's robot
    console_bus = Bus(topo.bus_for("console"), node="console")
    cfg = ConsoleNodeConfig(port=0, state_file="", adopt_wait_s=0.1, study="", heartbeat_stale_s=2.0, status_hz=10.0)
    node = ConsoleNode(cfg, console_bus)
    t = threading.Thread(target=node.run, daemon=True)
    t.start()
    beats = Heartbeats(console_bus, "recorder")
    proc = start_recorder_with_file_limit(topo.base_port, str(tmp_path), "full.dgrec", 48 * 1024,
                                          str(tmp_path / "rec.log"))
    pub = robot_bus.publisher(keys.ROBOT_STATE)
    sent = 0
    try:
        assert pub.wait_matched(30.0), "the recorder never subscribed"
        assert wait_for(lambda: beats.get() is not None, 30.0)
        assert beats.get()["status"].startswith("recording")
        # ~1.3 kB a record: 48 kB fill after ~35; send 100.
        for _ in range(100):
            pub.put(example("robot_state", seq=sent))
            sent += 1
            time.sleep(0.01)
        assert wait_for(lambda: beats.get()["status"].startswith("error"), 3.0), beats.get()["status"]
        assert "File too large" in beats.get()["status"] and "waiting" in beats.get()["status"]
        assert wait_for(lambda: "Recording failing" in node.app.status.line.content
                        and "color:red" in node.app.status.line.content, 5.0), node.app.status.line.content
        during = read_recording(tmp_path / "full.dgrec")
        seqs = [r.message["seq"] for r in during.messages(keys.ROBOT_STATE)]
        assert seqs == list(range(len(seqs))) and 10 < len(seqs) < sent  # a whole prefix, no gap
        assert [i.kind for i in during.issues] == ["unclosed"]  # no torn record
        resource.prlimit(proc.pid, resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
        for _ in range(20):
            pub.put(example("robot_state", seq=sent))
            sent += 1
            time.sleep(0.01)
        assert wait_for(lambda: beats.get()["status"].startswith("recording"), 3.0), beats.get()["status"]
        assert wait_for(lambda: "Recording failing" not in node.app.status.line.content, 5.0)
    finally:
        stop_node(proc)
        node.stop()
        t.join(5)
        node.close()
        console_bus.close()
        pub.close()
        robot_bus.close()
    rec = read_recording(tmp_path / "full.dgrec")
    assert rec.ok and [r.message["seq"] for r in rec.messages(keys.ROBOT_STATE)] == list(range(sent))
