"""The synthetic glove: scripted gestures and wrist motions with tremor, drift, latency, drops and hand-size mismatch."""
from __future__ import annotations

import dataclasses
import math
from typing import Iterator

import numpy as np

from controller.world.transforms import matrix_to_quat, rotation_exp
from teleop_app.glove.base import GloveSource
from teleop_app.glove.frame import GloveFrame
from teleop_app.glove.gestures import GESTURES
from teleop_app.glove.hand_model import FINGER_KEYPOINTS, FINGERS, HandModel
from teleop_app.glove.wrist_motions import WRIST_MOTIONS

# Independent random streams per imperfection, so switching one off leaves the others unchanged for a seed.
_STREAM_TREMOR, _STREAM_DRIFT, _STREAM_POSE, _STREAM_BONES, _STREAM_FRAME = range(1, 6)
_TREMOR_COMPONENTS = 6  # sinusoids per axis: a narrow-band, non-periodic-looking signal
_DRIFT_COMPONENTS = 3


@dataclasses.dataclass
class SyntheticGloveConfig:
    """Sampling and imperfections of the synthetic operator; the defaults are a calm adult with a good tracker."""

    seed: int = 0
    rate_hz: float = 60.0
    source: str = "synthetic"
    tremor_amp_m: float = 0.001  # physiological tremor of the wrist, per-axis amplitude (= √2·RMS)
    tremor_band_hz: tuple[float, float] = (8.0, 12.0)
    finger_tremor_amp_m: float = 0.0005  # fingertip tremor relative to the wrist, fading toward the finger base
    drift_amp_m: float = 0.005  # slow tracker drift of the wrist position, per axis
    drift_rot_rad: float = 0.02  # slow drift of the wrist orientation, per axis
    drift_band_hz: tuple[float, float] = (0.01, 0.05)
    latency_s: float = 0.0  # a frame captured at t is delivered at t + latency (its t_s stays the capture time)
    drop_prob: float = 0.0  # each frame is lost independently with this probability (seq still counts it)
    scale: float = 1.0  # operator hand size versus the average model
    bone_jitter: float = 0.0  # std of per-bone relative length errors (individual proportions)
    pose_jitter_rad: float = 0.03  # each gesture is performed a little differently every time
    angle_noise_rad: float = 0.0  # per-frame white sensor noise on the joint angles
    wrist_origin_m: tuple[float, float, float] = (0.45, 0.0, 0.30)  # world position the wrist motions move around


@dataclasses.dataclass(frozen=True)
class GloveScript:
    """What the operator does: gestures held for durations (blended smoothly) while the wrist follows one motion."""

    steps: tuple[tuple[str, float], ...]
    wrist_motion: str = "palm_down"
    blend_s: float = 0.4
    loop: bool = False  # after the last step: start over, or keep performing the last gesture

    def __post_init__(self) -> None:
        if not self.steps:
            raise ValueError("a glove script needs at least one (gesture, duration_s) step")
        for name, duration in self.steps:
            if name not in GESTURES:
                raise ValueError(f"unknown gesture {name!r}; known: {', '.join(sorted(GESTURES))}")
            if duration <= 0:
                raise ValueError(f"gesture {name!r} has non-positive duration {duration}")
        if self.wrist_motion not in WRIST_MOTIONS:
            raise ValueError(f"unknown wrist motion {self.wrist_motion!r}; known: {', '.join(sorted(WRIST_MOTIONS))}")

    @property
    def duration_s(self) -> float:
        return float(sum(d for _, d in self.steps))


def _min_jerk(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


class _SumOfSines:
    """Random-phase sinusoids with frequencies in a band, evaluable at any time (so frames can be made in any order)."""

    def __init__(self, rng: np.random.Generator, shape: tuple[int, ...], band_hz: tuple[float, float],
                 amplitude: float, components: int, zero_at_start: bool = False) -> None:
        self.freq = rng.uniform(band_hz[0], band_hz[1], size=shape + (components,))
        self.phase = rng.uniform(0.0, 2 * np.pi, size=shape + (components,))
        # Equal components with random phases: the sum has variance amplitude²/2 per axis, like one sine.
        self.amp = amplitude / math.sqrt(components)
        self.offset = np.sin(self.phase).sum(-1) * self.amp if zero_at_start else 0.0

    def __call__(self, t: float) -> np.ndarray:
        return np.sin(2 * np.pi * self.freq * t + self.phase).sum(-1) * self.amp - self.offset


class SyntheticSource(GloveSource):
    """A GloveSource that performs a script; frame k is captured at k / rate_hz after the first `next_frame` call."""

    def __init__(self, script: GloveScript, config: SyntheticGloveConfig | None = None) -> None:
        self.script = script
        self.config = cfg = config or SyntheticGloveConfig()
        if cfg.rate_hz <= 0:
            raise ValueError("rate_hz must be positive")
        if not 0.0 <= cfg.drop_prob < 1.0:
            raise ValueError("drop_prob must be in [0, 1)")

        def rng(stream: int) -> np.random.Generator:
            return np.random.default_rng([cfg.seed, stream])

        model = HandModel(scale=cfg.scale)
        if cfg.bone_jitter > 0:
            model = model.with_bone_jitter(rng(_STREAM_BONES), cfg.bone_jitter)
        self.hand_model = model
        r = rng(_STREAM_TREMOR)
        self._wrist_tremor = _SumOfSines(r, (3,), cfg.tremor_band_hz, cfg.tremor_amp_m, _TREMOR_COMPONENTS)
        self._finger_tremor = _SumOfSines(r, (len(FINGERS), 3), cfg.tremor_band_hz, cfg.finger_tremor_amp_m,
                                          _TREMOR_COMPONENTS)
        r = rng(_STREAM_DRIFT)
        self._drift_pos = _SumOfSines(r, (3,), cfg.drift_band_hz, cfg.drift_amp_m, _DRIFT_COMPONENTS, True)
        self._drift_rot = _SumOfSines(r, (3,), cfg.drift_band_hz, cfg.drift_rot_rad, _DRIFT_COMPONENTS, True)
        self._pose_offsets = rng(_STREAM_POSE).normal(0.0, cfg.pose_jitter_rad, size=(len(script.steps), 20))
        self._starts = np.concatenate([[0.0], np.cumsum([d for _, d in script.steps])])
        self._origin = np.asarray(cfg.wrist_origin_m, dtype=np.float64)
        self._t0: float | None = None
        self._last_seq = -1

    # -- the trajectory -------------------------------------------------------------------------------------

    def _step_pose(self, i: int, tau: float) -> np.ndarray:
        return GESTURES[self.script.steps[i][0]](tau) + self._pose_offsets[i]

    def joint_angles(self, t: float) -> np.ndarray:
        """Noise-free joint angles (20,) at script time t (s): the current step, blended in from the previous one."""
        total = float(self._starts[-1])
        n = len(self.script.steps)
        t = max(t, 0.0)
        first_pass = True
        if self.script.loop:
            first_pass = t < total
            t = t % total
        i = min(int(np.searchsorted(self._starts, t, side="right")) - 1, n - 1)
        tau = t - float(self._starts[i])
        q = self._step_pose(i, tau)
        # The very first step has nothing to blend from; after a loop the first one blends from the last.
        if tau < self.script.blend_s and (i > 0 or not first_pass):
            prev = i - 1 if i > 0 else n - 1
            w = _min_jerk(tau / self.script.blend_s)
            q = (1.0 - w) * self._step_pose(prev, tau + self.script.steps[prev][1]) + w * q
        return q

    def sample(self, t: float, seq: int = 0, t_s: float | None = None) -> GloveFrame:
        """The frame captured at script time t (drops not applied); `t_s` stamps it (default: t)."""
        cfg = self.config
        q = self.joint_angles(t)
        if cfg.angle_noise_rad > 0:
            noise = np.random.default_rng([cfg.seed, _STREAM_FRAME, seq, 1]).normal(0.0, cfg.angle_noise_rad, q.shape)
            q = q + noise
        kp = self.hand_model.forward(q)
        tremor = self._finger_tremor(t)
        for f, name in enumerate(FINGERS):
            # The finger's tremor grows along the chain: the base moves with the palm, the tip the most.
            kp[list(FINGER_KEYPOINTS[name])] += np.outer([0.25, 0.5, 0.75, 1.0], tremor[f])
        pos, rot = WRIST_MOTIONS[self.script.wrist_motion](t, self._origin)
        pos = pos + self._wrist_tremor(t) + self._drift_pos(t)
        rot = rot @ rotation_exp(self._drift_rot(t))
        return GloveFrame(
            t_s=t if t_s is None else t_s, seq=seq, source=cfg.source, keypoints=kp,
            wrist_pos=pos, wrist_quat=matrix_to_quat(rot), joint_angles=q,
        )

    def dropped(self, seq: int) -> bool:
        """Whether frame `seq` is lost; a pure function of (seed, seq) so any call pattern drops the same frames."""
        p = self.config.drop_prob
        return p > 0 and float(np.random.default_rng([self.config.seed, _STREAM_FRAME, seq, 0]).random()) < p

    # -- the GloveSource interface ----------------------------------------------------------------------------

    def next_frame(self, now_s: float) -> GloveFrame | None:
        """The newest frame delivered by `now_s` (captured ≤ now − latency) not returned yet; None if none/dropped."""
        if self._t0 is None:
            self._t0 = now_s  # the caller's clock anchors the script
        k = math.floor((now_s - self._t0 - self.config.latency_s) * self.config.rate_hz + 1e-9)
        if k <= self._last_seq:
            return None
        self._last_seq = k
        if self.dropped(k):
            return None
        t = k / self.config.rate_hz
        return self.sample(t, seq=k, t_s=self._t0 + t)

    def describe(self) -> str:
        script = self.config.source.partition(":")[2] or self.config.source
        return f"synthetic script {script!r}{' (loop)' if self.script.loop else ''}"

    def close(self) -> None:
        pass

    def frames(self, duration_s: float) -> Iterator[tuple[float, GloveFrame]]:
        """Offline: every frame captured in [0, duration_s), drops applied, as (delivery time, frame); t_s = script time."""
        n = int(round(duration_s * self.config.rate_hz))
        for k in range(n):
            if not self.dropped(k):
                t = k / self.config.rate_hz
                yield t + self.config.latency_s, self.sample(t, seq=k)
