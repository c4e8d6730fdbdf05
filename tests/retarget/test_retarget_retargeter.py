"""The Retargeter: recovering scaled robot poses, limits, warm starts, bad input, pinches, the low-pass filter and,
given frame times, its time constant and the commanded joint speed cap."""

import numpy as np
import pytest

from controller.world import HAND_Q_LOWER, HAND_Q_UPPER, HAND_QD_MAX, HandKinematics
from retarget import RetargetConfig, Retargeter
from retarget.filter import LowPassFilter, alpha_for_interval
from retarget.retargeter import MAX_FRAME_INTERVAL_S
from teleop_app.glove.synthetic import GloveScript, SyntheticGloveConfig, SyntheticSource

# MANO indices standing for the robot keypoints (KEYPOINT_NAMES order: index, middle, ring, thumb mids; tips).
HUMAN_MID = ((6, 7), (10, 11), (14, 15), (2, 3))
HUMAN_TIP = (8, 12, 16, 4)


@pytest.fixture(scope="module")
def config():
    return RetargetConfig.load("allegro_right")


def human_from_robot(robot_kp: np.ndarray, config: RetargetConfig) -> np.ndarray:
    """A human hand that is exactly the robot's keypoints, unscaled and moved to the human wrist."""
    kp = np.zeros((21, 3))
    rel = (robot_kp - np.asarray(config.robot_wrist_m)) / config.scale
    for i, (a, b) in enumerate(HUMAN_MID):
        kp[a] = kp[b] = rel[i]
    for i, t in enumerate(HUMAN_TIP):
        kp[t] = rel[4 + i]
    return kp


def test_scaled_copy_of_a_robot_pose_is_recovered(config):
    cfg = config.replace(lowpass_alpha=1.0, solver={"max_iterations": 60, "rtol": 1e-9, "tol_rad": 1e-7})
    rt = Retargeter(cfg)
    fk = HandKinematics()
    rng = np.random.default_rng(0)
    done = 0
    while done < 10:
        q = rng.uniform(HAND_Q_LOWER + 0.1, HAND_Q_UPPER - 0.1)
        kp_robot = fk.keypoints(q)
        # Away from pinches, where the loss asks for the scaled human vectors exactly.
        if np.linalg.norm(kp_robot[4:7] - kp_robot[7], axis=1).min() < cfg.pinch.far_m * cfg.scale:
            continue
        rt.reset(np.clip(q + rng.normal(0, 0.3, 16), HAND_Q_LOWER, HAND_Q_UPPER))
        res = rt.retarget(human_from_robot(kp_robot, cfg))
        assert res.tip_error_m.max() < 3e-3, res.tip_error_m
        np.testing.assert_allclose(res.robot_keypoints[4:], kp_robot[4:], atol=3e-3)
        done += 1


def test_output_within_limits_for_wild_input(config):
    rt = Retargeter(config)
    rng = np.random.default_rng(1)
    for _ in range(50):
        res = rt.retarget(rng.normal(0.0, 0.2, (21, 3)))
        assert np.all(res.q >= HAND_Q_LOWER - 1e-12) and np.all(res.q <= HAND_Q_UPPER + 1e-12)
        assert np.all(res.q_solved >= HAND_Q_LOWER - 1e-12) and np.all(res.q_solved <= HAND_Q_UPPER + 1e-12)
        assert res.q.shape == (16,) and res.robot_keypoints.shape == (8, 3) and res.tip_error_m.shape == (4,)


def _stream(gestures, duration_s, rate_hz=60.0, seed=0):
    src = SyntheticSource(GloveScript(gestures, blend_s=1.5), SyntheticGloveConfig(seed=seed, rate_hz=rate_hz))
    return [f.keypoints.astype(np.float64) for _, f in src.frames(duration_s)]


def test_warm_start_needs_few_iterations_on_a_slow_stream(config):
    rt = Retargeter(config)
    frames = _stream((("open", 1.0), ("power_grasp", 2.0), ("open", 2.0)), 5.0)
    its = np.array([rt.retarget(k).iterations for k in frames])
    assert its[0] >= its[5:].mean()  # the cold start is the hardest frame
    assert np.median(its[5:]) <= 2 and its[5:].mean() <= 3.0


def test_bad_input_raises_and_keeps_the_last_solution(config):
    rt = Retargeter(config)
    frames = _stream((("open", 1.0),), 0.2)
    good = [rt.retarget(k) for k in frames]
    q_before = rt.last_result.q.copy()
    bad = frames[-1].copy()
    bad[5, 1] = np.nan
    for x in (bad, np.zeros((20, 3)), np.zeros(63), frames[-1][None]):
        with pytest.raises(ValueError):
            rt.retarget(x)
    assert rt.last_result is good[-1]
    np.testing.assert_array_equal(rt.last_result.q, q_before)
    # The state did not move: the next good frame gives what it would have given without the bad ones.
    twin = Retargeter(config)
    for k in frames:
        twin.retarget(k)
    np.testing.assert_allclose(rt.retarget(frames[-1]).q, twin.retarget(frames[-1]).q, atol=1e-12)


def test_precision_pinch_closes_the_robot_pinch(config):
    rt = Retargeter(config)
    frames = _stream((("open", 0.5), ("precision_pinch", 1.5)), 2.0)
    for k in frames:
        res = rt.retarget(k)
    assert np.linalg.norm(frames[-1][4] - frames[-1][8]) < 0.02  # the human does pinch
    thumb_index = np.linalg.norm(res.robot_keypoints[7] - res.robot_keypoints[4])
    assert thumb_index < 0.02, thumb_index


def test_reset_restarts_the_stream(config):
    rt = Retargeter(config)
    frames = _stream((("power_grasp", 1.0),), 0.5)
    for k in frames:
        rt.retarget(k)
    q0 = np.clip(np.full(16, 0.2), HAND_Q_LOWER, HAND_Q_UPPER)
    rt.reset(q0)
    assert rt.last_result is None
    with pytest.raises(ValueError):
        rt.reset(np.zeros(3))


def test_lowpass_filter_step_response():
    f = LowPassFilter(0.25)
    assert np.allclose(f(np.zeros(3)), 0.0)  # the first input passes unchanged
    ys = [f(np.ones(3))[0] for _ in range(5)]
    np.testing.assert_allclose(ys, 1.0 - 0.75 ** np.arange(1, 6))
    f.reset()
    np.testing.assert_allclose(f(np.full(3, 7.0)), 7.0)
    passthrough = LowPassFilter(1.0)
    passthrough(np.zeros(2))
    np.testing.assert_allclose(passthrough(np.array([3.0, -1.0])), [3.0, -1.0])
    with pytest.raises(ValueError):
        LowPassFilter(0.0)


def test_retargeter_applies_the_filter(config):
    frames = _stream((("open", 0.3), ("power_grasp", 0.7)), 1.0)
    raw = Retargeter(config.replace(lowpass_alpha=1.0))
    smooth = Retargeter(config.replace(lowpass_alpha=0.3))
    for k in frames:
        a, b = raw.retarget(k), smooth.retarget(k)
        np.testing.assert_allclose(a.q, a.q_solved)
    # Filtered command lags the solution while the hand closes.
    assert np.abs(b.q - b.q_solved).max() > 1e-3
    assert np.all(b.q >= HAND_Q_LOWER) and np.all(b.q <= HAND_Q_UPPER)


def test_lowpass_alpha_keeps_its_time_constant_and_the_step_cap():
    assert alpha_for_interval(0.5, 1 / 60, 1 / 60) == pytest.approx(0.5)
    assert alpha_for_interval(0.5, 1 / 30, 1 / 60) == pytest.approx(0.75)  # two 60 Hz frames of decay in one
    assert alpha_for_interval(1.0, 1 / 30, 1 / 60) == 1.0
    f = LowPassFilter(0.5)
    f(np.zeros(2))
    np.testing.assert_allclose(f(np.array([1.0, -0.1]), alpha=0.75, max_step=0.2), [0.2, -0.075])
    np.testing.assert_allclose(f.state, [0.2, -0.075])  # the capped value is the state, not a hidden lag


def test_frame_times_rescale_the_filter_to_the_frame_interval(config):
    """At 30 Hz a frame decays the command as far as two 60 Hz frames: α = 0.75 for the configured 0.5."""
    rt = Retargeter(config.replace(max_joint_speed_rad_s=None))
    frames = _stream((("open", 0.2), ("power_grasp", 0.3)), 0.5, rate_hz=30.0)
    prev = rt.retarget(frames[0], t_s=0.0)
    moved = 0.0
    for i, k in enumerate(frames[1:], start=1):
        res = rt.retarget(k, t_s=i / 30.0)
        np.testing.assert_allclose(res.q, prev.q + 0.75 * (res.q_solved - prev.q), atol=1e-12)
        moved = max(moved, np.abs(res.q_solved - prev.q).max())
        prev = res
    assert moved > 0.05  # the hand did close: the filter had something to do
    untimed = Retargeter(config.replace(max_joint_speed_rad_s=None))
    a = untimed.retarget(frames[0])
    b = untimed.retarget(frames[1])  # no times: one reference frame each, α as configured
    np.testing.assert_allclose(b.q, a.q + 0.5 * (b.q_solved - a.q), atol=1e-12)


def test_frame_times_cap_the_commanded_joint_speed_at_the_rated_speed(config):
    assert config.max_joint_speed_rad_s == pytest.approx(HAND_QD_MAX.max())  # the bundled hand's rated speed
    # The hand snaps shut between two frames (open, then a held fist): far faster than the robot may follow.
    frames = _stream((("open", 1.0),), 0.2, rate_hz=30.0) + _stream((("power_grasp", 1.0),), 0.4, rate_hz=30.0)
    timed, untimed = Retargeter(config), Retargeter(config)
    q_t = np.array([timed.retarget(k, t_s=i / 30.0).q for i, k in enumerate(frames)])
    q_u = np.array([untimed.retarget(k).q for k in frames])
    speed = np.abs(np.diff(q_t, axis=0)) * 30.0
    assert speed.max() <= config.max_joint_speed_rad_s + 1e-9
    assert (np.abs(np.diff(q_u, axis=0)) * 30.0).max() > config.max_joint_speed_rad_s  # the fast close needs the cap
    assert np.all(q_t >= HAND_Q_LOWER) and np.all(q_t <= HAND_Q_UPPER)
    # The capped command still arrives where the solution is once the hand holds still.
    hold = [timed.retarget(frames[-1], t_s=(len(frames) + i) / 30.0) for i in range(30)]
    np.testing.assert_allclose(hold[-1].q, hold[-1].q_solved, atol=1e-3)


def test_a_gap_in_frame_times_counts_as_the_longest_interval_and_time_going_back_as_unknown(config):
    frames = _stream((("open", 1.0),), 0.1) + _stream((("power_grasp", 1.0),), 0.1)
    rt = Retargeter(config)
    a = rt.retarget(frames[0], t_s=10.0)
    b = rt.retarget(frames[-1], t_s=15.0)  # 5 s later: capped as one MAX_FRAME_INTERVAL_S step
    assert np.abs(b.q - a.q).max() <= config.max_joint_speed_rad_s * MAX_FRAME_INTERVAL_S + 1e-9
    assert np.abs(b.q_solved - a.q).max() > config.max_joint_speed_rad_s * MAX_FRAME_INTERVAL_S  # it did bind
    c = rt.retarget(frames[0], t_s=1.0)  # a restarted clock: the plain per-frame filter, not a cap
    np.testing.assert_allclose(c.q, b.q + 0.5 * (c.q_solved - b.q), atol=1e-12)
    with pytest.raises(ValueError):
        rt.retarget(frames[0], t_s=float("nan"))
    rt.reset()
    first = rt.retarget(frames[-1], t_s=16.0)  # after reset the first frame passes unfiltered, uncapped
    np.testing.assert_allclose(first.q, first.q_solved)
