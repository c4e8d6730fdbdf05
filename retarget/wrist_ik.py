"""Operator wrist pose → robot hand-base target (calibrated relative motion) → arm joint targets by damped least-squares IK."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from controller.world.transforms import as_finite_vector, quat_to_matrix, rotation_exp, rotation_log

from .arm_model import ArmModel

log = logging.getLogger(__name__)



def _unit_quat(value, what: str) -> np.ndarray:
    quat = as_finite_vector(value, 4, what)
    norm = float(np.linalg.norm(quat))
    if norm < 1e-9:
        raise ValueError(f"{what}: zero-norm quaternion")
    return quat / norm


# ---- calibration -----------------------------------------------------------------------------------------------


@dataclass
class WristCalibrationConfig:
    """How operator wrist motion relative to the calibration pose becomes robot hand-base motion.

    Δp_robot = position_scale · A · (p_op − p_op0), A = rotation `operator_to_robot_quat` (tracker world → robot
    world). Rotation, `rotation_frame="world"`: ΔR = A (R_op R_op0ᵀ) Aᵀ, R_robot = ΔR^s · R_robot0 — turning the
    wrist about a world axis turns the robot hand about the same (mapped) world axis, whatever the hand frames
    are. `"hand"`: ΔR = R_op0ᵀ R_op, R_robot = R_robot0 · ΔR^s — the rotation in the wrist's own frame at
    calibration, which assumes the tracker's wrist axes are aligned with the robot hand base axes. s =
    `rotation_scale` scales the rotation angle. Optional box clamp on the target position (robot world frame).
    """

    position_scale: float = 1.0
    rotation_scale: float = 1.0
    rotation_frame: Literal["world", "hand"] = "world"
    operator_to_robot_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    workspace_min_m: tuple[float, float, float] | None = None
    workspace_max_m: tuple[float, float, float] | None = None


class WristCalibration:
    """Holds the (operator wrist, robot hand base) pose pair taken at start and maps later wrist poses to targets."""

    def __init__(self, cfg: WristCalibrationConfig | None = None) -> None:
        self.cfg = cfg or WristCalibrationConfig()
        if self.cfg.rotation_frame not in ("world", "hand"):
            raise ValueError(f"rotation_frame must be 'world' or 'hand', got {self.cfg.rotation_frame!r}")
        if not np.isfinite(self.cfg.position_scale) or not np.isfinite(self.cfg.rotation_scale):
            raise ValueError("position_scale and rotation_scale must be finite")
        self._align = quat_to_matrix(_unit_quat(self.cfg.operator_to_robot_quat, "operator_to_robot_quat"))
        lo, hi = self.cfg.workspace_min_m, self.cfg.workspace_max_m
        if (lo is None) != (hi is None):
            raise ValueError("give both workspace_min_m and workspace_max_m, or neither")
        self._box = None
        if lo is not None:
            lo_a, hi_a = as_finite_vector(lo, 3, "workspace_min_m"), as_finite_vector(hi, 3, "workspace_max_m")
            if np.any(lo_a > hi_a):
                raise ValueError("workspace_min_m must be <= workspace_max_m")
            self._box = (lo_a, hi_a)
        self._op0: tuple[np.ndarray, np.ndarray] | None = None
        self._robot0: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def calibrated(self) -> bool:
        return self._op0 is not None

    def calibrate(self, operator_pos, operator_quat, robot_pos, robot_quat) -> None:
        """Take the reference pair: the operator's wrist now corresponds to the robot hand base now."""
        op = (as_finite_vector(operator_pos, 3, "operator_pos"), quat_to_matrix(_unit_quat(operator_quat, "operator_quat")))
        rb = (as_finite_vector(robot_pos, 3, "robot_pos"), quat_to_matrix(_unit_quat(robot_quat, "robot_quat")))
        self._op0, self._robot0 = op, rb
        log.info("wrist calibrated: operator at %s, robot hand base at %s", np.round(op[0], 4), np.round(rb[0], 4))

    def reset(self) -> None:
        """Forget the calibration (the next session must calibrate again)."""
        self._op0 = self._robot0 = None

    def target(self, operator_pos, operator_quat) -> tuple[np.ndarray, np.ndarray]:
        """Robot hand-base target (pos (3,), quat wxyz (4,)) for an operator wrist pose; ValueError on bad input."""
        if self._op0 is None or self._robot0 is None:
            raise RuntimeError("WristCalibration.target called before calibrate()")
        p = as_finite_vector(operator_pos, 3, "operator_pos")
        r_op = quat_to_matrix(_unit_quat(operator_quat, "operator_quat"))
        (p0, r0), (pr0, rr0) = self._op0, self._robot0
        a, cfg = self._align, self.cfg
        pos = pr0 + cfg.position_scale * (a @ (p - p0))
        if self._box is not None:
            pos = np.clip(pos, self._box[0], self._box[1])
        if cfg.rotation_frame == "world":
            delta = a @ (r_op @ r0.T) @ a.T
            if cfg.rotation_scale != 1.0:
                delta = rotation_exp(cfg.rotation_scale * rotation_log(delta))
            rot = delta @ rr0
        else:
            delta = r0.T @ r_op
            if cfg.rotation_scale != 1.0:
                delta = rotation_exp(cfg.rotation_scale * rotation_log(delta))
            rot = rr0 @ delta
        # MuJoCo's own conversion (not transforms.matrix_to_quat, whose last bits differ): the mocap wrist target the
        # evaluations drive the sim with, bit for bit as they always recorded it.
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot, dtype=np.float64).reshape(9))
        return pos, quat if quat[0] >= 0 else -quat


# ---- differential IK -------------------------------------------------------------------------------------------


@dataclass
class WristIKConfig:
    """Damped least squares on the weighted 6-D pose error, with limits; one `solve` per control tick (≥ 100 Hz)."""

    max_iterations: int = 4  # linearise-and-step rounds per call; each also frees joints that hit a limit
    pos_tolerance_m: float = 1e-4  # stop iterating below both tolerances
    rot_tolerance_rad: float = 1e-3
    # Metres of position error that weigh as much as one radian of rotation error: 1 rad ~ 0.5 m of arm motion.
    orientation_weight: float = 0.5
    # Adaptive damping (Nakamura / Maciejewski–Klein): λ² = λ_min² + λ_max² (1 − (σ_min / ε)²) when σ_min < ε.
    damping_min: float = 1e-3
    damping_max: float = 0.05
    singular_threshold: float = 0.04
    nullspace_gain_per_s: float = 2.0  # pull toward home_q in the task's nullspace (rate, so it is dt-independent)
    velocity_limit_scale: float = 1.0  # fraction of the arm's joint velocity limits
    max_step_rad: float = 0.1  # per call and per joint, whatever dt is (a stalled caller must not cause a jump)
    limit_margin_rad: float = 0.01  # never command closer than this to a joint limit
    limit_slowdown_rad: float = 0.2  # inside this zone the speed toward the limit falls linearly ...
    limit_slowdown_min_frac: float = 0.1  # ... to this fraction of the velocity limit at the margin
    # "Unreachable": above these errors, and the weighted error shrank by less than both stall_rel of itself and
    # stall_speed_m_s · dt in each of stall_calls calls in a row (velocity-limited motion toward a far target is
    # progress, not a stall).
    reach_pos_tolerance_m: float = 2e-3
    reach_rot_tolerance_rad: float = 0.02
    stall_rel: float = 0.01
    stall_speed_m_s: float = 0.01
    stall_calls: int = 5
    warn_interval_s: float = 2.0  # at most one "unreachable" warning this often


@dataclass(frozen=True)
class IKResult:
    """One IK call: joint targets q, remaining errors at q, whether the target looks reachable, steps taken."""

    q: np.ndarray
    pos_err_m: float
    rot_err_rad: float
    reachable: bool
    iterations: int
    converged: bool = False  # both errors below the solver tolerances
    sigma_min: float = 0.0  # smallest singular value of the weighted Jacobian at the start of the call
    damping: float = 0.0  # λ used in this call


class DifferentialIK:
    """Damped least-squares differential IK of one end effector, stateless apart from the stall counter and last result."""

    def __init__(self, arm: ArmModel, cfg: WristIKConfig | None = None) -> None:
        self.arm = arm
        self.cfg = cfg or WristIKConfig()
        if self.cfg.max_iterations < 1:
            raise ValueError("max_iterations must be >= 1")
        self._weights = np.array([1.0, 1.0, 1.0] + [self.cfg.orientation_weight] * 3)
        self._stalled_calls = 0
        self._last: IKResult | None = None
        self._last_warn_s = -np.inf
        self._suppressed_warnings = 0

    @classmethod
    def panda_allegro(cls, cfg: WristIKConfig | None = None) -> DifferentialIK:
        """IK of our Panda driving the Allegro hand base (`allegro/hand_base`)."""
        return cls(ArmModel.panda_allegro(), cfg)

    @property
    def last_result(self) -> IKResult | None:
        return self._last

    def reset(self) -> None:
        """Forget the stall history and last result (e.g. after a new calibration)."""
        self._stalled_calls = 0
        self._last = None

    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """End-effector world pose (pos, quat wxyz) at q."""
        return self.arm.fk_quat(as_finite_vector(q, self.arm.n, "q"))

    def _error(self, q: np.ndarray, p_t: np.ndarray, r_t: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        pos, rot, jac = self.arm.fk_jacobian(q)
        err = np.empty(6)
        err[:3] = p_t - pos
        err[3:] = rotation_log(r_t @ rot.T)  # world-frame rotation vector, the same frame as mj_jac's ω rows
        return err, jac, float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))

    def _damping(self, sigma_min: float) -> float:
        c = self.cfg
        lam2 = c.damping_min**2
        if sigma_min < c.singular_threshold:
            lam2 += c.damping_max**2 * (1.0 - (sigma_min / c.singular_threshold) ** 2)
        return float(np.sqrt(lam2))

    @staticmethod
    def _dls(
        svd: tuple[np.ndarray, np.ndarray, np.ndarray], ew: np.ndarray, lam: float, z: np.ndarray
    ) -> np.ndarray:
        """Δq = J⁺_λ e + (I − J⁺_λ J) z with J⁺_λ = V diag(σ / (σ² + λ²)) Uᵀ, from the thin SVD J = U Σ Vᵀ."""
        u, s, vt = svd
        denom = s * s + lam * lam
        dq = vt.T @ ((s / denom) * (u.T @ ew))
        if z.any():
            dq += z - vt.T @ ((s * s / denom) * (vt @ z))
        return dq

    def _step(
        self,
        jw: np.ndarray,
        svd: tuple[np.ndarray, np.ndarray, np.ndarray],
        ew: np.ndarray,
        lam: float,
        z: np.ndarray,
        room_up: np.ndarray,
        room_dn: np.ndarray,
    ) -> np.ndarray:
        """One limited step: joints with no room left in the direction they want are frozen and the rest re-solved;
        then the step is scaled (direction kept) to fit every joint's remaining per-call room."""
        n = jw.shape[1]
        active = np.ones(n, dtype=bool)
        dq = self._dls(svd, ew, lam, z)
        for _ in range(n):
            blocked = active & (((dq > 0) & (room_up <= 1e-12)) | ((dq < 0) & (room_dn <= 1e-12)))
            if not blocked.any():
                break
            active &= ~blocked
            dq = np.zeros(n)
            if not active.any():
                return dq
            dq[active] = self._dls(np.linalg.svd(jw[:, active], full_matrices=False), ew, lam, z[active])
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(dq > 0, room_up / dq, np.where(dq < 0, room_dn / -dq, np.inf))
        scale = min(1.0, float(np.min(ratio)))
        return dq * max(scale, 0.0)

    def solve(self, target_pos, target_quat, q_current, dt_s: float) -> IKResult:
        """Joint targets that move the end effector toward the target pose within one tick of `dt_s` seconds.

        `q_current` is where the step starts: the last commanded q for smooth streaming, or the measured q to
        resynchronise. Non-finite input raises ValueError and leaves `last_result` unchanged.
        """
        c, arm = self.cfg, self.arm
        p_t = as_finite_vector(target_pos, 3, "target_pos")
        r_t = quat_to_matrix(_unit_quat(target_quat, "target_quat"))
        q0 = as_finite_vector(q_current, arm.n, "q_current")
        dt = float(dt_s)
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        q0 = np.clip(q0, arm.q_lower, arm.q_upper)

        # Per-call room for each joint in each direction: velocity limit × dt (capped by max_step), slowed inside
        # the slow-down zone, and never past (limit − margin). Motion away from a limit is always allowed.
        v_step = np.minimum(arm.velocity_limit * c.velocity_limit_scale * dt, c.max_step_rad)
        to_up = (arm.q_upper - c.limit_margin_rad) - q0
        to_dn = q0 - (arm.q_lower + c.limit_margin_rad)
        frac_up = np.clip(to_up / c.limit_slowdown_rad, c.limit_slowdown_min_frac, 1.0)
        frac_dn = np.clip(to_dn / c.limit_slowdown_rad, c.limit_slowdown_min_frac, 1.0)
        budget_up = np.minimum(v_step * frac_up, np.maximum(to_up, 0.0))
        budget_dn = np.minimum(v_step * frac_dn, np.maximum(to_dn, 0.0))

        w = self._weights
        q = q0.copy()
        err, jac, pos_err, rot_err = self._error(q, p_t, r_t)
        jw = jac * w[:, None]
        svd = np.linalg.svd(jw, full_matrices=False)
        sigma_min = float(svd[1][-1])
        lam = self._damping(sigma_min)
        err_w0 = float(np.linalg.norm(err * w))
        iterations = 0
        for it in range(c.max_iterations):
            converged = pos_err <= c.pos_tolerance_m and rot_err <= c.rot_tolerance_rad
            if converged and it > 0:
                break
            if it > 0:
                svd = np.linalg.svd(jw, full_matrices=False)  # the damping λ stays the one of the call's start
            # The posture bias runs once per call (a rate × dt), also when the task is already met.
            z = c.nullspace_gain_per_s * dt * (arm.home_q - q) if it == 0 else np.zeros(arm.n)
            t = q - q0
            dq = self._step(jw, svd, err * w, lam, z, budget_up - t, budget_dn + t)
            if not np.any(np.abs(dq) > 1e-15):
                break
            q_new = q + dq
            e_new, jac_new, pos_new, rot_new = self._error(q_new, p_t, r_t)
            if it > 0 and np.linalg.norm(e_new * w) >= np.linalg.norm(err * w):
                # A refinement that does not help (stalled against a limit or the workspace boundary): drop it
                # and stop, rather than burn the remaining iterations oscillating.
                break
            q, err, jac, pos_err, rot_err = q_new, e_new, jac_new, pos_new, rot_new
            iterations += 1
            jw = jac * w[:, None]
        # Guard against drift from round-off at the budget edges: the result stays strictly in the limits.
        q = np.clip(q, arm.q_lower, arm.q_upper)
        converged = pos_err <= c.pos_tolerance_m and rot_err <= c.rot_tolerance_rad
        reachable = self._update_reachable(pos_err, rot_err, err_w0, float(np.linalg.norm(err * w)), dt)
        result = IKResult(q, pos_err, rot_err, reachable, iterations, converged, sigma_min, lam)
        self._last = result
        return result

    def _update_reachable(self, pos_err: float, rot_err: float, err_w0: float, err_w1: float, dt: float) -> bool:
        """A target is unreachable once the error stays large and stops shrinking for `stall_calls` calls."""
        c = self.cfg
        close = pos_err <= c.reach_pos_tolerance_m and rot_err <= c.reach_rot_tolerance_rad
        progress = err_w0 - err_w1
        stalled = not close and progress < min(c.stall_rel * err_w0, c.stall_speed_m_s * dt)
        self._stalled_calls = self._stalled_calls + 1 if stalled else 0
        reachable = self._stalled_calls < c.stall_calls
        if not reachable:
            now = time.monotonic()
            if now - self._last_warn_s >= c.warn_interval_s:
                log.warning(
                    "wrist target unreachable: holding the closest pose found (%.1f mm, %.1f deg off)%s",
                    pos_err * 1e3, np.degrees(rot_err),
                    f"; {self._suppressed_warnings} similar warnings suppressed" if self._suppressed_warnings else "",
                )
                self._last_warn_s, self._suppressed_warnings = now, 0
            else:
                self._suppressed_warnings += 1
        return reachable
