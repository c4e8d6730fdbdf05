import numpy as np
import pytest

from controller.world.transforms import quat_to_matrix
from teleop_app.glove.base import GloveSource
from teleop_app.glove.gestures import GESTURES
from teleop_app.glove.synthetic import GloveScript, SyntheticGloveConfig, SyntheticSource
from teleop_app.glove.wrist_motions import PALM_DOWN, PALM_UP, WRIST_MOTIONS

SCRIPT = GloveScript((("open", 1.0), ("power_grasp", 1.0), ("finger_gaiting", 2.0), ("rolling", 2.0)), "turning")


def _run(cfg: SyntheticGloveConfig, seconds: float = 3.0, script: GloveScript = SCRIPT):
    return [f for _, f in SyntheticSource(script, cfg).frames(seconds)]


def test_same_seed_same_stream_other_seed_other_stream():
    cfg = SyntheticGloveConfig(seed=5, drop_prob=0.1, angle_noise_rad=0.01, bone_jitter=0.03)
    a, b = _run(cfg), _run(cfg)
    assert [f.seq for f in a] == [f.seq for f in b]
    for fa, fb in zip(a, b):
        assert np.array_equal(fa.keypoints, fb.keypoints) and np.array_equal(fa.wrist_quat, fb.wrist_quat)
    c = _run(SyntheticGloveConfig(seed=6, drop_prob=0.1, angle_noise_rad=0.01, bone_jitter=0.03))
    assert not np.allclose(a[10].keypoints, c[10].keypoints)


def test_polling_pattern_does_not_change_the_frames():
    cfg = SyntheticGloveConfig(seed=2, drop_prob=0.2, rate_hz=50.0)
    offline = {f.seq: f for _, f in SyntheticSource(SCRIPT, cfg).frames(2.0)}
    live = SyntheticSource(SCRIPT, cfg)
    assert isinstance(live, GloveSource)
    got = [f for t in np.arange(0, 2.0, 0.02) if (f := live.next_frame(100.0 + t)) is not None]
    assert got and all(np.allclose(f.keypoints, offline[f.seq].keypoints) for f in got)
    assert all(f.t_s == pytest.approx(100.0 + f.seq / 50.0) for f in got)


def test_blending_is_smooth():
    src = SyntheticSource(SCRIPT, SyntheticGloveConfig(pose_jitter_rad=0.0))
    t = np.arange(0.0, SCRIPT.duration_s, 0.005)
    q = np.array([src.joint_angles(x) for x in t])
    # At most ~8 rad/s of joint speed anywhere, including the gesture switches.
    assert np.abs(np.diff(q, axis=0)).max() / 0.005 < 8.0
    np.testing.assert_allclose(q[t.searchsorted(0.7)], GESTURES["open"](0.7), atol=1e-12)


def test_tremor_peaks_in_8_to_12_hz_with_about_1_mm_amplitude():
    script = GloveScript((("open", 10.0),), "palm_down")
    calm = SyntheticGloveConfig(rate_hz=100.0, tremor_amp_m=0.0)
    shaky = SyntheticGloveConfig(rate_hz=100.0, tremor_amp_m=0.001)
    a = np.array([f.wrist_pos for f in _run(calm, 10.0, script)], dtype=np.float64)
    b = np.array([f.wrist_pos for f in _run(shaky, 10.0, script)], dtype=np.float64)
    tremor = b - a  # same seed: motion and drift cancel
    amp = np.sqrt(2) * tremor.std(axis=0)
    assert np.all((amp > 0.0007) & (amp < 0.0013)), amp
    freqs = np.fft.rfftfreq(len(tremor), 1 / 100.0)
    power = (np.abs(np.fft.rfft(tremor - tremor.mean(0), axis=0)) ** 2).sum(1)
    assert 8.0 <= freqs[power.argmax()] <= 12.0
    assert power[(freqs >= 7.5) & (freqs <= 12.5)].sum() > 0.95 * power.sum()


def test_drop_rate_matches_probability_and_seq_counts_drops():
    src = SyntheticSource(SCRIPT, SyntheticGloveConfig(drop_prob=0.2))
    assert 0.18 < np.mean([src.dropped(k) for k in range(5000)]) < 0.22
    frames = _run(SyntheticGloveConfig(drop_prob=0.2), 2.0)
    assert len(frames) < 120
    seqs = np.array([f.seq for f in frames])
    assert np.all(np.diff(seqs) >= 1) and np.any(np.diff(seqs) > 1)


def test_latency_delays_delivery_not_capture_stamps():
    src = SyntheticSource(SCRIPT, SyntheticGloveConfig(latency_s=0.1, rate_hz=50.0))
    assert src.next_frame(10.0) is None  # anchors; nothing captured 100 ms ago yet
    assert src.next_frame(10.09) is None
    f = src.next_frame(10.1)
    assert f is not None and f.seq == 0 and f.t_s == pytest.approx(10.0)


def test_scale_mismatch_scales_the_hand():
    a = _run(SyntheticGloveConfig(pose_jitter_rad=0.0), 0.1)[0]
    b = _run(SyntheticGloveConfig(pose_jitter_rad=0.0, scale=1.2), 0.1)[0]
    assert np.linalg.norm(b.keypoints[12]) == pytest.approx(1.2 * np.linalg.norm(a.keypoints[12]), rel=0.02)


def test_wrist_motions_are_proper_rotations_and_palm_directions():
    for r in (PALM_DOWN, PALM_UP):
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
    assert PALM_DOWN[2, 0] == -1.0 and PALM_UP[2, 0] == 1.0  # palm normal (wrist x) down / up in the world
    origin = np.array([0.4, 0.0, 0.3])
    for name, motion in WRIST_MOTIONS.items():
        for t in (0.0, 1.3, 2.9):
            pos, rot = motion(t, origin)
            assert np.linalg.norm(pos - origin) < 0.2, name
            np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-9)
    f = _run(SyntheticGloveConfig(drift_rot_rad=0.0), 0.1, GloveScript((("open", 1.0),), "palm_up"))[0]
    assert quat_to_matrix(f.wrist_quat)[2, 0] > 0.99


def test_script_validation():
    with pytest.raises(ValueError, match="unknown gesture"):
        GloveScript((("wave", 1.0),))
    with pytest.raises(ValueError, match="wrist motion"):
        GloveScript((("open", 1.0),), "juggling")
