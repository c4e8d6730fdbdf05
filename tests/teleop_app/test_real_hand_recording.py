"""The shipped real-hand recording (recordings/real_hand_video.dgrec, tracked from dex-retargeting's MIT-licensed
right-hand video): what it holds, and the retargeter on a real human hand — fingertip-vector error, joint limits,
smoothness, iteration cap. The bounds are regressions guards around the figures in docs/retarget.md."""
import numpy as np
import pytest

from retarget import RetargetConfig
from teleop_app.benchmarks.retarget import quality_figures
from teleop_app.glove.camera import CameraConfig, track_video
from teleop_app.glove.replay import load_glove_recording

NAME = "real_hand_video.dgrec"


@pytest.fixture(scope="module")
def real_hand():
    frames, _, rec = load_glove_recording(NAME)
    return frames, rec


def test_the_recording_is_a_tracked_right_hand_with_its_origin(real_hand):
    frames, rec = real_hand
    h = rec.header
    assert h.source == "camera:video:human_hand_video.mp4" and h.rate_hz == 30.0
    assert h.meta["video_frames"] == 621 and len(h.meta["video_sha256"]) == 64
    assert "MIT" in h.meta["note"] and "dex-retargeting" in h.meta["note"]
    assert len(frames) >= 600  # 621 video frames, a few without a confident hand
    assert {f.handedness for f in frames} == {"right"}
    assert min(f.confidence for f in frames) >= CameraConfig().min_confidence
    seqs = [f.seq for f in frames]
    assert seqs == sorted(seqs) and seqs[-1] <= 620
    assert all(f.t_s == pytest.approx(f.seq / 30.0) for f in frames)


def test_retargeter_on_a_real_human_hand(real_hand):
    frames, rec = real_hand
    q = quality_figures(np.stack([f.keypoints for f in frames]), rec.header.rate_hz)
    assert q["joint_limit_violations"] == 0
    # The camera issue's targets (#12, item 6). Measured 6.4 mm (raw 4.8; thumb 29.3, whose base sits too low to
    # follow a human thumb: docs/retarget.md), pinch 10.4 / 6.9 / 4.6 mm, iteration cap on no frame.
    assert q["tip_vector_err_mm_median"] <= 7.0
    assert q["tip_vector_err_mm_median_fingers"] < 5.0
    assert q["tip_vector_err_mm_median_raw"] <= q["tip_vector_err_mm_median"] + 0.5
    pinch = q["pinch_dist_err_mm_median"]
    assert pinch["index_tip"] <= 11.3 and pinch["middle_tip"] <= 9.9 and pinch["ring_tip"] <= 7.5, pinch
    # Smoothness: no commanded joint faster than the hand's rated 6.28 rad/s (the tracker's jitter gives ~10 raw).
    assert q["joint_speed_rad_s_max"] <= 6.28 + 1e-9 < q["joint_speed_rad_s_p99_raw"]
    assert q["iteration_cap_fraction"] <= 0.01


def test_open_pinches_matched_by_length_keep_the_real_thumb_from_dragging_the_fingers(real_hand):
    """Matched as vectors, the open pinches carry the low robot thumb's shortfall to the fingers: every error is
    larger, and the index pinch misses its target (measured 11.7 vs 10.4 mm; fingers 4.6 vs 4.1 mm)."""
    frames, rec = real_hand
    kps = np.stack([f.keypoints for f in frames])
    config = RetargetConfig.load("allegro_right")
    by_length = quality_figures(kps, rec.header.rate_hz, config)
    by_vector = quality_figures(kps, rec.header.rate_hz, config.replace(pinch={"open_length_only": False}))
    for name, err in by_length["pinch_dist_err_mm_median"].items():
        assert err < by_vector["pinch_dist_err_mm_median"][name], name
    assert by_vector["pinch_dist_err_mm_median"]["index_tip"] > 11.3 >= by_length["pinch_dist_err_mm_median"]["index_tip"]
    assert by_length["tip_vector_err_mm_median_fingers"] < by_vector["tip_vector_err_mm_median_fingers"]


def test_record_video_reproduces_the_shipped_frames(real_hand, hand_video):
    """The recording is what `dexgen record-video` makes of the video (first 2 s, the full landmark model)."""
    frames, rec = real_hand
    cfg = CameraConfig(**{**rec.header.meta["camera_config"], "video": str(hand_video),
                          "smoothing": CameraConfig().smoothing})
    _, _, it = track_video(cfg)
    shipped = {f.seq: f for f in frames}
    errs = []
    for vf in it:
        if vf.index >= 60:
            break
        if vf.glove is not None and vf.index in shipped:
            errs.append(np.abs(vf.glove.keypoints - shipped[vf.index].keypoints).max())
    assert len(errs) >= 55 and max(errs) < 2e-3, max(errs)
