"""Projected Gauss–Newton for min_q Σ_v w_v ρ_δ(‖A_v X(q) − t_v‖) + λ‖q − q_prev‖² inside joint limits.

A row in `length_rows` compares lengths only: its residual is (‖A_v X‖ − ‖t_v‖) along A_v X.

The Huber loss ρ_δ is handled by iteratively reweighted least squares: a vector with residual norm n counts
with weight w·min(1, δ/n), which makes each Gauss–Newton step the Newton step of the Huber majoriser. Box limits
are handled by an active set: a joint at its limit whose gradient pushes it outward is frozen for the step, the
rest take the (damped) Gauss–Newton step, and the result is clipped into the box.
"""

from __future__ import annotations

import numpy as np

from .config import SolverSpec
from .kinematics import ChainKinematics, MujocoKinematics

_AT_LIMIT_RAD = 1e-9


def huber(n: np.ndarray, delta: float) -> np.ndarray:
    """ρ_δ(n) = n²/2 for n ≤ δ, δ(n − δ/2) beyond."""
    return np.where(n <= delta, 0.5 * n * n, delta * (n - 0.5 * delta))


def residuals(y: np.ndarray, targets: np.ndarray, length_rows: np.ndarray | None = None) -> np.ndarray:
    """r_v = y_v − t_v (V, 3) for robot vectors y = A·X; a length row gets (‖y_v‖ − ‖t_v‖) ŷ_v, whose norm is the
    length mismatch and whose direction is where the robot vector would have to move to mend it."""
    r = y - targets
    if length_rows is not None and length_rows.any():
        yl = y[length_rows]
        ny = np.maximum(np.sqrt((yl * yl).sum(1)), 1e-12)
        d = np.sqrt((targets[length_rows] ** 2).sum(1))
        r[length_rows] = yl * (1.0 - d / ny)[:, None]
    return r


def _project_length_rows(Jv: np.ndarray, y: np.ndarray, length_rows: np.ndarray | None) -> np.ndarray:
    """(V, 3, n) vector Jacobians with each length row projected on ŷ: the exact Gauss–Newton rows of ‖y‖."""
    if length_rows is not None and length_rows.any():
        yl = y[length_rows]
        u = yl / np.maximum(np.sqrt((yl * yl).sum(1)), 1e-12)[:, None]
        Jv[length_rows] = u[:, :, None] * np.einsum("vi,vij->vj", u, Jv[length_rows])[:, None, :]
    return Jv


def vector_loss(kin: ChainKinematics | MujocoKinematics, A: np.ndarray, targets: np.ndarray, weights: np.ndarray, q: np.ndarray,
                q_prev: np.ndarray, spec: SolverSpec, length_rows: np.ndarray | None = None) -> float:
    """The objective itself (for baselines and tests)."""
    r = residuals(A @ kin.forward(q), targets, length_rows)
    n = np.sqrt((r * r).sum(1))
    dq = q - q_prev
    return float(weights @ huber(n, spec.huber_delta_m) + spec.reg_weight * dq @ dq)


def vector_loss_grad(kin: ChainKinematics | MujocoKinematics, A: np.ndarray, targets: np.ndarray, weights: np.ndarray,
                     q: np.ndarray, q_prev: np.ndarray, spec: SolverSpec, length_rows: np.ndarray | None = None
                     ) -> tuple[float, np.ndarray]:
    """Objective and its exact gradient (for gradient-based baselines)."""
    X, J = kin.forward_jacobian(q)
    S, _, nq = J.shape
    y = A @ X
    r = residuals(y, targets, length_rows)
    Jv = _project_length_rows((A @ J.reshape(S, 3 * nq)).reshape(-1, 3, nq), y, length_rows)
    n = np.sqrt((r * r).sum(1))
    delta = spec.huber_delta_m
    psi = weights * np.minimum(1.0, delta / np.maximum(n, 1e-12))  # ρ'(n)/n, times the weight
    dq = q - q_prev
    loss = float(weights @ huber(n, delta) + spec.reg_weight * dq @ dq)
    grad = np.einsum("v,vi,vij->j", psi, r, Jv) + 2.0 * spec.reg_weight * dq
    return loss, grad


def solve(kin: ChainKinematics | MujocoKinematics, A: np.ndarray, targets: np.ndarray, weights: np.ndarray, q0: np.ndarray,
          q_prev: np.ndarray, spec: SolverSpec, lower: np.ndarray, upper: np.ndarray,
          length_rows: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Warm-started from q0 (clipped into the box); returns the solution and the iterations (steps tried) taken.

    Levenberg–Marquardt acceptance: a step that does not lower the true objective is undone and retried with
    more damping, so the iteration is monotone even where Gauss–Newton of the reweighted problem overshoots.
    It stops when the largest joint step is below `tol_rad` or the objective fell by less than `rtol`.
    """
    nq = len(q0)
    S = len(kin.site_names)
    delta = spec.huber_delta_m
    lam = spec.reg_weight
    diag = np.diag_indices(nq)
    omega3 = np.empty(3 * len(weights))
    # Length rows as scalar residuals ‖y‖ − d in their first component (the others zero): the same loss, gradient
    # and Gauss–Newton matrix as (‖y‖ − d) ŷ with the Jacobian projected on ŷ, for fewer operations.
    L: np.ndarray | slice = np.flatnonzero(length_rows) if length_rows is not None else np.zeros(0, dtype=np.intp)
    n_length = len(L)
    if n_length and L[-1] - L[0] + 1 == n_length:
        L = slice(int(L[0]), int(L[-1]) + 1)  # a view, not a copy (VectorTerms puts them together at the end)
    d_L = np.sqrt((targets[L] ** 2).sum(1))

    def evaluate(q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        X, J = kin.forward_jacobian(q)
        y = A @ X
        r = y - targets  # (V, 3)
        Jv = (A @ J.reshape(S, 3 * nq)).reshape(-1, 3, nq)
        if n_length:
            y_L = y[L]
            n_L = np.maximum(np.sqrt((y_L * y_L).sum(1)), 1e-12)
            r[L] = 0.0
            r[L, 0] = n_L - d_L
            Jv[L, 0] = ((y_L / n_L[:, None])[:, :, None] * Jv[L]).sum(1)
            Jv[L, 1:] = 0.0
        n = np.sqrt((r * r).sum(1))
        dq = q - q_prev
        lin = n > delta
        # Huber ρ(n) = n²/2 inside δ, δ(n − δ/2) outside; IRLS weight ρ'(n)/n = 1 inside, δ/n outside.
        rho = 0.5 * n * n
        omega = weights.copy()
        if lin.any():
            rho[lin] = delta * (n[lin] - 0.5 * delta)
            omega[lin] *= delta / n[lin]
        loss = float(weights @ rho + lam * (dq @ dq))
        Jv = Jv.reshape(-1, nq)  # (3V, n)
        omega3.reshape(-1, 3)[:] = omega[:, None]
        WJ = Jv * omega3[:, None]
        H = Jv.T @ WJ
        H[diag] += 2.0 * lam
        g = WJ.T @ r.ravel() + (2.0 * lam) * dq
        return loss, H, g

    q = np.minimum(np.maximum(q0, lower), upper)
    loss, H, g = evaluate(q)
    mu = spec.damping
    it = 0
    while it < spec.max_iterations:
        it += 1
        Hd = H.copy()
        Hd[diag] += mu
        gd = g
        frozen = ((q <= lower + _AT_LIMIT_RAD) & (g > 0.0)) | ((q >= upper - _AT_LIMIT_RAD) & (g < 0.0))
        if frozen.any():
            # Decoupling the frozen joints keeps the free ones from compensating for a step that will be clipped.
            Hd[frozen, :] = 0.0
            Hd[:, frozen] = 0.0
            Hd[frozen, frozen] = 1.0
            gd = np.where(frozen, 0.0, g)
        step = np.linalg.solve(Hd, -gd)
        big = float(np.abs(step).max())
        if big > spec.max_step_rad:
            step *= spec.max_step_rad / big
        q_new = np.minimum(np.maximum(q + step, lower), upper)
        loss_new, H_new, g_new = evaluate(q_new)
        if loss_new <= loss:
            converged = big < spec.tol_rad or loss - loss_new < spec.rtol * loss_new
            q, loss, H, g = q_new, loss_new, H_new, g_new
            mu = max(mu * 0.3, spec.damping)
            if converged:
                break
        else:
            mu = mu * 10.0 + 1e-4 * float(np.trace(H)) / nq
    return q, it
