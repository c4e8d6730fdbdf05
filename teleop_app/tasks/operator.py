"""The synthetic operator: an intended robot hand pose rendered as human glove frames, with a human's imperfections.

Inverse retargeting. For an intended Allegro pose q*, the operator's hand pose h* (20 human joint angles of
`HandModel`) is the one for which q* best satisfies the retargeter's own objective:

    h* = argmin_h  Σ_v w_v(h) ‖A_v X(q*) − t_v(h)‖² + λ_h ‖h − h_prev‖²,

with A_v X the robot vectors of the Allegro config (wrist → tips, thumb → finger pinches, wrist → middle links),
t_v(h) = s·(human vector) the retargeter's targets of the human keypoints HandModel().forward(h) — pinch targets and
weights included, exactly as `retarget.vectors.VectorTerms` makes them (a length row, an open pinch, compares lengths
only: `retarget.solver.residuals`). Where the human hand can produce the robot's
vectors, q* is a zero of the retargeting loss and the Retargeter gives q* back; where it cannot (the Allegro thumb
sits lower than any human thumb, docs/retarget.md) the round trip leaves a residual, which is part of what the
human operator of the paper lives with too. Solved by Gauss–Newton with Levenberg damping and a finite-difference
Jacobian (all 20 perturbed hands in one batched forward pass), box-bounded to human joint ranges, warm-started.

The imperfections are those of the synthetic glove adapter (`SyntheticGloveConfig`: wrist and finger tremor, tracker
drift, latency, dropped frames, hand-size mismatch, bone proportions, a per-trial pose offset, per-frame angle noise),
applied by `teleop_app.glove.synthetic.SyntheticSource` itself: `OperatorGlove` only replaces its gesture script by
the intent's joint-angle trajectory. The operator plans open loop — no touch feedback, no view of the object.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from controller.world import HAND_Q_LOWER, HAND_Q_UPPER
from retarget import Retargeter
from retarget.solver import residuals, solve
from teleop_app.glove.hand_model import NUM_JOINTS, HandModel
from teleop_app.glove.synthetic import GloveScript, SyntheticGloveConfig, SyntheticSource

# Human joint ranges (rad), JOINT_NAMES order: thumb (cmc_flex, cmc_abd, mcp, ip), then per long finger
# (mcp_abd, mcp_flex, pip_flex, dip_flex). Generous anatomical ranges.
_THUMB_LO, _THUMB_HI = (-0.5, -0.3, -0.3, -0.3), (1.3, 1.5, 1.1, 1.4)
_FINGER_LO, _FINGER_HI = (-0.35, -0.3, 0.0, 0.0), (0.35, 1.6, 1.9, 1.4)
H_LOWER = np.array(_THUMB_LO + _FINGER_LO * 4)
H_UPPER = np.array(_THUMB_HI + _FINGER_HI * 4)
H_NEUTRAL = np.array((0.4, 0.5, 0.1, 0.2) + (0.0, 0.5, 0.4, 0.2) * 4)  # a relaxed half-closed hand


@dataclasses.dataclass
class InverseConfig:
    reg_weight: float = 2e-5  # λ_h (m² per rad²): keeps unobserved DoF (the little finger) near the last pose
    iterations: int = 30
    damping: float = 1e-6
    fd_step_rad: float = 1e-4
    tol_rad: float = 1e-4
    feedback_rounds: int = 1  # visual corrections (0 = the plain inverse)
    feedback_gain: float = 1.0


class InverseRetargeter:
    """Robot joint targets q* → human joint angles h* (and keypoints) that the Retargeter maps back onto q*."""

    def __init__(self, retargeter: Retargeter | None = None, hand: HandModel | None = None,
                 cfg: InverseConfig | None = None) -> None:
        self.rt = retargeter or Retargeter.from_config("allegro_right")
        self.hand = hand or HandModel()
        self.cfg = cfg or InverseConfig()
        self.terms = self.rt.terms

    def robot_vectors(self, q: np.ndarray) -> np.ndarray:
        """A·X(q) (V, 3): the robot side of every loss vector at q."""
        return self.terms.A @ self.rt.kinematics.forward(np.asarray(q, dtype=np.float64))

    def _residuals(self, y: np.ndarray, h: np.ndarray, h_prev: np.ndarray) -> np.ndarray:
        """Stacked residuals for a batch of hands h (..., 20): sqrt(w)(y − t(h)) and sqrt(λ)(h − h_prev)."""
        kp = self.hand.forward(h)
        rows = []
        for k in np.ndindex(kp.shape[:-2]):
            t, w = self.terms.targets(kp[k])
            r = residuals(y, t, self.terms.length_rows)
            rows.append(np.concatenate([(np.sqrt(w)[:, None] * r).ravel(),
                                        np.sqrt(self.cfg.reg_weight) * (h[k] - h_prev)]))
        return np.array(rows).reshape(kp.shape[:-2] + (-1,))

    def _match(self, y: np.ndarray, h0: np.ndarray, h_prev: np.ndarray) -> np.ndarray:
        """Gauss–Newton/Levenberg for the hand whose retargeting targets best equal the robot vectors y."""
        cfg = self.cfg
        h = h0.copy()
        eye = np.eye(NUM_JOINTS)
        r = self._residuals(y, h, h_prev)
        cost = float(r @ r)
        mu = cfg.damping
        for _ in range(cfg.iterations):
            batch = h[None] + cfg.fd_step_rad * eye
            J = (self._residuals(y, batch, h_prev) - r[None]) / cfg.fd_step_rad  # (20, R): row j = ∂r/∂h_j
            H = J @ J.T
            step = -np.linalg.solve(H + mu * (np.diag(np.diag(H)) + 1e-9 * eye), J @ r)
            h_new = np.clip(h + np.clip(step, -0.5, 0.5), H_LOWER, H_UPPER)
            r_new = self._residuals(y, h_new, h_prev)
            c_new = float(r_new @ r_new)
            if c_new < cost:
                moved = float(np.abs(h_new - h).max())
                h, r, cost, mu = h_new, r_new, c_new, max(mu / 3.0, cfg.damping)
                if moved < cfg.tol_rad:
                    break
            else:
                mu *= 10.0
                if mu > 1e6:
                    break
        return h

    def retargeted(self, h: np.ndarray, q_warm: np.ndarray) -> np.ndarray:
        """What the Retargeter's solver makes of hand h, warm-started (and regularised) at q_warm."""
        t, w = self.terms.targets(self.hand.forward(h))
        rt = self.rt
        lengths = self.terms.length_rows
        q, _ = solve(rt.kinematics, self.terms.A, t, w, q_warm, q_warm, rt.config.solver, rt.q_lower, rt.q_upper,
                     lengths)
        for _ in range(3):  # a few frames of the same hand: the warm-started solve settles
            q, _ = solve(rt.kinematics, self.terms.A, t, w, q, q, rt.config.solver, rt.q_lower, rt.q_upper, lengths)
        return q

    def solve(self, q_star: np.ndarray, h0: np.ndarray | None = None) -> np.ndarray:
        """h* for the intended robot pose q* (16,), warm-started (and regularised) at h0 (default a neutral hand).

        First the hand whose targets equal the robot vectors of q*; then `feedback_rounds` of visual correction:
        the operator looks at where the retargeted robot hand went and asks for the difference on top,
        y_ask ← y_ask + (y(q*) − y(q_retargeted)), as a person watching the robot hand in the console does.
        """
        cfg = self.cfg
        q_star = np.clip(np.asarray(q_star, dtype=np.float64), self.rt.q_lower, self.rt.q_upper)
        y_star = self.robot_vectors(q_star)
        h_prev = H_NEUTRAL.copy() if h0 is None else np.clip(np.asarray(h0, dtype=np.float64), H_LOWER, H_UPPER)
        h = self._match(y_star, h_prev, h_prev)
        y_ask = y_star.copy()
        best, best_err = h, np.inf
        for k in range(cfg.feedback_rounds + 1):
            q_rt = self.retargeted(h, q_star)
            err = float(np.abs(q_rt - q_star).mean())
            if err < best_err:
                best, best_err = h, err
            if k == cfg.feedback_rounds:
                break
            y_ask = y_ask + cfg.feedback_gain * (y_star - self.robot_vectors(q_rt))
            h = self._match(y_ask, h, h_prev)
        return best

    def trajectory(self, q_path: np.ndarray, h0: np.ndarray | None = None) -> np.ndarray:
        """h* (N, 20) for a path of intended poses (N, 16), each solve warm-started at the previous one; a pose equal
        to the one before (a hold) keeps its solution (no solve)."""
        out, h, prev = [], h0, None
        for q in np.asarray(q_path, dtype=np.float64):
            if h is None or prev is None or np.abs(q - prev).max() > 1e-9:
                h = self.solve(q, h)
            out.append(h)
            prev = q
        return np.array(out)


@dataclasses.dataclass
class OperatorConfig:
    """The operator's imperfections (the synthetic adapter's parameters) plus how they are drawn per trial."""

    rate_hz: float = 50.0  # glove frames per second (the robot's physics is stepped once per frame)
    tremor_amp_m: float = 0.001  # SyntheticGloveConfig defaults: a calm adult with a good tracker ...
    finger_tremor_amp_m: float = 0.001  # ... but fingers tremble more on a glove than on a mocap marker
    drift_amp_m: float = 0.005
    drift_rot_rad: float = 0.02
    latency_s: float = 0.05  # glove + tracker + human visuomotor loop
    drop_prob: float = 0.02
    scale_range: tuple[float, float] = (0.9, 1.1)  # hand-size mismatch: the operator's hand is U(lo, hi) × average
    bone_jitter: float = 0.03
    pose_jitter_rad: float = 0.08  # a coarse operator: per-trial offset of every joint angle (std)
    angle_noise_rad: float = 0.02  # per-frame glove sensor noise on the joint angles
    wrist_origin_m: tuple[float, float, float] = (0.45, 0.0, 0.30)

    @classmethod
    def perfect(cls, rate_hz: float = 50.0) -> OperatorConfig:
        """No imperfection at all: the glove shows exactly the inverse-retargeted intent (the round-trip check)."""
        return cls(rate_hz=rate_hz, tremor_amp_m=0.0, finger_tremor_amp_m=0.0, drift_amp_m=0.0, drift_rot_rad=0.0,
                   latency_s=0.0, drop_prob=0.0, scale_range=(1.0, 1.0), bone_jitter=0.0, pose_jitter_rad=0.0,
                   angle_noise_rad=0.0)

    def glove_config(self, seed: int) -> SyntheticGloveConfig:
        rng = np.random.default_rng([seed, 77])
        lo, hi = self.scale_range
        return SyntheticGloveConfig(
            seed=seed, rate_hz=self.rate_hz, source="synthetic_operator", tremor_amp_m=self.tremor_amp_m,
            finger_tremor_amp_m=self.finger_tremor_amp_m, drift_amp_m=self.drift_amp_m,
            drift_rot_rad=self.drift_rot_rad, latency_s=self.latency_s, drop_prob=self.drop_prob,
            scale=float(rng.uniform(lo, hi)) if hi > lo else float(lo), bone_jitter=self.bone_jitter,
            pose_jitter_rad=self.pose_jitter_rad, angle_noise_rad=self.angle_noise_rad,
            wrist_origin_m=self.wrist_origin_m)


class OperatorGlove(SyntheticSource):
    """A SyntheticSource whose joint angles follow an intent trajectory h(t) instead of a gesture script.

    `times` (N,) and `angles` (N, 20): the noise-free human joint angles, linearly interpolated between samples
    (held before the first and after the last); the adapter adds its per-trial pose offset, tremor, drift, noise,
    hand-size mismatch, latency and drops on top, exactly as for its scripted gestures.
    """

    def __init__(self, times: np.ndarray, angles: np.ndarray, config: SyntheticGloveConfig,
                 wrist_motion: str = "palm_up", loop: bool = False) -> None:
        self._loop = loop  # start the trajectory over after its last sample (the app's demo operator)
        self._times = np.asarray(times, dtype=np.float64)
        self._angles = np.asarray(angles, dtype=np.float64)
        if self._angles.shape != (len(self._times), NUM_JOINTS):
            raise ValueError(f"angles must be ({len(self._times)}, {NUM_JOINTS}), got {self._angles.shape}")
        duration = max(float(self._times[-1]), 1e-3) if len(self._times) else 1e-3
        super().__init__(GloveScript((("open", duration),), wrist_motion=wrist_motion), config)

    @property
    def cycle_s(self) -> float:
        """The trajectory's length (s): with `loop`, the period after which the hand is where it started."""
        return float(self._times[-1]) if len(self._times) else 0.0

    def joint_angles(self, t: float) -> np.ndarray:
        ts, a = self._times, self._angles
        if self._loop and len(ts) and ts[-1] > 0:
            t = t % float(ts[-1])
        q = np.array([np.interp(t, ts, a[:, j]) for j in range(NUM_JOINTS)])
        return q + self._pose_offsets[0]


def intent_path(q_start: np.ndarray, q_goal: np.ndarray, hold_start_s: float, episode_s: float, gain: float = 0.5,
                max_step_rad: float = 0.1, dt: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Times (N,) and intended robot targets (N, 16): hold q_start for hold_start_s, then `expert_segment`."""
    times, path = expert_segment(q_start, q_goal, hold_start_s, episode_s, gain, max_step_rad, dt)
    q0 = np.asarray(q_start, dtype=float)
    return np.concatenate([[0.0, hold_start_s], times]), np.concatenate([q0[None], q0[None], path.reshape(-1, len(q0))])


def expert_segment(q_from: np.ndarray, q_goal: np.ndarray, t0: float, t_end: float, gain: float = 0.5,
                   max_step_rad: float = 0.1, dt: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """The ScriptedExpert's update rule, open loop: q <- q + clip(gain (q_goal - q), ±max_step) each dt from t0,
    until it settles (2 mrad) or t_end. Times (N,) after t0 and targets (N, 16); N = 0 when already settled."""
    times, path, q, t = [], [], np.asarray(q_from, dtype=float).copy(), t0
    while np.abs(q_goal - q).max() > 2e-3 and t < t_end:
        q = np.clip(q + np.clip(gain * (q_goal - q), -max_step_rad, max_step_rad), HAND_Q_LOWER, HAND_Q_UPPER)
        t += dt
        times.append(t)
        path.append(q.copy())
    return np.array(times, dtype=float), np.array(path, dtype=float)


def task_demo_glove(q_start: np.ndarray, q_goal: np.ndarray, seed: int = 0, rate_hz: float = 60.0,
                    inverse: InverseRetargeter | None = None, hold_s: float = 1.5,
                    keyframes: int = 16) -> OperatorGlove:
    """The app's synthetic operator for a task (`dexgen run`'s default script "task"): the evaluation's operator
    (`dexgen eval tasks`: the ScriptedExpert's intent through the inverse retargeter and the glove's imperfections)
    going from the start grasp's to the target grasp's targets, holding there, and back the same way, over and over.
    Only `keyframes` poses of the way there are inverse-retargeted (~65 ms each here); the glove interpolates."""
    times, path = intent_path(np.asarray(q_start, float), np.asarray(q_goal, float), hold_s, episode_s=8.0)
    keep = np.unique(np.round(np.linspace(0, len(path) - 1, min(keyframes, len(path)))).astype(int))
    times, path = times[keep], path[keep]
    there = (inverse or InverseRetargeter()).trajectory(path)
    end = times[-1] + hold_s  # hold the target grasp, then retrace the way back and hold the start again
    times = np.concatenate([times, end + (times[-1] - times[::-1])])
    angles = np.concatenate([there, there[::-1]])
    glove_cfg = dataclasses.replace(OperatorConfig(rate_hz=rate_hz).glove_config(seed), source="synthetic:task")
    return OperatorGlove(times, angles, glove_cfg, wrist_motion="palm_up", loop=True)
