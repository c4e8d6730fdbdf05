"""GraspAnalysis: the paper's net force optimization, min ||sum f_i n_i||^2 s.t. f >= 0 and some f_i = 1."""

from __future__ import annotations

import numpy as np


def nnls(a: np.ndarray, b: np.ndarray, tol: float = 1e-12, max_iter: int | None = None) -> tuple[np.ndarray, float]:
    """Non-negative least squares, min ||a x - b|| s.t. x >= 0 (Lawson-Hanson active set); returns (x, ||a x - b||)."""
    a = np.atleast_2d(np.asarray(a, dtype=float))
    b = np.asarray(b, dtype=float).reshape(-1)
    n = a.shape[1]
    x = np.zeros(n)
    if n == 0:
        return x, float(np.linalg.norm(b))
    passive = np.zeros(n, dtype=bool)
    max_iter = 3 * n + 10 if max_iter is None else max_iter
    w = a.T @ (b - a @ x)
    for _ in range(max_iter):
        if passive.all() or w[~passive].max() <= tol:
            break
        passive[np.argmax(np.where(passive, -np.inf, w))] = True
        while True:
            s = np.zeros(n)
            s[passive] = np.linalg.lstsq(a[:, passive], b, rcond=None)[0]
            if s[passive].min() > tol:
                break
            # Step from x toward s only as far as feasibility allows, then drop the variables that hit zero.
            blocking = passive & (s <= tol)
            alpha = np.min(x[blocking] / np.maximum(x[blocking] - s[blocking], 1e-300))
            x = x + alpha * (s - x)
            passive &= x > tol
            x[~passive] = 0.0
            if not passive.any():
                s = np.zeros(n)
                break
        x = s
        w = a.T @ (b - a @ x)
    return x, float(np.linalg.norm(a @ x - b))


def contact_matrix(
    normals: np.ndarray, points: np.ndarray | None = None, torque_weight: float = 0.0, length_scale_m: float = 1.0
) -> np.ndarray:
    """Columns are what a unit force at each contact contributes: n_i, plus (w / L) p_i x n_i about the centroid if w > 0."""
    normals = np.atleast_2d(np.asarray(normals, dtype=float))
    cols = [normals.T]
    if torque_weight > 0.0:
        if points is None:
            raise ValueError("torque_weight > 0 needs contact points")
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        lever = pts - pts.mean(axis=0)
        cols.append(torque_weight / length_scale_m * np.cross(lever, normals).T)
    return np.concatenate(cols, axis=0)


def net_force_residual(
    normals: np.ndarray, points: np.ndarray | None = None, torque_weight: float = 0.0, length_scale_m: float = 1.0
) -> tuple[float, np.ndarray]:
    """F_min = min_j min_{f >= 0, f_j = 1} ||N f||^2, one NNLS per fixed f_j = 1 (as in the paper); returns (F_min, f)."""
    mat = contact_matrix(normals, points, torque_weight, length_scale_m)
    k = mat.shape[1]
    best, best_f = np.inf, np.zeros(k)
    for j in range(k):
        others = np.arange(k) != j
        g, res = nnls(mat[:, others], -mat[:, j])
        if res**2 < best:
            best = res**2
            best_f = np.zeros(k)
            best_f[j], best_f[others] = 1.0, g
    return float(best), best_f


def grasp_analysis(
    normals: np.ndarray,
    threshold: float,
    points: np.ndarray | None = None,
    torque_weight: float = 0.0,
    length_scale_m: float = 1.0,
) -> bool:
    """True when the contacts can push against each other with a near-zero net force (F_min < threshold)."""
    if len(np.atleast_2d(normals)) < 2:
        return False
    return net_force_residual(normals, points, torque_weight, length_scale_m)[0] < threshold
