"""More real hands than the one clip the retargeter was tuned on (issue 25, item 8): what each shipped recording
holds and where it came from, the Leap Motion importer, and the retargeting figures on the clips no one tuned on
(docs/retarget.md, "More real hands"). Tuned on: real_hand_video (earlier work). Held out: leap_finger_tap,
fingerpose_gestures."""
from pathlib import Path

import numpy as np
import pytest

from teleop_app.benchmarks.retarget import PINCH_BAND_M, quality_figures
from teleop_app.glove.leap_recording import LeapRecordingError, leap_keypoints, lzstring_decompress_base64
from teleop_app.glove.replay import load_glove_recording
from teleop_app.recording import DEFAULT_RECORDINGS_ROOT

LEAP_SOURCE = DEFAULT_RECORDINGS_ROOT / "sources" / "finger-tap-54fps.json.lz"
TIP_TARGET_MM = 7.0  # the camera issue's fingertip-vector target (#12, item 6), met on the tuned clip
CLOSING_TOLERANCE_MM = 5.0  # robot pinch no more than this closer than the scaled human's while the hand is near


def _stream(name: str):
    frames, _, rec = load_glove_recording(name)
    return np.stack([f.keypoints for f in frames]), rec


@pytest.mark.parametrize("name, licence, frames, rate", [
    ("fingerpose_gestures", "MIT", 43, 10.0),
    ("leap_finger_tap", "Apache", 89, 54.0),
])
def test_each_new_real_hand_ships_with_its_origin_and_licence(name, licence, frames, rate):
    kps, rec = _stream(f"{name}.dgrec")
    h = rec.header
    assert len(kps) == frames and h.rate_hz == pytest.approx(rate) and h.hand_model is None
    assert licence in h.meta["note"]
    text = (DEFAULT_RECORDINGS_ROOT / f"{name}.LICENSE").read_text()
    assert licence in text and f"recordings/{name}.dgrec" in text


def test_fingerpose_clip_is_the_record_video_of_the_gif_mirrored():
    _, rec = _stream("fingerpose_gestures.dgrec")
    h = rec.header
    assert h.source == "camera:video:fingers-lq.gif" and h.meta["video_frames"] == 43
    assert h.meta["camera_config"]["mirror"] is True and h.meta["camera_config"]["model_complexity"] == 1


def test_leap_importer_decodes_the_shipped_source_into_the_shipped_recording():
    """LZString base64 → LeapJS Playback JSON → MANO-ordered keypoints in the wrist frame, as shipped."""
    world, t_s, sides, meta = leap_keypoints(LEAP_SOURCE)
    assert meta["frameRate"] == "54" and set(sides) == {"right"} and world.shape == (89, 21, 3)
    assert 1.0 / np.diff(t_s).mean() == pytest.approx(54.0, abs=1.0)
    frames, _, rec = load_glove_recording("leap_finger_tap.dgrec")
    assert rec.header.source == "leap:recording:finger-tap-54fps.json.lz"
    assert [f.t_s for f in frames] == pytest.approx(list(t_s), abs=1e-6)
    # Bone lengths survive the frame change (a rigid motion): wrist → middle MCP, index MCP → tip.
    for f, w in zip(frames[::10], world[::10]):
        for a, b in ((0, 9), (5, 8)):
            assert np.linalg.norm(f.keypoints[b] - f.keypoints[a]) == pytest.approx(np.linalg.norm(w[b] - w[a]),
                                                                                    abs=1e-5)
    # The wrist frame of recordings/FORMAT.md: +z to the middle MCP, +y to the index side.
    k = np.mean([f.keypoints for f in frames], axis=0)
    assert k[9, 2] > 0.05 and k[5, 1] > k[17, 1]


def test_lzstring_reader_refuses_what_is_not_lzstring(tmp_path):
    with pytest.raises(LeapRecordingError):
        lzstring_decompress_base64("not base64 text!")
    bad = tmp_path / "x.json.lz"
    bad.write_text("{\"frames\": []}")
    with pytest.raises(LeapRecordingError, match="not a LeapJS Playback recording"):
        leap_keypoints(bad)


def test_held_out_leap_hand_meets_the_tip_targets():
    """Held out (no setting was chosen on it). Measured 3.4 mm median (p90 13.0, raw 1.3; thumb 13.0), already
    with the retargeter of main: this is a guard, not a fix."""
    kps, rec = _stream("leap_finger_tap.dgrec")
    q = quality_figures(kps, rec.header.rate_hz)
    assert q["tip_vector_err_mm_median"] <= TIP_TARGET_MM
    assert q["tip_vector_err_mm_median_raw"] <= TIP_TARGET_MM
    assert q["joint_limit_violations"] == 0 and q["iteration_cap_fraction"] <= 0.01
    # Finger taps, no pinch: no frame has a thumb–finger distance in the closing band, so nothing to over-close.
    assert all(v is None for v in q["pinch_closing"].values())


@pytest.mark.xfail(strict=True, reason="not met: 22.2 mm median (fingers 17.4; ring 29.2, thumb 39.9) on the "
                   "fingerpose hand's victory and thumbs-up poses (docs/retarget.md, More real hands)")
def test_held_out_fingerpose_hand_meets_the_tip_target():
    kps, rec = _stream("fingerpose_gestures.dgrec")
    assert quality_figures(kps, rec.header.rate_hz)["tip_vector_err_mm_median"] <= TIP_TARGET_MM


@pytest.mark.xfail(strict=True, reason="not met: while the hand is 20-40 mm from a pinch the robot pinch is "
                   "13-17 mm closer than the scaled human's (thumb-ring 19 vs 32 mm) on real_hand_video")
def test_pinches_are_not_closed_ahead_of_the_hand():
    kps, rec = _stream("real_hand_video.dgrec")
    closing = quality_figures(kps, rec.header.rate_hz)["pinch_closing"]
    for name, c in closing.items():
        assert c is not None, name
        assert c["robot_minus_human_mm_median"] >= -CLOSING_TOLERANCE_MM, (name, c)


def test_pinch_closing_figure_counts_the_band_frames():
    """The band is on the human distance: a synthetic pinch stream has frames in it and reports their figures."""
    kps, rec = _stream("pinch_regrasp.dgrec")
    closing = quality_figures(kps[:600], rec.header.rate_hz)["pinch_closing"]
    d = np.linalg.norm(kps[:600, 8] - kps[:600, 4], axis=1)
    n = int(((d >= PINCH_BAND_M[0]) & (d <= PINCH_BAND_M[1])).sum())
    assert n > 0 and closing["index_tip"]["n_frames"] == pytest.approx(n, abs=1)
    assert Path(LEAP_SOURCE).is_file()
