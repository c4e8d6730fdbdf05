"""Camera glove source on the real right-hand video and on bad input: glove frames in the wrist frame, the right
hand chosen, lost hands counted, and every unusable camera or file refused with a message that says why."""
import argparse
import logging
import time

import numpy as np
import pytest

from teleop_app.commands import record_video as record_video_cmd
from teleop_app.glove.camera import CameraConfig, CameraError, CameraSource, FrameReader, track_video
from teleop_app.glove.replay import load_glove_recording


def _track(path, **kw):
    _, framer, frames = track_video(CameraConfig(video=str(path), **kw))
    out = list(frames)
    return framer.stats, out


def test_real_right_hand_becomes_wrist_frame_glove_frames(hand_clips):
    stats, frames = _track(hand_clips["right"])
    gloves = [f.glove for f in frames if f.glove is not None]
    assert stats.captured == 30 and stats.tracked >= 28 and stats.wrong_hand == 0
    g = gloves[0]
    assert g.handedness == "right" and 0.8 <= g.confidence <= 1.0
    assert g.source == "camera:video:right.avi"
    kp = np.stack([x.keypoints for x in gloves])
    # recordings/FORMAT.md's wrist frame: wrist at 0, the middle MCP along +z (~9 cm), index side +y, little −y.
    assert np.abs(kp[:, 0]).max() < 1e-6
    mcp9 = kp[:, 9].mean(0)
    assert 0.07 < mcp9[2] < 0.11 and abs(mcp9[0]) < 0.02 and abs(mcp9[1]) < 0.02
    assert np.all(kp[:, 5, 1] > kp[:, 17, 1] + 0.03)
    # Fingers toward +z, flexed toward +x (the palm side).
    assert np.all(kp[:, 12, 2] > 0.12) and kp[:, 12, 0].mean() > 0
    q = np.stack([x.wrist_quat for x in gloves])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)
    # Depth from the hand's apparent size: an arm's length from the camera, and smooth from frame to frame.
    pos = np.stack([x.wrist_pos for x in gloves])
    assert 0.2 < -pos[:, 0].mean() < 1.5
    assert np.abs(np.diff(pos, axis=0)).max() < 0.05


def test_left_hand_needs_mirror_and_mirror_maps_it_onto_the_right_hand(hand_clips, caplog):
    with caplog.at_level(logging.WARNING, logger="teleop_app.glove.camera"):
        stats, frames = _track(hand_clips["left"])
    assert stats.tracked == 0 and stats.wrong_hand == 30
    assert all(f.glove is None for f in frames)
    assert "pass --mirror" in caplog.text and caplog.text.count("only a left hand") == 1  # said once, not per frame
    stats, _ = _track(hand_clips["right"], mirror=True)  # --mirror: the left hand drives, a right one does not
    assert stats.tracked == 0 and stats.wrong_hand == 30

    _, right = _track(hand_clips["right"])
    stats, mirrored = _track(hand_clips["left"], mirror=True)
    assert stats.tracked >= 28
    pairs = [(a.glove, b.glove) for a, b in zip(right, mirrored) if a.glove is not None and b.glove is not None]
    assert all(m.handedness == "left" for _, m in pairs)
    # The mirror image of a mirrored right hand is that right hand again: the same wrist-frame keypoints.
    err = np.median([np.linalg.norm(r.keypoints - m.keypoints, axis=1).mean() for r, m in pairs])
    assert err < 0.02, err
    assert np.mean([m.keypoints[12, 0] for _, m in pairs]) > 0  # still flexed toward the palm (+x), not mirrored


def test_two_hands_in_view_the_configured_one_drives(hand_clips, caplog):
    with caplog.at_level(logging.WARNING, logger="teleop_app.glove.camera"):
        stats, frames = _track(hand_clips["two"], two_hands="always")
    assert stats.two_hands >= 25 and stats.tracked >= 25
    assert "2 hands in view; following the right hand" in caplog.text
    for f in frames:
        if f.glove is not None:
            assert f.glove.handedness == "right"
            # The right hand is the left half of the clip (the right half is its mirror image, a left hand).
            assert f.result.hand.image_px[:, 0].mean() < 320
    # With --mirror the left hand drives (mirrored), the right one is ignored.
    stats, frames = _track(hand_clips["two"], two_hands="always", mirror=True)
    assert stats.tracked >= 25
    assert all(f.glove.handedness == "left" for f in frames if f.glove is not None)


def test_the_default_search_finds_the_driving_hand_with_one_hand_tracked(hand_clips):
    """One-hand tracking (half the CPU) that looks for a second hand whenever it holds the wrong one."""
    for clip, mirror, hand in (("two", False, "right"), ("two", True, "left"), ("left", False, None)):
        stats, frames = _track(hand_clips[clip], mirror=mirror)
        gloves = [f.glove for f in frames if f.glove is not None]
        if hand is None:  # only the wrong hand in view: it keeps searching, and gives no frame
            assert not gloves and stats.wrong_hand == 30
            continue
        assert len(gloves) >= 25 and {g.handedness for g in gloves} == {hand}, (clip, mirror, stats)
    # The right hand alone: one-hand tracking throughout (never searched for a second).
    stats, _ = _track(hand_clips["right"])
    assert stats.two_hands == 0 and stats.tracked >= 28


def test_video_without_a_hand_gives_no_frames(hand_clips):
    stats, frames = _track(hand_clips["no_hand"])
    assert stats.captured == 30 and stats.no_hand == 30 and stats.tracked == 0
    assert all(f.glove is None for f in frames)


def test_unusable_inputs_are_refused_with_the_reason(tmp_path):
    with pytest.raises(CameraError, match="not found"):
        FrameReader(CameraConfig(video=str(tmp_path / "missing.mp4")))
    text = tmp_path / "notes.mp4"
    text.write_text("not a video")
    with pytest.raises(CameraError, match="not a video"):
        FrameReader(CameraConfig(video=str(text)))
    with pytest.raises(CameraError, match="no camera at device 57"):
        FrameReader(CameraConfig(device=57))
    with pytest.raises(ValueError, match="handedness"):
        CameraConfig(handedness="both").check()


class _SilentCamera:
    """A device that opens but never delivers a frame (in use elsewhere, or not a camera)."""

    def __init__(self, _target):
        self.reads = 0

    def isOpened(self):
        return True

    def set(self, *_):
        return True

    def get(self, _prop):
        return 0.0

    def read(self):
        self.reads += 1
        return False, None

    def grab(self):
        return False

    def release(self):
        pass


def test_a_device_that_gives_no_frames_is_reported_and_the_source_keeps_running():
    src = CameraSource(CameraConfig(device=3, no_frames_timeout_s=0.3), capture_factory=_SilentCamera)
    try:
        deadline = time.monotonic() + 5.0
        while not src.error and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "camera 3 opened but delivered no frame" in src.error
        assert src.status().startswith("error:")
        assert src.next_frame(time.monotonic()) is None
        assert src.reading and not src.finished  # still trying: frames may come back
        assert src.stats.read_failures > 3
    finally:
        src.close()


def test_camera_source_serves_each_new_frame_once_in_real_time(hand_clips):
    src = CameraSource(CameraConfig(video=str(hand_clips["right"])))
    got = []
    try:
        t0 = time.monotonic()
        while not src.finished and time.monotonic() - t0 < 10.0:
            f = src.next_frame(time.monotonic())
            if f is not None:
                got.append(f)
            time.sleep(0.005)
        elapsed = time.monotonic() - t0
    finally:
        src.close()
    seqs = [f.seq for f in got]
    assert seqs == sorted(set(seqs)) and seqs  # on a loaded machine most frames may be skipped (next line)
    # Every video frame was tracked or, when tracking fell behind the video's clock, skipped (counted).
    assert src.stats.captured + src.stats.skipped == 30
    assert elapsed > 0.8  # 30 frames at 30 fps: played in real time, not as fast as it goes
    assert all(abs(f.t_s - time.monotonic()) < 15 for f in got)  # capture stamps on the consumer's clock
    assert "tracked" in src.status() and src.view() is not None


def _record_args(*argv):
    p = argparse.ArgumentParser()
    record_video_cmd.add_arguments(p)
    return p.parse_args(list(argv))


def test_record_video_writes_a_replayable_recording(hand_clips, tmp_path, caplog):
    with caplog.at_level(logging.INFO):
        rc = record_video_cmd.main(_record_args(str(hand_clips["right"]), "clip.dgrec", "--root", str(tmp_path)))
    assert rc == 0
    assert "30 frames tracked" in caplog.text or "/30 frames tracked" in caplog.text
    frames, recv, rec = load_glove_recording("clip.dgrec", tmp_path)
    assert len(frames) >= 28 and rec.header.rate_hz == 30.0
    assert rec.header.meta["video"] == "right.avi" and len(rec.header.meta["video_sha256"]) == 64
    assert frames[1].t_s == pytest.approx(frames[1].seq / 30.0) and recv[1] == pytest.approx(frames[1].t_s)
    # Exists: refused without --overwrite; a video without a hand writes nothing and says so.
    assert record_video_cmd.main(_record_args(str(hand_clips["right"]), "clip.dgrec", "--root", str(tmp_path))) == 2
    caplog.clear()
    assert record_video_cmd.main(_record_args(str(hand_clips["no_hand"]), "empty.dgrec", "--root", str(tmp_path))) == 1
    assert not (tmp_path / "empty.dgrec").exists() and "no hand tracked" in caplog.text
    assert record_video_cmd.main(_record_args(str(tmp_path / "nope.mp4"), "x.dgrec", "--root", str(tmp_path))) == 2
