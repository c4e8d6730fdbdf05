"""Wrist calibration and differential IK of the Panda driving the Allegro hand base (kinematic and with the World)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from controller.world import ARM_HOME_Q, ARM_Q_LOWER, ARM_Q_UPPER, World, WorldConfig
from controller.world.transforms import matrix_to_quat, quat_to_matrix, rotation_exp, rotation_log
from retarget.arm_model import PANDA_VELOCITY_LIMIT_RAD_S, ArmModel
from retarget.wrist_ik import (
    DifferentialIK,
    WristCalibration,
    WristCalibrationConfig,
    WristIKConfig,
)
from teleop_app.benchmarks.wrist_ik import Config as BenchConfig
from teleop_app.benchmarks.wrist_ik import figure_eight
from teleop_app.benchmarks.wrist_ik import run as run_bench

DT_S = 0.01  # 100 Hz


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.panda_allegro()


@pytest.fixture
def ik(arm: ArmModel) -> DifferentialIK:
    return DifferentialIK(arm)


def _rot_err(qa: np.ndarray, qb: np.ndarray) -> float:
    return float(np.linalg.norm(rotation_log(quat_to_matrix(qa) @ quat_to_matrix(qb).T)))


def _assert_call_limits(q_prev: np.ndarray, q: np.ndarray, dt_s: float) -> None:
    assert np.all(np.isfinite(q))
    assert np.all(q >= ARM_Q_LOWER) and np.all(q <= ARM_Q_UPPER)
    assert np.all(np.abs(q - q_prev) <= PANDA_VELOCITY_LIMIT_RAD_S * dt_s + 1e-12)


def test_arm_model_matches_world_and_facts(arm: ArmModel) -> None:
    world = World(WorldConfig(with_arm=True, object_name=None))
    pos, quat = arm.fk_quat(ARM_HOME_Q)
    wpos, wquat = world.hand_base_pose()
    assert np.allclose(pos, wpos, atol=1e-9) and _rot_err(quat, wquat) < 1e-9
    assert np.allclose(pos, [0.5545, 0.0, 0.5195], atol=1e-6)  # docs/world.md
    assert np.allclose(arm.q_lower, ARM_Q_LOWER) and np.allclose(arm.q_upper, ARM_Q_UPPER)
    # The Jacobian against finite differences of FK (position rows and world-frame ω rows).
    q = ARM_HOME_Q + np.array([0.2, -0.3, 0.1, 0.2, -0.4, 0.3, 0.5])
    p0, r0, jac = arm.fk_jacobian(q)
    eps = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = eps
        p1, r1 = arm.fk(q + dq)
        assert np.allclose((p1 - p0) / eps, jac[:3, i], atol=1e-5)
        assert np.allclose(rotation_log(r1 @ r0.T) / eps, jac[3:, i], atol=1e-5)


def test_converges_to_reachable_targets_from_home(ik: DifferentialIK) -> None:
    rng = np.random.default_rng(1)
    for _ in range(10):
        q_goal = np.clip(ARM_HOME_Q + rng.uniform(-0.6, 0.6, 7), ARM_Q_LOWER + 0.05, ARM_Q_UPPER - 0.05)
        tgt_pos, tgt_quat = ik.fk(q_goal)
        ik.reset()
        q = ARM_HOME_Q.copy()
        for _call in range(100):  # measured: ≤ 31 calls for 30 such targets
            res = ik.solve(tgt_pos, tgt_quat, q, DT_S)
            _assert_call_limits(q, res.q, DT_S)
            q = res.q
            if res.pos_err_m <= 1e-3 and res.rot_err_rad <= np.radians(1.0):
                break
        assert res.pos_err_m <= 1e-3 and res.rot_err_rad <= np.radians(1.0)
        assert res.reachable and 1 <= res.iterations <= ik.cfg.max_iterations
        # The reported errors are the true errors at the returned q.
        pos, quat = ik.fk(res.q)
        assert abs(np.linalg.norm(pos - tgt_pos) - res.pos_err_m) < 1e-9
        assert abs(_rot_err(quat, tgt_quat) - res.rot_err_rad) < 1e-6


def test_tracks_slow_figure_eight_in_closed_loop_with_world(ik: DifferentialIK) -> None:
    world = World(WorldConfig(with_arm=True, object_name=None))
    cal = WristCalibration()
    op0 = np.array([0.1, 0.2, 1.0])
    cal.calibrate(op0, [1.0, 0.0, 0.0, 0.0], *world.hand_base_pose())
    q = world.arm_q
    errs = []
    for k in range(600):  # 6 s at 100 Hz; peak speed 2.4 cm/s
        t = k * DT_S
        op_quat = matrix_to_quat(rotation_exp(np.array([0.0, 0.0, 0.1 * np.sin(2 * np.pi * t / 8.0)])))
        tgt_pos, tgt_quat = cal.target(op0 + figure_eight(t, (0.03, 0.02), 8.0), op_quat)
        res = ik.solve(tgt_pos, tgt_quat, q, DT_S)  # streaming: start from the last command
        assert res.reachable and res.pos_err_m < 1e-3
        q = res.q
        world.set_arm_target(q)
        world.step(DT_S)
        errs.append(np.linalg.norm(world.hand_base_pose()[0] - tgt_pos))
    # What remains is the servos' lag (≈ v · kd/kp = v · 0.1 s); measured max 3.7 mm.
    assert max(errs) < 5e-3
    for _ in range(50):
        world.step(DT_S)
    assert np.linalg.norm(world.hand_base_pose()[0] - ik.fk(q)[0]) < 1e-3


def test_respects_position_and_velocity_limits_every_call(ik: DifferentialIK) -> None:
    rng = np.random.default_rng(2)
    home_pos, home_quat = ik.fk(ARM_HOME_Q)
    q = ARM_HOME_Q.copy()
    margin = ik.cfg.limit_margin_rad
    near_limit_calls = 0
    for k in range(400):
        if k % 40 == 0:  # jump to a new, often far or unreachable, target
            tgt_pos = home_pos + rng.uniform(-0.8, 0.8, 3)
            tgt_quat = matrix_to_quat(rotation_exp(rng.uniform(-2.0, 2.0, 3)) @ quat_to_matrix(home_quat))
        dt = 0.5 if k % 97 == 0 else DT_S  # a late tick: the step is still capped by max_step_rad
        res = ik.solve(tgt_pos, tgt_quat, q, dt)
        _assert_call_limits(q, res.q, dt)
        assert np.all(np.abs(res.q - q) <= ik.cfg.max_step_rad + 1e-12)
        assert np.all(res.q >= ARM_Q_LOWER + margin - 1e-9) and np.all(res.q <= ARM_Q_UPPER - margin + 1e-9)
        near_limit_calls += bool(np.any(np.minimum(res.q - ARM_Q_LOWER, ARM_Q_UPPER - res.q) < 0.2))
        q = res.q
    assert near_limit_calls > 20  # the loop did drive joints into their slow-down zones


def test_joint_stops_at_margin_and_slows_down_near_its_limit(arm: ArmModel) -> None:
    # The posture bias pulls joint 1 to its upper limit while the task holds the hand still (joint 3 takes over,
    # axes 1 and 3 are parallel when joint 2 is at 0): joint 1 must slow down and stop at the margin.
    home = ARM_HOME_Q.copy()
    home[0], home[2] = ARM_Q_UPPER[0], -1.0  # the bias optimum (j1 + j3 fixed by the task) lies past the limit
    biased = ArmModel(arm.model, arm.joint_names, arm.ee_name, "body", home, PANDA_VELOCITY_LIMIT_RAD_S)
    ik = DifferentialIK(biased, WristIKConfig(nullspace_gain_per_s=5.0))
    c = ik.cfg
    q = ARM_HOME_Q.copy()
    q[0] = ARM_Q_UPPER[0] - 0.4
    tgt_pos, tgt_quat = ik.fk(q)
    for _ in range(300):
        res = ik.solve(tgt_pos, tgt_quat, q, DT_S)
        _assert_call_limits(q, res.q, DT_S)
        room = ARM_Q_UPPER[0] - c.limit_margin_rad - q[0]
        frac = np.clip(room / c.limit_slowdown_rad, c.limit_slowdown_min_frac, 1.0)
        assert res.q[0] - q[0] <= min(PANDA_VELOCITY_LIMIT_RAD_S[0] * DT_S * frac, room) + 1e-12
        assert res.pos_err_m < 1e-3 and res.rot_err_rad < np.radians(1.0)
        q = res.q
    assert ARM_Q_UPPER[0] - c.limit_margin_rad - 1e-3 < q[0] <= ARM_Q_UPPER[0] - c.limit_margin_rad + 1e-12


def test_unreachable_target_gives_closest_pose_and_warns(ik: DifferentialIK, caplog) -> None:
    home_pos, home_quat = ik.fk(ARM_HOME_Q)
    tgt_pos = home_pos + np.array([2.0, 0.3, 0.0])  # 2 m beyond home
    q = ARM_HOME_Q.copy()
    flags = []
    with caplog.at_level(logging.WARNING, logger="retarget.wrist_ik"):
        for _ in range(500):
            res = ik.solve(tgt_pos, home_quat, q, DT_S)
            _assert_call_limits(q, res.q, DT_S)
            flags.append(res.reachable)
            q = res.q
    assert all(flags[:30])  # still moving toward it at the velocity limit: not flagged yet (measured: call 59)
    assert not res.reachable and np.isfinite(res.pos_err_m) and np.isfinite(res.rot_err_rad)
    warnings = [r for r in caplog.records if "unreachable" in r.getMessage()]
    assert 1 <= len(warnings) <= 2  # rate-limited: 5 s of calls, one warning per 2 s at most
    # Closest pose: no random in-limit configuration has a lower weighted pose error, and it is near the
    # position-only optimum (the orientation term keeps the hand from tilting toward the target).
    w = ik.cfg.orientation_weight
    cost = np.hypot(res.pos_err_m, w * res.rot_err_rad)
    rng = np.random.default_rng(3)
    best_cost, best_pos = np.inf, np.inf
    for q_rand in rng.uniform(ARM_Q_LOWER, ARM_Q_UPPER, size=(3000, 7)):
        pos, quat = ik.fk(q_rand)
        err = np.linalg.norm(pos - tgt_pos)
        best_pos = min(best_pos, err)
        best_cost = min(best_cost, np.hypot(err, w * _rot_err(quat, home_quat)))
    assert cost <= best_cost
    assert res.pos_err_m < best_pos + 0.05
    assert res.pos_err_m < np.linalg.norm(tgt_pos - home_pos) - 0.25  # it did stretch toward the target
    # Coming back into reach clears the flag.
    for _ in range(300):
        res = ik.solve(home_pos, home_quat, q, DT_S)
        q = res.q
    assert res.reachable and res.pos_err_m < 1e-3


def test_singular_configuration_gives_finite_outputs(ik: DifferentialIK) -> None:
    q_straight = np.zeros(7)
    q_straight[3] = ARM_Q_UPPER[3]  # elbow as straight as the limits allow
    q_straight[5] = 0.0  # wrist straight: joints 5 and 7 (and 1 and 3) nearly aligned
    pos, quat = ik.fk(q_straight)
    for tgt_pos in (pos + [0.0, 0.0, 0.3], pos + [0.05, 0.05, 0.0], pos):  # along the singular direction, off it
        q = q_straight.copy()
        for _ in range(100):
            res = ik.solve(tgt_pos, quat, q, DT_S)
            _assert_call_limits(q, res.q, DT_S)
            assert np.isfinite(res.pos_err_m) and np.isfinite(res.rot_err_rad)
            assert np.isfinite(res.sigma_min) and res.damping > ik.cfg.damping_min * 0.999
            q = res.q
    res = ik.solve(pos, quat, q_straight, DT_S)
    assert res.sigma_min < ik.cfg.singular_threshold and res.damping > 10 * ik.cfg.damping_min


def test_bad_input_raises_and_keeps_last_solution(ik: DifferentialIK) -> None:
    pos, quat = ik.fk(ARM_HOME_Q)
    good = ik.solve(pos + [0.02, 0.0, 0.0], quat, ARM_HOME_Q, DT_S)
    bad_calls = [
        ([np.nan, 0.0, 0.5], quat, ARM_HOME_Q, DT_S),
        (pos, [np.inf, 0.0, 0.0, 0.0], ARM_HOME_Q, DT_S),
        (pos, [0.0, 0.0, 0.0, 0.0], ARM_HOME_Q, DT_S),
        (pos, quat, np.full(7, np.nan), DT_S),
        (pos, quat, ARM_HOME_Q[:6], DT_S),
        (pos, quat, ARM_HOME_Q, float("nan")),
        (pos, quat, ARM_HOME_Q, 0.0),
    ]
    for args in bad_calls:
        with pytest.raises(ValueError):
            ik.solve(*args)
        assert ik.last_result is good
    assert np.all(np.isfinite(good.q))


def test_calibration_maps_relative_motion() -> None:
    op_pos, op_quat = np.array([0.3, -0.1, 1.2]), matrix_to_quat(rotation_exp(np.array([0.2, -0.5, 1.0])))
    rb_pos, rb_quat = np.array([0.5545, 0.0, 0.5195]), np.array([0.0, 1.0, 0.0, 0.0])
    for scale in (1.0, 1.5):
        cal = WristCalibration(WristCalibrationConfig(position_scale=scale))
        with pytest.raises(RuntimeError):
            cal.target(op_pos, op_quat)
        cal.calibrate(op_pos, op_quat, rb_pos, rb_quat)
        pos, quat = cal.target(op_pos, op_quat)  # no operator motion -> no robot motion
        assert np.allclose(pos, rb_pos, atol=1e-12) and _rot_err(quat, rb_quat) < 1e-9
        pos, quat = cal.target(op_pos + [0.0, 0.05, 0.0], op_quat)  # 5 cm move -> 5 cm × scale
        assert np.allclose(pos - rb_pos, [0.0, 0.05 * scale, 0.0], atol=1e-12)
        assert _rot_err(quat, rb_quat) < 1e-9
    # World frame: a 30° turn of the wrist about world z turns the hand 30° about world z.
    cal = WristCalibration()
    cal.calibrate(op_pos, op_quat, rb_pos, rb_quat)
    turn = rotation_exp(np.array([0.0, 0.0, np.radians(30)]))
    _, quat = cal.target(op_pos, matrix_to_quat(turn @ quat_to_matrix(op_quat)))
    assert _rot_err(quat, matrix_to_quat(turn @ quat_to_matrix(rb_quat))) < 1e-9
    # Hand frame: the same turn taken in the wrist's own frame is applied in the hand base's own frame.
    cal = WristCalibration(WristCalibrationConfig(rotation_frame="hand", rotation_scale=0.5))
    cal.calibrate(op_pos, op_quat, rb_pos, rb_quat)
    _, quat = cal.target(op_pos, matrix_to_quat(quat_to_matrix(op_quat) @ turn))
    half = rotation_exp(np.array([0.0, 0.0, np.radians(15)]))
    assert _rot_err(quat, matrix_to_quat(quat_to_matrix(rb_quat) @ half)) < 1e-9
    # Tracker-to-robot alignment (tracker x = robot y) and the workspace box clamp.
    align = matrix_to_quat(rotation_exp(np.array([0.0, 0.0, np.pi / 2])))
    lo, hi = (0.3, -0.5, 0.3), (0.8, 0.03, 0.9)
    cal = WristCalibration(WristCalibrationConfig(operator_to_robot_quat=tuple(align), workspace_min_m=lo,
                                                  workspace_max_m=hi))
    cal.calibrate(op_pos, op_quat, rb_pos, rb_quat)
    pos, _ = cal.target(op_pos + [0.02, 0.0, 0.0], op_quat)
    assert np.allclose(pos - rb_pos, [0.0, 0.02, 0.0], atol=1e-12)
    pos, _ = cal.target(op_pos + [0.5, 0.0, -1.0], op_quat)
    assert np.allclose(pos, [rb_pos[0], 0.03, 0.3], atol=1e-12)
    with pytest.raises(ValueError):
        cal.target([np.nan, 0.0, 0.0], op_quat)


def test_calibration_target_quat_is_unit_with_w_nonnegative() -> None:
    # The target quaternion comes from MuJoCo's mat2Quat: the same rotation and sign convention as matrix_to_quat.
    rng = np.random.default_rng(5)
    op_pos, op_quat = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    cal = WristCalibration()
    cal.calibrate(op_pos, op_quat, np.array([0.5, 0.0, 0.5]), np.array([0.0, 1.0, 0.0, 0.0]))
    for _ in range(50):
        turn = rotation_exp(rng.uniform(-np.pi, np.pi, size=3))
        _, quat = cal.target(op_pos, matrix_to_quat(turn))
        assert quat[0] >= 0 and abs(np.linalg.norm(quat) - 1.0) < 1e-15
        np.testing.assert_allclose(quat, matrix_to_quat(turn @ quat_to_matrix([0.0, 1.0, 0.0, 0.0])), atol=1e-14)


def test_config_from_robot_agnostic_constructor(arm: ArmModel) -> None:
    # The same arm through the generic constructor (a site as end effector) and a custom IK config.
    generic = ArmModel(arm.model, arm.joint_names, "allegro/hand_base", "site", ARM_HOME_Q, PANDA_VELOCITY_LIMIT_RAD_S)
    assert np.allclose(generic.fk(ARM_HOME_Q)[0], arm.fk(ARM_HOME_Q)[0], atol=1e-12)
    ik = DifferentialIK(generic, WristIKConfig(max_iterations=1, velocity_limit_scale=0.5))
    pos, quat = ik.fk(ARM_HOME_Q)
    res = ik.solve(pos + [0.1, 0.0, 0.0], quat, ARM_HOME_Q, DT_S)
    assert res.iterations == 1
    assert np.all(np.abs(res.q - ARM_HOME_Q) <= 0.5 * PANDA_VELOCITY_LIMIT_RAD_S * DT_S + 1e-12)


def test_bench_runs_and_reports() -> None:
    out = run_bench(BenchConfig(n=300))
    for key in ("p50_ms", "p99_ms", "hz", "pos_err_mm_p99", "rot_err_deg_max", "reachable_frac"):
        assert np.isfinite(out[key])
    assert out["reachable_frac"] == 1.0 and out["pos_err_mm_max"] < 1.0
    assert out["p50_ms"] < 5.0  # loose on a shared machine; docs/wrist_ik.md has the measured figures
