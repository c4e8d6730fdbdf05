import argparse
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import wait_for
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.commands import record as record_cmd
from teleop_app.glove.frame import GloveFrame
from teleop_app.nodes.recorder import RecorderNode, RecorderNodeConfig
from teleop_app.recording import read_recording
from teleop_app.topology import NODE_TABLE, TopologyConfig

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def topology() -> TopologyConfig:
    return TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))


def _frame(seq: int) -> dict:
    kp = np.zeros((21, 3), dtype=np.float32)
    kp[0, 0] = seq
    return GloveFrame(time.time(), seq, "test", kp, np.zeros(3), [1, 0, 0, 0]).to_message()


def _record_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    record_cmd.add_arguments(parser)
    return parser.parse_args([*argv, "--insecure"])  # the test's buses are unsecured


def test_recorder_writes_every_topic_and_the_file_reads_back(topology, tmp_path):
    with Bus(topology.bus_for("recorder"), node="recorder") as rec_bus, \
            Bus(topology.bus_for("input"), node="input") as bus:
        node = RecorderNode(RecorderNodeConfig(out="session.dgrec", root=str(tmp_path), heartbeat_hz=20.0), rec_bus)
        glove = bus.publisher(keys.GLOVE_FRAME)
        config = bus.publisher(keys.APP_CONFIG)  # BLOCK by default: settings must not be lost
        trial = bus.publisher(keys.TRIAL_EVENT)
        bus.start_heartbeat(rate_hz=20.0)
        assert glove.wait_matched(5.0) and config.wait_matched(5.0) and trial.wait_matched(5.0)
        seqs = [s for s in range(40) if s not in (10, 11, 25)]  # three frames lost upstream, in two gaps
        for s in seqs:
            glove.put(_frame(s))
        glove.put_raw(b"\xc1 not msgpack")  # the bus drops it; the recorder never sees it
        for i in range(5):
            config.publish(assist=bool(i % 2), guidance_strength=0.5, ddim_steps=10, mode="default",
                           input_source="synthetic", object_name="cube", estop=False)
        trial.publish(trial_id="t1", participant="p", condition="dexgen", task="reorient", event="start")
        wait_for(lambda: node.counts().get(keys.TRIAL_EVENT, None) is not None
                 and node.counts().get("health/input", None) is not None, 5.0)
        time.sleep(0.1)
        counts = node.counts()
        node.close()
    rec = read_recording(tmp_path / "session.dgrec")
    assert rec.ok and rec.header.source == "recorder" and rec.header.topics == [keys.ALL]
    topics = rec.topic_counts()
    assert topics[keys.GLOVE_FRAME] == len(seqs) and topics[keys.APP_CONFIG] == 5 and topics[keys.TRIAL_EVENT] == 1
    assert topics["health/input"] >= 1 and topics["health/recorder"] >= 1
    assert {t: c.written for t, c in counts.items()} == {t: n for t, n in topics.items() if t in counts}
    g = counts[keys.GLOVE_FRAME]
    assert g.seq_gaps == 2 and g.missing == 3 and g.errors == 0
    frames = [GloveFrame.from_message(r.message) for r in rec.messages(keys.GLOVE_FRAME)]
    assert [f.seq for f in frames] == seqs and frames[5].keypoints[0, 0] == 5
    assert rec.messages(keys.APP_CONFIG)[1].message["assist"] is True
    recv = [r.recv_s for r in rec.records]
    assert abs(recv[-1] - time.time()) < 5.0  # wall clock, comparable with the messages' t_s


def test_head_records_come_first_while_a_stream_is_running(topology, tmp_path):
    """A trial's recording starts with the settings in force, even when other topics are streaming already."""
    import threading

    head = {"schema": "x", "assist": True}
    with Bus(topology.bus_for("recorder"), node="recorder") as rec_bus, \
            Bus(topology.bus_for("input"), node="input") as bus:
        glove = bus.publisher(keys.GLOVE_FRAME)
        probe = RecorderNode(RecorderNodeConfig(out="probe.dgrec", root=str(tmp_path), heartbeat_hz=0.0), rec_bus)
        assert glove.wait_matched(5.0)
        stop = threading.Event()

        def stream():
            s = 0
            while not stop.is_set():
                glove.put(_frame(s))
                s += 1
                time.sleep(0.0005)

        t = threading.Thread(target=stream, daemon=True)
        t.start()
        try:
            assert wait_for(lambda: probe.counts().get(keys.GLOVE_FRAME, None) is not None, 5.0)
            nodes = [RecorderNode(RecorderNodeConfig(out=f"r{i}.dgrec", root=str(tmp_path), heartbeat_hz=0.0),
                                  rec_bus, head=[(keys.APP_CONFIG, head)]) for i in range(5)]
            time.sleep(0.1)
        finally:
            stop.set()
            t.join(2.0)
        for n in nodes + [probe]:
            n.close()
    for i in range(5):
        rec = read_recording(tmp_path / f"r{i}.dgrec")
        assert rec.ok and rec.records[0].topic == keys.APP_CONFIG and rec.records[0].message["assist"] is True
        assert rec.topic_counts()[keys.GLOVE_FRAME] > 0


def test_a_killed_recorder_loses_at_most_100_ms(topology, tmp_path):
    out = tmp_path / "killed.dgrec"
    cmd = [sys.executable, "-m", "teleop_app.commands.record", out.name, "--root", str(tmp_path),
           "--base-port", str(topology.base_port), "--insecure", "--topics", keys.GLOVE_FRAME, "--set", "heartbeat_hz=0"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        with Bus(topology.bus_for("input"), node="input") as bus:
            pub = bus.publisher(keys.GLOVE_FRAME)
            assert pub.wait_matched(20.0), "the recorder subprocess did not subscribe"
            seq, start = 0, time.monotonic()
            # 50 Hz: slow enough that the file buffer (8 KiB, ~12 records) would hold ~250 ms without the flusher.
            while time.monotonic() - start < 1.0:
                pub.put(_frame(seq))
                seq += 1
                time.sleep(0.02)
            t_kill = time.time()
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    rec = read_recording(out)
    # At worst a torn last record, never corruption; and never "ok": a killed recorder writes no close record.
    assert rec.issues and all(i.kind in ("truncated", "unclosed") for i in rec.issues)
    last = rec.records[-1]
    assert len(rec.records) > 30
    assert t_kill - last.recv_s <= 0.1, f"lost {1e3 * (t_kill - last.recv_s):.0f} ms"
    assert t_kill - last.message["t_s"] <= 0.1


def test_record_synthetic_writes_a_file_without_the_bus(tmp_path, caplog):
    with caplog.at_level(logging.INFO):
        assert record_cmd.main(_record_args("synth.dgrec", "--synthetic", "pinch_regrasp", "--duration", "1.5",
                                            "--rate-hz", "40", "--root", str(tmp_path))) == 0
    rec = read_recording(tmp_path / "synth.dgrec")
    assert rec.ok and len(rec.messages(keys.GLOVE_FRAME)) == 60 and rec.header.rate_hz == 40.0
    assert rec.header.hand_model is not None and "wrote 60 synthetic glove frames" in caplog.text
    # An existing file is kept unless --overwrite.
    assert record_cmd.main(_record_args("synth.dgrec", "--synthetic", "demo", "--root", str(tmp_path))) == 2
    assert record_cmd.main(_record_args("synth.dgrec", "--synthetic", "demo", "--duration", "0.5",
                                        "--root", str(tmp_path), "--overwrite")) == 0
    assert len(read_recording(tmp_path / "synth.dgrec").records) == 30


def test_record_refuses_a_path_outside_the_root(tmp_path, caplog):
    root = tmp_path / "recs"
    root.mkdir()
    with caplog.at_level(logging.ERROR):
        assert record_cmd.main(_record_args(str(tmp_path / "out.dgrec"), "--root", str(root))) == 2
        assert record_cmd.main(_record_args("../out.dgrec", "--synthetic", "demo", "--root", str(root))) == 2
        assert record_cmd.main(_record_args("x.dgrec", "--synthetic", "juggle", "--root", str(root))) == 2
        assert record_cmd.main(_record_args("x.dgrec", "--topics", "glove/frames", "--root", str(root))) == 2
    for why in ("outside the recordings folder", "'..'", "unknown glove script", "'glove/frames' carries no schema"):
        assert why in caplog.text
    assert not any(root.iterdir()) and not (tmp_path / "out.dgrec").exists()
    assert os.listdir(tmp_path) == ["recs"]


def test_the_header_records_the_guidance_settings_given_at_the_start(topology, tmp_path):
    """A trial's or session's recording header carries the controller's settings in force when it began."""
    from controller.model import GuidanceSettings

    guidance = GuidanceSettings(command_filter=0.5).to_dict()
    with Bus(topology.bus_for("recorder"), node="recorder") as rec_bus:
        node = RecorderNode(RecorderNodeConfig(out="g.dgrec", root=str(tmp_path), heartbeat_hz=0.0), rec_bus,
                            header_meta={"guidance": guidance})
        node.close()
    header = read_recording(tmp_path / "g.dgrec").header
    assert header.meta["guidance"] == guidance and header.meta["rig"] == rec_bus.rig
