"""The project's one geometry module: rotations as matrices, unit quaternions (w, x, y, z: MuJoCo's order) and
rotation vectors, plus URDF rpy and the MJCF number format. numpy only, so every layer can import it."""

from __future__ import annotations

import math

import numpy as np


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF fixed-axis rpy: R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) or a stack (..., 3, 3) -> unit quaternion(s) (w, x, y, z) with w >= 0 (Shepperd).

    Args:
        rot: one rotation matrix, or any stack of them.
    Returns:
        (4,) for one matrix, (..., 4) for a stack; row for row the same numbers either way.
    """
    m = np.asarray(rot, dtype=float)
    if m.ndim > 2:
        return _matrix_to_quat_batch(m)
    # One matrix is the per-tick case (wrist IK, glove frames): plain scalar arithmetic, no masks.
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _matrix_to_quat_batch(m: np.ndarray) -> np.ndarray:
    """matrix_to_quat over a stack: the same four branches, chosen per matrix by the same tests, as masks."""
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    b0 = tr > 0
    b1 = ~b0 & (m[:, 0, 0] > m[:, 1, 1]) & (m[:, 0, 0] > m[:, 2, 2])
    b2 = ~b0 & ~b1 & (m[:, 1, 1] > m[:, 2, 2])
    b3 = ~(b0 | b1 | b2)
    q = np.empty((m.shape[0], 4))
    for rows, big, diag_sign in ((b0, 0, (1, 1, 1)), (b1, 1, (1, -1, -1)), (b2, 2, (-1, 1, -1)), (b3, 3, (-1, -1, 1))):
        r = m[rows]
        s = 2.0 * np.sqrt(1.0 + diag_sign[0] * r[:, 0, 0] + diag_sign[1] * r[:, 1, 1] + diag_sign[2] * r[:, 2, 2])
        # The four products 4·q_i·q_j read off the matrix; divided by s = 4·q_big they give every q_i.
        w4 = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
        xy, xz, yz = r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1]
        cols = {
            0: (0.25 * s, w4[0] / s, w4[1] / s, w4[2] / s),
            1: (w4[0] / s, 0.25 * s, xy / s, xz / s),
            2: (w4[1] / s, xy / s, 0.25 * s, yz / s),
            3: (w4[2] / s, xz / s, yz / s, 0.25 * s),
        }[big]
        q[rows] = np.stack(cols, axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(shape + (4,))


def quat_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) -> rotation matrix; normalises first, so any non-zero quaternion will do."""
    w, x, y, z = np.asarray(quat_wxyz, dtype=float) / np.linalg.norm(quat_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (w, x, y, z) quaternions (rotation b first, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def axis_angle_to_quat(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation of `angle` rad about `axis` as (w, x, y, z)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def quat_slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation from unit quaternion q0 (t = 0) to q1 (t = 1) along the shorter arc (wxyz)."""
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


def quat_angle(q0: np.ndarray, q1: np.ndarray) -> float | np.ndarray:
    """Rotation angle (rad, in [0, π]) between unit quaternions: 2 acos |q0 · q1| (q and -q are the same rotation).

    Args:
        q0, q1: (4,) quaternions, or stacks (..., 4) that broadcast against each other.
    Returns:
        a float for two single quaternions, else an array of the broadcast leading shape.
    """
    q0, q1 = np.asarray(q0), np.asarray(q1)
    if q0.ndim == 1 and q1.ndim == 1:
        # The per-substep checks: scalar maths, yet bit for bit a (float64) row of the batch below (np.sum adds the
        # four products left to right; np.arccos, not math.acos, which differs in the last bit now and then), so the
        # evaluations' rot_err_rad are the numbers they always recorded.
        w0, x0, y0, z0 = q0.tolist()
        w1, x1, y1, z1 = q1.tolist()
        return 2.0 * float(np.arccos(min(1.0, abs(w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1))))
    return 2.0 * np.arccos(np.clip(np.abs(np.sum(q0 * q1, axis=-1)), 0.0, 1.0))


def quat_to_rotvec(quat: np.ndarray) -> np.ndarray:
    """Rotation vector (axis × angle, angle in [0, π]) of a unit quaternion; the log map of SO(3)."""
    q = quat if quat[0] >= 0 else -quat  # the short way round
    v = q[1:]
    s = math.sqrt(float(v.dot(v)))  # bit for bit np.linalg.norm(v), without its overhead
    if s < 1e-12:
        return 2.0 * v  # first order: sin(θ/2) ≈ θ/2
    return v / s * 2.0 * math.atan2(s, q[0])


def rotation_log(rot: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix: quat_to_rotvec(matrix_to_quat(rot))."""
    return quat_to_rotvec(matrix_to_quat(rot))


def rotation_exp(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues); the exp map of SO(3)."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    k = np.asarray(rotvec, dtype=np.float64) / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    # ((1 - cos) K) K, in this order: the synthetic glove's wrist drift, bit for bit as the evaluations recorded it.
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * kx @ kx


def fmt(values) -> str:
    """Numbers as an MJCF attribute string, enough digits for sub-micron frames."""
    return " ".join(f"{float(v):.10g}" for v in np.atleast_1d(values))


def as_finite_vector(value, n: int, what: str) -> np.ndarray:
    """value as a float64 vector of n finite numbers; ValueError naming `what` otherwise (a config or message
    field that must be a pose, a quaternion or joint values)."""
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{what}: expected {n} values, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: non-finite values {arr}")
    return arr
