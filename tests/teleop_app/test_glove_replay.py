import numpy as np
import pytest

from teleop_app.bus import keys
from teleop_app.glove.base import GloveSource
from teleop_app.glove.frame import GloveFrame
from teleop_app.glove.replay import ReplayConfig, ReplaySource, load_glove_recording
from teleop_app.glove.samples import write_synthetic_recording
from teleop_app.glove.synthetic import GloveScript, SyntheticGloveConfig
from teleop_app.recording import RecordingHeader, RecordingWriter, read_recording
from teleop_app.recording.format import FRAME_HEAD

RATE = 10.0


def _frames(n: int = 11) -> list[GloveFrame]:
    # Frame k at t = 5 + k/10 s; its keypoint 0 x-coordinate encodes k for easy checking.
    kp = np.zeros((21, 3))
    out = []
    for k in range(n):
        kp = kp.copy()
        kp[0, 0] = k
        out.append(GloveFrame(5.0 + k / RATE, 100 + k, "rec", kp, np.zeros(3), [1, 0, 0, 0]))
    return out


def _k(frame: GloveFrame | None) -> int | None:
    return None if frame is None else int(frame.keypoints[0, 0])


def _play(src: ReplaySource, times) -> list[int | None]:
    return [_k(src.next_frame(t)) for t in times]


def test_plays_at_recorded_timestamps_and_finishes():
    src = ReplaySource(_frames())
    assert isinstance(src, GloveSource) and src.duration_s == pytest.approx(1.0)
    assert _play(src, [50.0, 50.05, 50.1, 50.1, 50.35, 50.95, 51.0, 52.0]) == [0, None, 1, None, 3, 9, 10, None]
    assert src.finished


def test_restamping_uses_the_consumer_clock_and_keeps_seq():
    src = ReplaySource(_frames())
    src.next_frame(50.0)
    f = src.next_frame(50.25)
    assert _k(f) == 2 and f.t_s == pytest.approx(50.2) and f.seq == 2 and f.source == "replay:rec"
    raw = ReplaySource(_frames(), ReplayConfig(restamp=False))
    raw.next_frame(0.0)
    g = raw.next_frame(0.25)
    assert g.t_s == pytest.approx(5.2) and g.seq == 102 and g.source == "rec"


def test_speed():
    fast = ReplaySource(_frames(), ReplayConfig(speed=2.0))
    assert _play(fast, [0.0, 0.1, 0.25, 0.5]) == [0, 2, 5, 10]
    slow = ReplaySource(_frames())
    assert _play(slow, [0.0, 0.3]) == [0, 3]
    slow.set_speed(0.5, now_s=0.3)
    assert _play(slow, [0.5, 0.7]) == [4, 5]


def test_pause_and_resume():
    src = ReplaySource(_frames())
    assert _play(src, [0.0, 0.3]) == [0, 3]
    src.pause(0.3)
    assert _play(src, [0.5, 5.0]) == [None, None] and src.position_s(5.0) == pytest.approx(0.3)
    src.resume(5.0)
    assert _play(src, [5.1, 5.25]) == [4, 5]


def test_seek_forward_back_and_while_paused():
    src = ReplaySource(_frames())
    assert _play(src, [0.0, 0.2]) == [0, 2]
    src.seek(0.8, now_s=0.2)
    assert _play(src, [0.2, 0.3]) == [8, 9]
    src.seek(0.15, now_s=0.3)
    f = src.next_frame(0.3)
    assert _k(f) == 1 and f.seq > 9  # replayed frames keep seq increasing
    src.pause(0.3)
    src.seek(0.55)
    assert _play(src, [0.4, 0.9]) == [5, None]


def test_loop_wraps_with_one_frame_period_and_increasing_seq():
    src = ReplaySource(_frames(), ReplayConfig(loop=True))
    got = [src.next_frame(t) for t in np.arange(0.0, 2.5, 0.1) + 1e-6]
    assert [_k(f) for f in got] == list(range(11)) + list(range(11)) + [0, 1, 2]
    seqs = [f.seq for f in got]
    assert all(b > a for a, b in zip(seqs, seqs[1:]))
    assert not src.finished


def test_replays_a_recording_file_and_keeps_the_good_part_of_a_damaged_one(tmp_path):
    script = GloveScript((("open", 0.5), ("precision_pinch", 0.5)))
    path = tmp_path / "g.dgrec"
    n = write_synthetic_recording(path, script, SyntheticGloveConfig(rate_hz=20.0, latency_s=0.05))
    frames, recv, rec = load_glove_recording(path, root=tmp_path)
    assert len(frames) == n == 20 and rec.header.hand_model["scale"] == 1.0
    assert recv[0] == pytest.approx(frames[0].t_s + 0.05)
    src = ReplaySource.from_file("g.dgrec", root=tmp_path, config=ReplayConfig(clock="recv"))
    assert _k(src.next_frame(0.0)) is not None and src.duration_s == pytest.approx(0.95)
    data = path.read_bytes()
    path.write_bytes(data[: rec.records[-1].offset + 10])  # a writer killed inside its last frame
    frames, _, rec = load_glove_recording(path, root=tmp_path)
    assert len(frames) == 19 and rec.issues[0].kind == "truncated"


def test_malformed_glove_records_are_skipped(tmp_path):
    path = tmp_path / "m.dgrec"
    with RecordingWriter(path, RecordingHeader(source="t", topics=[keys.GLOVE_FRAME])) as w:
        w.write(keys.GLOVE_FRAME, _frames(1)[0].to_message(), recv_s=0.0)
        w.write(keys.GLOVE_FRAME, {"schema": "glove_frame", "v": 1, "t_s": 1.0}, recv_s=1.0)
        w.write("robot/state", {"q": np.zeros(16)}, recv_s=1.0)
    frames, _, _ = load_glove_recording(path, root=tmp_path)
    assert len(frames) == 1


def test_a_corrupt_record_is_reported_with_its_offset_and_the_rest_still_plays(tmp_path, caplog):
    path = tmp_path / "c.dgrec"
    with RecordingWriter(path, RecordingHeader(source="t", topics=[keys.GLOVE_FRAME])) as w:
        for f in _frames():
            w.write(keys.GLOVE_FRAME, f.to_message(), recv_s=f.t_s)
    intact = read_recording(path)
    bad = intact.records[4].offset
    data = bytearray(path.read_bytes())
    data[bad + FRAME_HEAD.size + 30] ^= 0xFF
    path.write_bytes(bytes(data))
    with caplog.at_level("WARNING"):
        src = ReplaySource.from_file("c.dgrec", root=tmp_path)
    assert f"corrupt at byte {bad}" in caplog.text
    assert src.recording.issues[0].offset == bad and src.recording.issues[0].resumed_at == intact.records[5].offset
    played = [_k(f) for t in np.arange(0.0, 1.2, 0.05) if (f := src.next_frame(t)) is not None]
    assert played == [0, 1, 2, 3, 5, 6, 7, 8, 9, 10]  # the frames before and after the damage


def test_frames_due_skips_nothing_however_coarse_the_polls():
    src = ReplaySource(_frames(), ReplayConfig(loop=True))
    polls = [src.frames_due(t) for t in (0.0, 0.35, 0.36, 1.25, 3.0)]
    ks = [[_k(f) for f in p] for p in polls]
    assert ks[:4] == [[0], [1, 2, 3], [], [4, 5, 6, 7, 8, 9, 10, 0, 1]]
    assert ks[4] == [9, 10, 0, 1, 2, 3, 4, 5, 6, 7, 8]  # a stall longer than a loop: the newest loop's worth
    assert len(src.frames_due(10.0)) == 11
    seqs = [f.seq for p in polls for f in p]
    assert all(b > a for a, b in zip(seqs, seqs[1:]))
    late = polls[1]
    assert [f.t_s for f in late] == pytest.approx([0.35 - 0.25, 0.35 - 0.15, 0.35 - 0.05])  # stamped when due
    once = ReplaySource(_frames())
    assert [_k(f) for f in once.frames_due(0.0) + once.frames_due(5.0)] == list(range(11)) and once.finished
