"""The one guidance pipeline: its settings (`GuidanceSettings`), the stateful command shaper and the function from
(proprioception history, command, settings) to a guided action. The app's guidance node and every evaluation run
these, so the controller an operator gets is the one whose figures the evaluations print."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from controller.vocabulary import DEFAULT_COMMAND_FILTER, DEFAULT_COMMAND_MOTION, DEFAULT_GUIDANCE_STRENGTH, MODES

from .checkpoint import DEFAULT_CHECKPOINT_DIR, META_FILE, SCHEMA_VERSION, load_policy
from .command import COMMAND_MOTIONS, check_command_motion, command_keypoint_offsets, command_motion, fk_keypoints
from .policy import PRECISIONS
from .sampling import check_guidance

COMMAND_REFERENCES: tuple[str, ...] = ("keypoints", "targets")


@dataclass
class GuidanceSettings:
    """Everything that decides which action DexGen gives for a command: the checkpoint and how it is run, and how the
    command becomes the keypoint motion the sampling is guided by.

    The defaults are the setting the README's noisy-expert headline measures ("DexGen, chosen target, α = 0.2":
    the inverse-dynamics motion of the low-passed command plus 0.75 of the grasp's squeeze, chosen on seeds 0–99 of
    `dexgen eval noisy`, docs/dexgen-diagnostics.md). The paper's FK offset is command_motion="fk",
    command_filter=0, command_squeeze=0.
    """

    guidance_strength: float = DEFAULT_GUIDANCE_STRENGTH  # α (the console's α replaces it in the app)
    ddim_steps: int = 10
    mode: str = "default"  # controller.vocabulary.MODES: "default" or "precision_rotation" (the screwdriver mode)
    # The policy's inference precision (controller.model.PRECISIONS); int8 has no gradients, so it goes with
    # command_motion="fk" only.
    precision: str = "fp32"
    checkpoint: str = ""  # "" = the shipped controller/checkpoints/default
    # How the command becomes the keypoint motion DexGen is guided by: "fk" (FK(command) − the reference below, the
    # paper's offset) or "inverse_dynamics" (the motion whose inverse dynamics is the command,
    # `DexGenPolicy.motion_for_targets`: what the command's targets would make the fingers do).
    command_motion: str = DEFAULT_COMMAND_MOTION
    # With "inverse_dynamics": add this fraction of the standing gap FK(targets now) − keypoints (the grasp's squeeze,
    # which the FK offset carries whole) to the command's motion.
    command_squeeze: float = 0.75
    # Low-pass the command: each control step the guidance target moves (1 − command_filter) of the way from its last
    # value (at the start: the targets the hand holds) to the new command (0 = off). Noise that is new each step
    # averages out; intent that persists over steps stays.
    command_filter: float = DEFAULT_COMMAND_FILTER
    # > 0: the (filtered) command is limited to ± this many rad around the joint targets now applied, the command as
    # the hand would execute it this step (the Anygrasp task's action scale is 0.1 rad).
    command_step_limit_rad: float = 0.0
    # With "fk": what the offset is measured from: "keypoints" (measured now) or "targets" (FK of the joint targets
    # now applied; a held object stops the fingers short of their targets, so from the keypoints the offset carries
    # that standing gap as if it were motion the command asked for).
    command_reference: str = "keypoints"
    # > 0: each keypoint's guidance offset is scaled down to at most this long (m), its direction kept.
    command_max_offset_m: float = 0.0
    # > 0, with "fk": only the command's intent FK(command) − FK(targets now) is bounded to this length per keypoint;
    # the standing gap FK(targets) − keypoints is kept whole.
    command_max_intent_m: float = 0.0
    # How α is spread over the DDIM steps (sampling.GUIDANCE_SCHEDULES): "variance" (α Σ_t, the paper's) or
    # "constant"; and whether the pull is normalized (sampling.GUIDANCE_NORMS): "none" or "unit" (α in metres).
    guidance_schedule: str = "variance"
    guidance_norm: str = "none"
    # How many of the prior's T future steps the command guides (0 = all); the later ones are left to the prior.
    command_horizon: int = 0

    def checkpoint_dir(self) -> Path:
        return Path(self.checkpoint) if self.checkpoint else DEFAULT_CHECKPOINT_DIR

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain JSON (what a controller action, a trial row and a recording header carry)."""
        return dataclasses.asdict(self)

    def with_command_target(self, motion: str) -> GuidanceSettings:
        """These settings guided by `motion` instead (the console's live switch): to "fk" the squeeze goes (the FK
        offset carries it whole); to "inverse_dynamics" the FK-only shaping goes and the squeeze is this object's
        if it was already the inverse-dynamics motion, else the default's."""
        if motion == self.command_motion:
            return self
        if motion == "fk":
            return dataclasses.replace(self, command_motion="fk", command_squeeze=0.0)
        if motion == "inverse_dynamics":
            return dataclasses.replace(self, command_motion=motion, command_squeeze=GuidanceSettings.command_squeeze,
                                       command_reference="keypoints", command_max_intent_m=0.0)
        raise ValueError(f"command_motion must be one of {COMMAND_MOTIONS}, got {motion!r}")


def check_settings(s: GuidanceSettings) -> None:
    """ValueError naming the first setting that is out of range or does not go with the others (no file read)."""
    if not isinstance(s.guidance_strength, (int, float)) or not np.isfinite(s.guidance_strength) \
            or s.guidance_strength < 0:
        raise ValueError(f"guidance_strength must be finite and >= 0, got {s.guidance_strength}")
    if not 1 <= int(s.ddim_steps):
        raise ValueError(f"ddim_steps must be >= 1, got {s.ddim_steps}")
    if s.mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {s.mode!r}")
    if s.precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {s.precision!r}")
    check_command_motion(s.command_motion, s.command_squeeze)
    if s.precision == "int8" and s.command_motion != "fk":
        raise ValueError("precision int8 has no gradients for command_motion='inverse_dynamics': use "
                         "command_motion='fk' (with command_squeeze=0) or precision fp32 / bf16")
    if s.command_reference not in COMMAND_REFERENCES:
        raise ValueError(f"command_reference must be one of {COMMAND_REFERENCES}, got {s.command_reference!r}")
    if s.command_motion != "fk" and (s.command_reference != "keypoints" or s.command_max_intent_m > 0.0):
        raise ValueError("command_reference and command_max_intent_m shape the FK offset: use them with "
                         "command_motion='fk' only")
    if not 0.0 <= s.command_filter < 1.0:
        raise ValueError(f"command_filter must be in [0, 1), got {s.command_filter}")
    for name in ("command_step_limit_rad", "command_max_offset_m", "command_max_intent_m"):
        if not getattr(s, name) >= 0.0:
            raise ValueError(f"{name} must be >= 0 (0 = off), got {getattr(s, name)}")
    check_guidance(s.guidance_schedule, s.guidance_norm)
    if s.command_horizon < 0:
        raise ValueError(f"command_horizon must be >= 0 (0 = all of the prior's steps), got {s.command_horizon}")


def check_settings_and_checkpoint(s: GuidanceSettings) -> None:
    """check_settings, then the checkpoint: its folder, metadata and weights are there and its horizon T holds
    command_horizon. Callers run it before any worker starts, so a wrong path ends the run at once with this line."""
    check_settings(s)
    d = s.checkpoint_dir()
    meta_path = d / META_FILE
    if not meta_path.is_file():
        raise ValueError(f"checkpoint {str(d)!r}: no {META_FILE} there (a folder from `dexgen export` or "
                         "`dexgen train`; \"\" = the shipped one)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"checkpoint {str(d)!r}: unreadable {META_FILE} ({exc})") from None
    if meta.get("schema_version") != SCHEMA_VERSION or meta.get("kind") != "dexgen":
        raise ValueError(f"checkpoint {str(d)!r}: unsupported (schema {meta.get('schema_version')}, expected "
                         f"{SCHEMA_VERSION})")
    weights = (meta.get("files") or {}).get("weights")
    if not weights or not (d / weights).is_file():
        raise ValueError(f"checkpoint {str(d)!r}: its weights file {weights!r} is missing")
    horizon = int((meta.get("config") or {}).get("horizon", 0))
    if horizon and s.command_horizon > horizon:
        raise ValueError(f"command_horizon {s.command_horizon} exceeds the checkpoint's horizon T = {horizon}")


def load_guidance_policy(s: GuidanceSettings, seed: int | None):
    """The DexGenPolicy of these settings: checkpoint, precision, guidance schedule / norm / command horizon."""
    return load_policy(s.checkpoint_dir(), seed=seed, precision=s.precision, guidance_schedule=s.guidance_schedule,
                       guidance_norm=s.guidance_norm, command_horizon=s.command_horizon)


def clip_offsets(dx: np.ndarray, max_m: float) -> np.ndarray:
    """Each keypoint offset (..., 3) scaled to at most max_m long, its direction kept."""
    norm = np.linalg.norm(dx, axis=-1, keepdims=True)
    return dx * np.minimum(1.0, max_m / np.maximum(norm, 1e-12))


class CommandShaper:
    """The command's state across control steps: the low-pass filter's last value. One per episode (or per stream of
    commands); `reset()` when the stream starts afresh, so the filter starts from the targets the hand holds."""

    def __init__(self) -> None:
        self._filtered: np.ndarray | None = None

    def reset(self) -> None:
        self._filtered = None

    def filter(self, command: np.ndarray, hand_target: np.ndarray, command_filter: float) -> np.ndarray:
        """The command low-passed (command_filter 0: as it is); the first one moves from hand_target."""
        if command_filter <= 0.0:
            return command
        start = hand_target if self._filtered is None else self._filtered
        self._filtered = command_filter * start + (1.0 - command_filter) * command
        return self._filtered


def guidance_offsets(policy, s: GuidanceSettings, state: np.ndarray, command: np.ndarray, keypoints: np.ndarray,
                     hand_target: np.ndarray) -> np.ndarray:
    """The keypoint motion (T, K, 3) DexGen is guided by for a (shaped) command: the step limit, the command motion
    and the offset clips of the settings."""
    if s.command_step_limit_rad > 0.0:
        step = s.command_step_limit_rad
        command = np.clip(command, hand_target - step, hand_target + step)
    if s.command_motion == "fk" and s.command_reference == "targets":
        reference = fk_keypoints(hand_target)
    else:
        reference = keypoints
    dx_in = command_motion(policy, state, command, reference, hand_target, s.command_motion, s.command_squeeze)
    if s.command_max_intent_m > 0.0:
        squeeze = command_keypoint_offsets(hand_target, reference, horizon=dx_in.shape[0])
        dx_in = squeeze + clip_offsets(dx_in - squeeze, s.command_max_intent_m)
    if s.command_max_offset_m > 0.0:
        dx_in = clip_offsets(dx_in, s.command_max_offset_m)
    return dx_in


class GuidedAction(NamedTuple):
    hand_q_target: np.ndarray  # q̃ (16,), the joint targets to apply
    keypoint_offsets: np.ndarray  # the sampled Δx (T, K, 3)
    input_offsets: np.ndarray  # the guidance target Δx_input (T, K, 3)


def guided_action(policy, shaper: CommandShaper, s: GuidanceSettings, state: np.ndarray, keypoints: np.ndarray,
                  hand_target: np.ndarray, command: np.ndarray) -> GuidedAction:
    """One control step of DexGen: the command shaped (filter, step limit, motion, clips) and sampled at α.

    Args:
        policy: the DexGenPolicy (`load_guidance_policy(s, seed)`); shaper: this stream's CommandShaper.
        s: the settings in force; state: the proprioception history (288,); keypoints: the measured keypoints (K, 3);
            hand_target: the joint targets the hand holds now (16,); command: the command's joint targets (16,).
    Raises:
        ValueError: what the policy refuses (shapes, non-finite values, an unknown mode).
    """
    shaped = shaper.filter(command, hand_target, s.command_filter)
    dx_in = guidance_offsets(policy, s, state, shaped, keypoints, hand_target)
    q, dx = policy.act(state, s.mode, dx_in, guidance_strength=s.guidance_strength, ddim_steps=s.ddim_steps)
    return GuidedAction(q, dx, dx_in)
