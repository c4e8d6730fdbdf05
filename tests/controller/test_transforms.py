"""The geometry module (controller/world/transforms.py), tested once: conventions, round trips, known rotations."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from controller.world.transforms import (
    axis_angle_to_quat,
    matrix_to_quat,
    quat_angle,
    quat_conjugate,
    quat_multiply,
    quat_slerp,
    quat_to_matrix,
    quat_to_rotvec,
    rotation_exp,
    rotation_log,
    rpy_to_matrix,
)


def _unit_quats(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _mujoco_matrix(q: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


def test_quaternions_are_wxyz_like_mujoco() -> None:
    # A quarter turn about z: w = cos 45°, z = sin 45°; x goes to y.
    q = axis_angle_to_quat([0, 0, 1], math.pi / 2)
    np.testing.assert_allclose(q, [math.sqrt(0.5), 0, 0, math.sqrt(0.5)], atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    for q in _unit_quats(50):
        np.testing.assert_allclose(quat_to_matrix(q), _mujoco_matrix(q), atol=1e-14)
    # Normalises first: a scaled quaternion is the same rotation.
    np.testing.assert_allclose(quat_to_matrix(3.0 * q), quat_to_matrix(q), atol=1e-14)


def test_known_rotations() -> None:
    np.testing.assert_allclose(quat_to_matrix([1, 0, 0, 0]), np.eye(3))
    half_x = quat_to_matrix([0, 1, 0, 0])
    np.testing.assert_allclose(half_x, np.diag([1.0, -1.0, -1.0]), atol=1e-15)
    np.testing.assert_allclose(matrix_to_quat(np.diag([1.0, -1.0, -1.0])), [0, 1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(matrix_to_quat(np.diag([-1.0, 1.0, -1.0])), [0, 0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(matrix_to_quat(np.diag([-1.0, -1.0, 1.0])), [0, 0, 0, 1], atol=1e-15)
    # URDF rpy: yaw 90° alone is the quarter turn about z.
    np.testing.assert_allclose(rpy_to_matrix(0, 0, math.pi / 2), quat_to_matrix(axis_angle_to_quat([0, 0, 1], math.pi / 2)),
                               atol=1e-15)


def test_matrix_quat_round_trip_with_w_nonnegative() -> None:
    # Random rotations plus the branches' edge cases: near identity and near half turns about each axis.
    qs = list(_unit_quats(300))
    qs += [axis_angle_to_quat(np.eye(3)[i], a) for i in range(3) for a in (1e-9, math.pi - 1e-9, math.pi)]
    for q in qs:
        got = matrix_to_quat(quat_to_matrix(q))
        assert got[0] >= 0
        assert abs(abs(float(got @ q)) - 1.0) < 1e-12  # q and -q are one rotation
        np.testing.assert_allclose(quat_to_matrix(got), quat_to_matrix(q), atol=1e-12)


def test_matrix_to_quat_batch_matches_one_by_one() -> None:
    qs = np.concatenate([_unit_quats(200, seed=1), [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0]]])
    mats = np.stack([_mujoco_matrix(q) for q in qs])
    batch = matrix_to_quat(mats)
    assert batch.shape == (len(qs), 4)
    np.testing.assert_allclose(batch, [matrix_to_quat(m) for m in mats], atol=1e-15)
    assert np.all(batch[:, 0] >= 0)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", batch, qs)), 1.0, atol=1e-12)
    assert matrix_to_quat(mats.reshape(4, -1, 3, 3)).shape == (4, len(qs) // 4, 4)


def test_multiply_conjugate_compose_like_matrices() -> None:
    a, b = _unit_quats(2, seed=2)
    np.testing.assert_allclose(quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-14)
    np.testing.assert_allclose(quat_multiply(a, quat_conjugate(a)), [1, 0, 0, 0], atol=1e-15)
    out = np.empty(4)
    mujoco.mju_mulQuat(out, a, b)
    np.testing.assert_allclose(quat_multiply(a, b), out, atol=1e-15)


def test_slerp_endpoints_midpoint_and_short_arc() -> None:
    q0 = np.array([1.0, 0, 0, 0])
    q1 = axis_angle_to_quat([0, 0, 1], 1.0)
    np.testing.assert_allclose(quat_slerp(q0, q1, 0.0), q0, atol=1e-15)
    np.testing.assert_allclose(quat_slerp(q0, q1, 1.0), q1, atol=1e-15)
    np.testing.assert_allclose(quat_slerp(q0, q1, 0.5), axis_angle_to_quat([0, 0, 1], 0.5), atol=1e-15)
    np.testing.assert_allclose(quat_slerp(q0, q1, 0.25), axis_angle_to_quat([0, 0, 1], 0.25), atol=1e-15)
    # -q1 is the same rotation: the midpoint still goes the short way.
    np.testing.assert_allclose(quat_slerp(q0, -q1, 0.5), axis_angle_to_quat([0, 0, 1], 0.5), atol=1e-15)
    # Nearly equal quaternions take the normalised-lerp branch and stay unit.
    near = axis_angle_to_quat([1, 0, 0], 1e-4)
    assert abs(np.linalg.norm(quat_slerp(q0, near, 0.3)) - 1.0) < 1e-15
    assert quat_angle(quat_slerp(q0, near, 0.3), q0) == pytest.approx(0.3e-4, rel=1e-6)


def test_angle_scalar_and_batch() -> None:
    q0 = np.array([1.0, 0, 0, 0])
    q1 = axis_angle_to_quat([1, 1, 0], 0.7)
    assert isinstance(quat_angle(q0, q1), float)
    assert quat_angle(q0, q1) == pytest.approx(0.7, abs=1e-12)
    assert quat_angle(q0, -q1) == pytest.approx(0.7, abs=1e-12)  # the sign of a quaternion is no rotation
    assert quat_angle(q1, q1) < 1e-7  # acos near 1: |q·q| is 1 to an ulp, which is 3e-8 rad
    qs = _unit_quats(20, seed=3)
    batch = quat_angle(qs, q1)
    assert batch.shape == (20,)
    # One formula: the scalar path is a row of the batch to the last bit, small angles included.
    near = qs + 1e-4 * _unit_quats(20, seed=4)
    near /= np.linalg.norm(near, axis=1, keepdims=True)
    np.testing.assert_array_equal(batch, [quat_angle(q, q1) for q in qs])
    np.testing.assert_array_equal(quat_angle(qs, near), [quat_angle(a, b) for a, b in zip(qs, near)])
    assert quat_angle(qs.reshape(4, 5, 4), qs.reshape(4, 5, 4)).shape == (4, 5)
    assert np.all((0 <= batch) & (batch <= math.pi))


def test_rotation_vector_log_exp() -> None:
    v = np.array([0.3, -1.1, 0.4])
    q = axis_angle_to_quat(v, float(np.linalg.norm(v)))
    np.testing.assert_allclose(quat_to_rotvec(q), v, atol=1e-14)
    np.testing.assert_allclose(quat_to_rotvec(-q), v, atol=1e-14)  # short way round
    np.testing.assert_allclose(rotation_exp(v), quat_to_matrix(q), atol=1e-14)
    np.testing.assert_allclose(rotation_log(rotation_exp(v)), v, atol=1e-14)
    np.testing.assert_allclose(rotation_exp(np.zeros(3)), np.eye(3))
    np.testing.assert_allclose(rotation_log(np.eye(3)), np.zeros(3))
    tiny = axis_angle_to_quat([0, 1, 0], 1e-13)
    np.testing.assert_allclose(quat_to_rotvec(tiny), [0, 1e-13, 0], rtol=1e-9, atol=0)
    # A turn past π comes back as the short one the other way.
    long = rotation_exp(np.array([0.0, 0.0, 1.5 * math.pi]))
    np.testing.assert_allclose(rotation_log(long), [0, 0, -0.5 * math.pi], atol=1e-12)
