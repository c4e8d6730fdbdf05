"""The Retargeter: 21 human keypoints in, robot joint targets out, one warm-started vector-retargeting solve per frame."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import RetargetConfig
from .filter import LowPassFilter, alpha_for_interval
from .kinematics import load_model, make_kinematics
from .solver import solve, vector_loss
from .vectors import VectorTerms

# A longer gap between frame times (a pause, dropped frames) counts as this long, so the frame after it is still
# filtered and speed-capped rather than passed through.
MAX_FRAME_INTERVAL_S = 0.1


@dataclass(frozen=True)
class RetargetResult:
    """The command for one human frame; keypoints and tip errors are of the commanded (filtered) q."""

    # (n,) commanded joint positions (config.joint_names order), low-pass filtered and, given frame times, speed-capped;
    # within limits
    q: np.ndarray
    robot_keypoints: np.ndarray  # (K, 3) FK of q at config.keypoint_sites, robot base frame (m)
    tip_error_m: np.ndarray  # (F,) ‖robot tip − (wrist + s·human tip)‖ per config.tip_sites
    iterations: int
    solve_ms: float  # wall time of the whole retarget() call
    q_solved: np.ndarray  # (n,) the solver's solution before the low-pass filter (next frame's warm start)


class Retargeter:
    """Vector retargeting on a kinematic chain read from the configured model (see docs/retarget.md)."""

    def __init__(self, config: RetargetConfig) -> None:
        self.config = config
        model = load_model(*config.model_xml_or_path())
        solver_sites = [s for v in config.vectors for s in (v.robot_from, v.robot_to) if s != "wrist"]
        sites = list(dict.fromkeys([*solver_sites, *config.keypoint_sites, *config.tip_sites]))
        self.kinematics = make_kinematics(config.kinematics, model, config.base_body, config.joint_names, sites)
        index = {s: i for i, s in enumerate(sites)}
        self.terms = VectorTerms(config, index)
        self._keypoint_rows = np.array([index[s] for s in config.keypoint_sites], dtype=np.intp)
        self._tip_rows = np.array([index[s] for s in config.tip_sites], dtype=np.intp)
        self._human_tips = np.array(config.human_tips, dtype=np.intp)
        self._wrist = np.asarray(config.robot_wrist_m, dtype=np.float64)
        self.q_lower = self.kinematics.q_lower
        self.q_upper = self.kinematics.q_upper
        self._filter = LowPassFilter(config.lowpass_alpha)
        self.q_default = np.clip(np.zeros(len(config.joint_names)), self.q_lower, self.q_upper)
        self._q_solved = self.q_default.copy()
        self._t_s: float | None = None  # the last retargeted frame's time
        self._last: RetargetResult | None = None

    @classmethod
    def from_config(cls, path_or_name: str | Path | RetargetConfig) -> Retargeter:
        """From a config object, a JSON path, or a bundled config name such as "allegro_right"."""
        config = path_or_name if isinstance(path_or_name, RetargetConfig) else RetargetConfig.load(path_or_name)
        return cls(config)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.config.joint_names

    @property
    def last_result(self) -> RetargetResult | None:
        return self._last

    @property
    def warm_start(self) -> np.ndarray:
        """The solver's last solution (before the filter): the next frame's warm start and regularisation target."""
        return self._q_solved.copy()

    def keypoint_positions(self, q: np.ndarray) -> np.ndarray:
        """(K, 3) robot keypoints (config.keypoint_sites) at joints q, in the base frame."""
        return self.kinematics.forward(q)[self._keypoint_rows]

    def tip_positions(self, q: np.ndarray) -> np.ndarray:
        """(F, 3) robot fingertips (config.tip_sites) at joints q, in the base frame."""
        return self.kinematics.forward(q)[self._tip_rows]

    def tip_error(self, human_keypoints: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(F,) ‖robot tip at q − (wrist + s·human tip)‖, the figure RetargetResult.tip_error_m reports."""
        return self._tip_error(self.kinematics.forward(q)[self._tip_rows], np.asarray(human_keypoints))

    def _tip_error(self, tips: np.ndarray, kp: np.ndarray) -> np.ndarray:
        wanted = self._wrist + self.config.scale * (kp[self._human_tips] - kp[0])
        return np.sqrt(((tips - wanted) ** 2).sum(1))

    def reset(self, q0: np.ndarray | None = None) -> None:
        """Start a new stream: warm start (and regularise toward) q0, default the zero pose clipped into the limits;
        the low-pass filter forgets its history so the first command is the first solution."""
        if q0 is None:
            q = self.q_default.copy()
        else:
            q = np.asarray(q0, dtype=np.float64)
            if q.shape != self.q_default.shape or not np.all(np.isfinite(q)):
                raise ValueError(f"q0 must be a finite array of shape {self.q_default.shape}, got {q.shape}")
        self._q_solved = np.clip(q, self.q_lower, self.q_upper)
        self._filter.reset()
        self._t_s = None
        self._last = None

    def _check(self, human_keypoints: np.ndarray) -> np.ndarray:
        kp = np.asarray(human_keypoints, dtype=np.float64)
        if kp.shape != (21, 3):
            raise ValueError(f"human keypoints must have shape (21, 3), got {kp.shape}")
        if not np.isfinite(kp).all():
            raise ValueError("human keypoints contain NaN or inf")
        return kp

    def targets(self, human_keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Loss targets (V, 3) and weights (V,) for one frame (exposed for baselines and tests)."""
        return self.terms.targets(self._check(human_keypoints))

    def loss(self, human_keypoints: np.ndarray, q: np.ndarray, q_prev: np.ndarray | None = None) -> float:
        """The objective at q for a frame (regularised toward q_prev, default the current warm start)."""
        t, w = self.targets(human_keypoints)
        return vector_loss(self.kinematics, self.terms.A, t, w, np.asarray(q, dtype=np.float64),
                           self._q_solved if q_prev is None else q_prev, self.config.solver, self.terms.length_rows)

    def _frame_interval(self, t_s: float | None) -> float | None:
        """Seconds since the last frame, or None when either time is unknown or time did not move forward."""
        if t_s is None or self._t_s is None or not t_s > self._t_s:
            return None
        return min(t_s - self._t_s, MAX_FRAME_INTERVAL_S)

    def retarget(self, human_keypoints: np.ndarray, t_s: float | None = None) -> RetargetResult:
        """One frame: keypoints (21, 3), wrist frame, MANO order → RetargetResult; bad input raises ValueError
        and leaves the state (warm start, filter) untouched.

        `t_s`, the frame's time (s), lets the filter keep its time constant at any frame rate and caps each joint's
        commanded step at max_joint_speed_rad_s × the interval; without it every frame is one reference frame
        of the filter and the step is not capped."""
        t0 = time.perf_counter()
        kp = self._check(human_keypoints)
        if t_s is not None and not np.isfinite(t_s):
            raise ValueError(f"frame time must be finite, got {t_s}")
        targets, weights = self.terms.targets(kp)
        q_solved, iterations = solve(self.kinematics, self.terms.A, targets, weights, self._q_solved,
                                     self._q_solved, self.config.solver, self.q_lower, self.q_upper,
                                     self.terms.length_rows)
        self._q_solved = q_solved
        dt = self._frame_interval(t_s)
        if t_s is not None:
            self._t_s = float(t_s)
        if dt is None:
            q = self._filter(q_solved)
        else:
            cfg = self.config
            vmax = cfg.max_joint_speed_rad_s
            q = self._filter(q_solved, alpha=alpha_for_interval(cfg.lowpass_alpha, dt, 1.0 / cfg.lowpass_reference_hz),
                             max_step=None if vmax is None else vmax * dt)
        X = self.kinematics.forward(q)
        tip_error = self._tip_error(X[self._tip_rows], kp)
        result = RetargetResult(
            q=q, robot_keypoints=X[self._keypoint_rows], tip_error_m=tip_error, iterations=iterations,
            solve_ms=(time.perf_counter() - t0) * 1e3, q_solved=q_solved.copy(),
        )
        self._last = result
        return result
