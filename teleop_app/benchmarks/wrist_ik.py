"""Wrist IK benchmark (`dexgen bench wrist_ik`): damped least-squares IK on a figure-eight wrist target with a roll."""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from controller.world.transforms import matrix_to_quat, quat_to_matrix, rotation_exp
from retarget.wrist_ik import DifferentialIK, WristCalibration
from teleop_app.benchmarks import at_most, with_targets


def figure_eight(t_s: float, amplitude_m: tuple[float, float] = (0.10, 0.06), period_s: float = 4.0) -> np.ndarray:
    """Operator wrist offset (3,) on a figure-eight in the y–z plane: (0, a sin ωt, b sin 2ωt)."""
    w = 2 * np.pi / period_s
    return np.array([0.0, amplitude_m[0] * np.sin(w * t_s), amplitude_m[1] * np.sin(2 * w * t_s)])


@dataclass
class Config:
    n: int = 10000  # IK calls on the moving target
    rate_hz: float = 100.0
    amplitude_m: tuple[float, float] = (0.10, 0.06)
    period_s: float = 4.0
    roll_amplitude_rad: float = 0.3
    SHORT: ClassVar[dict] = {"n": 5000}  # under `dexgen bench all`


def run(cfg: Config) -> dict:
    """Time `solve` on a wrist figure-eight (with a wrist roll) at `rate_hz`, single thread, kinematic loop.

    The loop feeds each result back as the next q_current (streaming). Tracking errors are measured after each
    call against that call's target, so they include the lag that the velocity limits impose. Target: one call
    fits in one tick (p99 <= 1000 / rate_hz ms).
    """
    n, rate_hz, amplitude_m, period_s = cfg.n, cfg.rate_hz, tuple(cfg.amplitude_m), cfg.period_s
    roll_amplitude_rad = cfg.roll_amplitude_rad
    ik = DifferentialIK.panda_allegro()
    cal = WristCalibration()
    q = ik.arm.home_q.copy()
    home_pos, home_quat = ik.fk(q)
    op0_pos, op0_quat = np.array([0.3, -0.2, 1.1]), np.array([0.9, 0.1, -0.3, 0.3])
    cal.calibrate(op0_pos, op0_quat, home_pos, home_quat)
    r_op0 = quat_to_matrix(op0_quat / np.linalg.norm(op0_quat))
    dt = 1.0 / rate_hz
    times = np.empty(n)
    pos_err = np.empty(n)
    rot_err = np.empty(n)
    reachable = np.empty(n, dtype=bool)
    for k in range(n):
        t = k * dt
        roll = roll_amplitude_rad * np.sin(2 * np.pi * t / period_s)
        op_rot = rotation_exp(np.array([0.0, 0.0, roll])) @ r_op0
        tgt_pos, tgt_quat = cal.target(op0_pos + figure_eight(t, amplitude_m, period_s), matrix_to_quat(op_rot))
        t0 = time.perf_counter()
        res = ik.solve(tgt_pos, tgt_quat, q, dt)
        times[k] = time.perf_counter() - t0
        q = res.q
        pos_err[k], rot_err[k], reachable[k] = res.pos_err_m, res.rot_err_rad, res.reachable
    ms = times * 1e3
    result = {
        "n": n,
        "rate_hz": rate_hz,
        "p50_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(ms.mean()),
        "hz": float(1.0 / times.mean()),
        "pos_err_mm_p50": float(np.median(pos_err) * 1e3),
        "pos_err_mm_p99": float(np.percentile(pos_err, 99) * 1e3),
        "pos_err_mm_max": float(pos_err.max() * 1e3),
        "rot_err_deg_p50": float(np.degrees(np.median(rot_err))),
        "rot_err_deg_max": float(np.degrees(rot_err.max())),
        "reachable_frac": float(reachable.mean()),
    }
    return with_targets(result, {"p99_ms": at_most(result["p99_ms"], 1000.0 / rate_hz)})
