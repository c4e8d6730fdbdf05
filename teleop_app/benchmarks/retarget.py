"""Retargeter benchmark: per-frame latency and accuracy over human keypoint streams, with an optional SLSQP baseline."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Sequence

import numpy as np

from retarget.config import RetargetConfig
from retarget.kinematics import ChainKinematics, MujocoKinematics
from retarget.pk_chain import build_pk_chain
from retarget.retargeter import Retargeter
from retarget.solver import vector_loss, vector_loss_grad
from teleop_app.benchmarks import at_least, at_most, with_targets
from teleop_app.benchmarks.glove_streams import glove_streams, sample_glove_streams

log = logging.getLogger(__name__)

HZ_TARGET, P99_TARGET_MS = 3000.0, 1.0  # retarget() on the sample recordings, one thread (README)
PINCH_HUMAN_M = 0.02  # a frame counts as a pinch when the human thumb–index tip distance is below this
# Near, not touching: human thumb–finger tip distances where a pinch is closing but not closed (the default
# pinch.near_m .. far_m); there the robot should keep the scaled human distance, not close ahead of the hand.
PINCH_BAND_M = (0.02, 0.04)


def _as_streams(frames: np.ndarray | Sequence[np.ndarray] | Sequence[Sequence[np.ndarray]]) -> list[np.ndarray]:
    """One (N, 21, 3) array, a list of (21, 3) frames, or a list of such streams (each restarts the solver)."""
    if isinstance(frames, np.ndarray):
        arr = np.asarray(frames, dtype=np.float64)
        return [arr.reshape(-1, 21, 3)] if arr.ndim == 3 else [arr.reshape(1, 21, 3)]
    items = list(frames)
    if items and np.asarray(items[0]).ndim == 2:
        return [np.stack([np.asarray(f, dtype=np.float64) for f in items])]
    return [np.asarray(s, dtype=np.float64).reshape(-1, 21, 3) for s in items]


def _pinch_distances(rt: Retargeter, streams: list[np.ndarray], keypoints: list[np.ndarray]) -> np.ndarray:
    """Robot thumb–index tip distance over the frames where the human pinches."""
    names = rt.config.keypoint_sites
    try:
        i_idx = next(i for i, n in enumerate(names) if n.endswith("index_tip"))
        i_th = next(i for i, n in enumerate(names) if n.endswith("thumb_tip"))
    except StopIteration:
        return np.zeros(0)
    out = []
    for kps, rk in zip(streams, keypoints):
        pinch = np.linalg.norm(kps[:, 4] - kps[:, 8], axis=1) < PINCH_HUMAN_M
        out.append(np.linalg.norm(rk[pinch, i_idx] - rk[pinch, i_th], axis=1))
    return np.concatenate(out) if out else np.zeros(0)


@dataclass
class Config:
    baseline: bool = True  # also time scipy's SLSQP on the same objective
    config: str = "allegro_right"  # retarget configuration
    SHORT: ClassVar[dict] = {}  # under `dexgen bench all`: the same


def run(cfg: Config) -> dict[str, Any]:
    """Latency and accuracy over the synthetic sample recordings, FK timings, and quality per stream (synthetic and,
    where recordings/ has them, a real hand tracked from a video). Targets on the synthetic samples: >= 3 kHz,
    p99 <= 1 ms (well inside the 100 Hz command period)."""
    synthetic = glove_streams()
    if not synthetic:
        sample_glove_streams()  # says where the recordings were looked for, and exits
    result = measure([kps for kps, _ in synthetic.values()], cfg.config, baseline=cfg.baseline,
                     rate_hz=[rate for _, rate in synthetic.values()])
    result["fk_timings"] = fk_timings()
    result["quality"] = {name: quality_figures(kps, rate, cfg.config) for name, (kps, rate) in synthetic.items()}
    real = glove_streams(real=True)
    if real:
        result["real_hand"] = measure([kps for kps, _ in real.values()], cfg.config, baseline=cfg.baseline,
                                      rate_hz=[rate for _, rate in real.values()])
        result["quality"].update({name: quality_figures(kps, rate, cfg.config) for name, (kps, rate) in real.items()})
    return with_targets(result, {"hz": at_least(result["hz"], HZ_TARGET),
                                 "p99_ms": at_most(result["p99_ms"], P99_TARGET_MS)})


def measure(frames: np.ndarray | Sequence[np.ndarray] | Sequence[Sequence[np.ndarray]],
              config: str | Path | RetargetConfig = "allegro_right", baseline: bool = True,
              baseline_max_frames: int = 600, warmup_frames: int = 20,
              rate_hz: float | Sequence[float] | None = None) -> dict[str, Any]:
    """Retarget every frame (one thread) and report latency (p50/p99/hz of retarget()), accuracy and iterations.

    `frames`: (N, 21, 3), a list of (21, 3) frames, or a list of streams (e.g. one per recording). `rate_hz` (one,
    or one per stream): frame i is given the time i / rate, as the retargeter node passes glove frame times (the
    filter's time constant and the joint speed cap need them); None: no frame times. With
    `baseline`, scipy's SLSQP minimises the same objective (exact gradient, same warm start and limits) on the
    first `baseline_max_frames` frames of every stream, if scipy is importable; skipped otherwise.
    """
    streams = _as_streams(frames)
    rates = [None] * len(streams) if rate_hz is None else list(np.broadcast_to(np.asarray(rate_hz, float), len(streams)))
    rt = Retargeter.from_config(config)
    warm = streams[0][: min(warmup_frames, len(streams[0]))]
    for k in warm:  # first calls pay for lazy numpy/linalg set-up; not part of the steady state
        rt.retarget(k)
    times, iters, tip_err, tip_err_solved, losses, robot_kps = [], [], [], [], [], []
    for kps, rate in zip(streams, rates):
        rt.reset()
        rk = np.empty((len(kps), len(rt.config.keypoint_sites), 3))
        for i, k in enumerate(kps):
            q_prev = rt.warm_start
            res = rt.retarget(k, t_s=None if rate is None else i / rate)
            times.append(res.solve_ms)
            iters.append(res.iterations)
            tip_err.append(res.tip_error_m)
            rk[i] = res.robot_keypoints
            if i < baseline_max_frames:
                losses.append(rt.loss(k, res.q_solved, q_prev))
                tip_err_solved.append(rt.tip_error(k, res.q_solved))
        robot_kps.append(rk)
    ms = np.asarray(times)
    te = np.asarray(tip_err) * 1e3
    pinch = _pinch_distances(rt, streams, robot_kps) * 1e3
    out: dict[str, Any] = {
        "n_frames": int(len(ms)),
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "hz": float(1e3 / ms.mean()),
        "iterations_mean": float(np.mean(iters)),
        "tip_err_mm_median": float(np.median(te)),
        "tip_err_mm_median_per_finger": {n.rsplit("/", 1)[-1]: float(v)
                                        for n, v in zip(rt.config.tip_sites, np.median(te, axis=0))},
        "pinch_frames": int(len(pinch)),
        "pinch_robot_dist_mm_median": float(np.median(pinch)) if len(pinch) else None,
        "pinch_robot_dist_mm_p95": float(np.percentile(pinch, 95)) if len(pinch) else None,
        "loss_mean": float(np.mean(losses)),
        "tip_err_mm_median_unfiltered": float(np.median(np.asarray(tip_err_solved) * 1e3)),
    }
    if baseline:
        out["baseline"] = _slsqp_baseline(rt, streams, baseline_max_frames)
        if out["baseline"] is not None:
            out["baseline"]["speed_ratio"] = out["baseline"]["mean_ms"] / float(ms.mean())
    return out


def _slsqp_baseline(rt: Retargeter, streams: list[np.ndarray], max_frames: int) -> dict[str, Any] | None:
    """SLSQP (scipy) on the identical objective: the speed and loss a generic NLP solver reaches."""
    try:
        from scipy.optimize import minimize
    except ImportError:
        log.info("scipy not importable; skipping the SLSQP baseline")
        return None
    kin, A, spec, lengths = rt.kinematics, rt.terms.A, rt.config.solver, rt.terms.length_rows
    bounds = list(zip(rt.q_lower, rt.q_upper))
    times, losses, tip_err = [], [], []
    for kps in streams:
        q_prev = rt.q_default.copy()
        for k in kps[:max_frames]:
            t0 = time.perf_counter()
            t, w = rt.terms.targets(k)
            res = minimize(lambda q: vector_loss_grad(kin, A, t, w, q, q_prev, spec, lengths),  # noqa: B023 - this pass
                           q_prev, jac=True,
                           method="SLSQP", bounds=bounds, options={"ftol": 1e-10, "maxiter": 200})
            q = np.clip(res.x, rt.q_lower, rt.q_upper)
            times.append((time.perf_counter() - t0) * 1e3)
            losses.append(vector_loss(kin, A, t, w, q, q_prev, spec, lengths))
            tip_err.append(rt.tip_error(k, q))
            q_prev = q
    ms = np.asarray(times)
    return {
        "solver": "scipy SLSQP on the same objective, exact gradient (same kinematics backend), ftol 1e-10",
        "n_frames": int(len(ms)),
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(ms.mean()),
        "loss_mean": float(np.mean(losses)),
        "tip_err_mm_median_unfiltered": float(np.median(np.asarray(tip_err) * 1e3)),
    }


def fk_timings(n_calls: int = 2000, seed: int = 0) -> dict[str, float]:
    """Per-call time (µs) at one configuration: FK (and FK + Jacobians) of the solver's sites with our numpy
    chains and with MuJoCo, and FK of the 8 keypoints with pytorch-kinematics (torch, one thread, no grad)."""
    import mujoco

    rt = Retargeter.from_config("allegro_right")
    xml, is_path = rt.config.model_xml_or_path()
    model = mujoco.MjModel.from_xml_path(xml) if is_path else mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    sites = [model.site(s).id for s in rt.config.keypoint_sites]
    q = np.random.default_rng(seed).uniform(rt.q_lower, rt.q_upper)
    out: dict[str, float] = {}

    def timed(name: str, fn) -> None:
        for _ in range(20):
            fn()
        t0 = time.perf_counter()
        for _ in range(n_calls):
            fn()
        out[name] = (time.perf_counter() - t0) / n_calls * 1e6

    sites_all = rt.kinematics.site_names
    chain = ChainKinematics(model, rt.config.base_body, rt.config.joint_names, sites_all)
    mj_kin = MujocoKinematics(model, rt.config.base_body, rt.config.joint_names, sites_all)
    timed("numpy_fk_us", lambda: chain.forward(q))
    timed("numpy_fk_jacobian_us", lambda: chain.forward_jacobian(q))

    def mj() -> np.ndarray:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        return data.site_xpos[sites].copy()

    timed("mujoco_fk_us", mj)
    timed("mujoco_fk_jacobian_us", lambda: mj_kin.forward_jacobian(q))
    try:
        import torch

    except ImportError:
        return out
    torch.set_num_threads(1)
    pk_chain = build_pk_chain(xml if not is_path else Path(xml).read_text()).to(dtype=torch.float64)
    order = pk_chain.get_joint_parameter_names()
    qt = torch.tensor(q[[rt.config.joint_names.index(j) for j in order]], dtype=torch.float64)
    names = list(rt.config.keypoint_sites)

    def pk() -> object:
        with torch.no_grad():
            fk = pk_chain.forward_kinematics(qt)
            return torch.stack([fk[n].get_matrix()[0, :3, 3] for n in names])

    timed("pytorch_kinematics_fk_us", pk)
    return out


def quality_figures(frames: np.ndarray, rate_hz: float, config: str | Path | RetargetConfig = "allegro_right"
                    ) -> dict[str, Any]:
    """Retargeting quality on one keypoint stream (N, 21, 3) at rate_hz, from `reset()`, frame i at time i / rate_hz.

    - fingertip-vector error: ‖(robot tip − robot wrist point) − s·(human tip − human wrist)‖, per tip, of the
      commanded (filtered) q and of the raw solution;
    - pinch distance error: |‖robot thumb tip − finger tip‖ − s·‖human thumb tip − finger tip‖| for index,
      middle and ring, of the commanded q, over all frames;
    - pinch closing: over the frames whose human thumb–finger distance lies in PINCH_BAND_M (closing, not yet
      touching), the median of robot − s·human distance (negative: the robot pinch is closer than the hand's),
      with the frame count and the median robot and scaled human distances; None where no frame is in the band;
    - joint-limit violations: commanded joints outside [lower, upper] (count of frame × joint);
    - commanded joint speed |Δq|·rate_hz (rad/s), p99 and max over joints and frames (filtered and raw);
    - the fraction of frames whose solve stopped at the iteration cap.
    """
    kps = np.asarray(frames, dtype=np.float64).reshape(-1, 21, 3)
    rt = Retargeter.from_config(config)
    rt.reset()
    s, cap = rt.config.scale, rt.config.solver.max_iterations
    q, q_raw, err, err_raw, iters = [], [], [], [], []
    for i, k in enumerate(kps):
        res = rt.retarget(k, t_s=i / rate_hz)  # frame times, as the retargeter node passes the glove's
        q.append(res.q)
        q_raw.append(res.q_solved)
        err.append(res.tip_error_m)
        err_raw.append(rt.tip_error(k, res.q_solved))
        iters.append(res.iterations)
    q, q_raw = np.asarray(q), np.asarray(q_raw)
    err_mm, err_raw_mm = np.asarray(err) * 1e3, np.asarray(err_raw) * 1e3
    tips = [n.rsplit("/", 1)[-1] for n in rt.config.tip_sites]
    X = np.stack([rt.tip_positions(qi) for qi in q])  # (N, 4, 3): index, middle, ring, thumb
    human = kps[:, list(rt.config.human_tips)]
    pinch, closing = {}, {}
    for i, name in enumerate(tips[:3]):
        d_robot = np.linalg.norm(X[:, i] - X[:, 3], axis=1)
        d_human = s * np.linalg.norm(human[:, i] - human[:, 3], axis=1)
        pinch[name] = float(np.median(np.abs(d_robot - d_human)) * 1e3)
        band = (d_human >= s * PINCH_BAND_M[0]) & (d_human <= s * PINCH_BAND_M[1])
        closing[name] = None if not band.any() else {
            "n_frames": int(band.sum()),
            "robot_minus_human_mm_median": float(np.median(d_robot[band] - d_human[band]) * 1e3),
            "robot_mm_median": float(np.median(d_robot[band]) * 1e3),
            "human_scaled_mm_median": float(np.median(d_human[band]) * 1e3)}
    lo, hi = rt.q_lower, rt.q_upper
    speed = np.abs(np.diff(q, axis=0)) * rate_hz
    speed_raw = np.abs(np.diff(q_raw, axis=0)) * rate_hz
    return {
        "n_frames": int(len(kps)),
        "rate_hz": float(rate_hz),
        "tip_vector_err_mm_median": float(np.median(err_mm)),
        "tip_vector_err_mm_p90": float(np.percentile(err_mm, 90)),
        "tip_vector_err_mm_median_raw": float(np.median(err_raw_mm)),
        "tip_vector_err_mm_median_per_tip": {n: float(v) for n, v in zip(tips, np.median(err_mm, axis=0))},
        "tip_vector_err_mm_median_fingers": float(np.median(err_mm[:, :3])),
        "pinch_dist_err_mm_median": pinch,
        "pinch_closing": closing,
        "joint_limit_violations": int(np.sum((q < lo - 1e-9) | (q > hi + 1e-9))),
        "joint_speed_rad_s_p99": float(np.percentile(speed, 99)) if len(speed) else 0.0,
        "joint_speed_rad_s_max": float(speed.max()) if len(speed) else 0.0,
        "joint_speed_rad_s_p99_raw": float(np.percentile(speed_raw, 99)) if len(speed_raw) else 0.0,
        "iteration_cap_fraction": float(np.mean(np.asarray(iters) >= cap)),
    }
