"""One Anygrasp-to-Anygrasp trial with a (suboptimal) expert, raw or through DexGen, and the settings every
Anygrasp evaluation shares (`eval noisy`, `eval sim`).

Raw: the expert's targets go straight to the hand. Assisted: they become the teleop-like command — FK keypoint
offsets from the current keypoints — that guides DexGen's sampling at strength α; DexGen's inverse dynamics gives
the targets.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from controller.grasps.cache import SHIPPED_GRASP_DIR

from .suboptimal import SuboptimalExpert


@dataclass
class RolloutSettings:
    """What every evaluation here shares: the DexGen settings, the expert, the task variant, caches, processes."""

    ddim_steps: int = 10
    checkpoint: str = ""  # "" = the shipped default checkpoint
    # The policy's inference precision (controller.model.PRECISIONS), as the guidance node's `precision`: int8 must
    # score within the noise of fp32 here before it is used. motion_for_targets needs gradients: int8 goes with
    # command_motion="fk" only.
    precision: str = "fp32"
    expert: str = "scripted"  # "scripted", "mpc" (the MPC expert) or a folder with a trained ExpertPolicy
    wrist_orientation: str = "random"  # random | palm_up | tilted (AnygraspConfig.wrist.orientation)
    domain_randomization: bool = True
    # <object>.npz reused, or generated (and saved here) on first use; default: the caches committed with the code
    grasp_cache_dir: str = SHIPPED_GRASP_DIR
    workers: int = 2
    engine: str = "local"  # local: `workers` processes here; ray: one Ray task per episode (docs/evaluation.md)
    ray_address: str = ""  # engine ray: auto or HOST:PORT of a cluster; "": start Ray on this machine
    # Guide by the command as the hand would execute it this step (limited to the task's ±action_scale_rad around
    # the current targets, as the raw condition is), instead of the command's full, unreachable offset.
    command_step_limit: bool = False
    # What the command's keypoint offsets are measured from: "keypoints" (the measured keypoints now) or "targets"
    # (FK of the joint targets now applied). A held object stops the fingers short of their targets, so measured
    # from the keypoints the offset carries that standing gap as if it were motion the command asked for.
    command_reference: str = "keypoints"
    # Low-pass the command DexGen is guided by: each step the guidance target moves (1 - command_filter) of the way
    # from its last value (at the start: the targets the hand holds) to the new command (0 = off). Noise that is new
    # each step averages out; intent that persists over steps stays. The `filtered` reference runs the same filter
    # on the raw command, without DexGen.
    command_filter: float = 0.8
    # > 0: each keypoint's command offset is scaled down to at most this long (m), its direction kept: guidance asks
    # for motion of the size the data has, not for the whole (noisy, unreachable) offset at once.
    command_max_offset_m: float = 0.0
    # > 0: only the command's intent — FK(command) − FK(targets now applied) — is bounded to this length per keypoint;
    # the standing gap FK(targets) − keypoints (the grasp's squeeze) is kept whole.
    command_max_intent_m: float = 0.0
    # How α is spread over the DDIM steps (controller.model.sampling.GUIDANCE_SCHEDULES): "variance" (α Σ_t, the
    # paper's) or "constant" (α at every step, the last included).
    guidance_schedule: str = "variance"
    # "none" (∇Dist as it is: the pull grows with the distance to the command) or "unit" (∇/‖∇‖: a fixed α Σ_t metres
    # a step, α then in metres) — `controller.model.sampling.GUIDANCE_NORMS`.
    guidance_norm: str = "none"
    # How many of the prior's T future steps the command guides (0 = all); the later ones are left to the prior.
    command_horizon: int = 0
    # DexGen's mode label (controller.vocabulary.MODES): "default" or "precision_rotation" (the paper's screwdriver mode).
    mode: str = "default"
    # How the command becomes the keypoint motion DexGen is guided by: "fk" (FK(command) − the reference above, the
    # paper's offset) or "inverse_dynamics" (the motion whose inverse dynamics is the command,
    # `DexGenPolicy.motion_for_targets`: what the command's targets would make the fingers do, squeeze included).
    command_motion: str = "inverse_dynamics"
    # With command_motion="inverse_dynamics": add this fraction of the standing gap FK(targets now) − keypoints (the
    # grasp's squeeze, which the FK offset carries whole) to the command's motion.
    command_squeeze: float = 0.75
    # The defaults of these three were chosen on seeds 0–99 of `dexgen eval noisy` (docs/dexgen-diagnostics.md); the
    # paper's FK offset is command_motion="fk", command_filter=0, command_squeeze=0.


COMMAND_REFERENCES: tuple[str, ...] = ("keypoints", "targets")


def clip_offsets(dx: np.ndarray, max_m: float) -> np.ndarray:
    """Each keypoint offset (..., 3) scaled to at most max_m long, its direction kept."""
    norm = np.linalg.norm(dx, axis=-1, keepdims=True)
    return dx * np.minimum(1.0, max_m / np.maximum(norm, 1e-12))


def check_settings(s: RolloutSettings) -> None:
    """ValueError naming the first guidance-target setting that is out of range or does not go with the others."""
    from controller.model import check_command_motion
    from controller.model.policy import PRECISIONS
    from controller.model.sampling import check_guidance
    from controller.vocabulary import MODES

    if s.command_reference not in COMMAND_REFERENCES:
        raise ValueError(f"command_reference must be one of {COMMAND_REFERENCES}, got {s.command_reference!r}")
    check_command_motion(s.command_motion, s.command_squeeze)
    if s.precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {s.precision!r}")
    if s.precision == "int8" and s.command_motion != "fk":
        raise ValueError("precision int8 has no gradients for command_motion='inverse_dynamics': use "
                         "command_motion='fk' (with command_squeeze=0) or precision fp32 / bf16")
    if s.command_motion != "fk" and (s.command_reference != "keypoints" or s.command_max_intent_m > 0.0):
        raise ValueError("command_reference and command_max_intent_m shape the FK offset: use them with "
                         "command_motion='fk' only")
    if not 0.0 <= s.command_filter < 1.0:
        raise ValueError(f"command_filter must be in [0, 1), got {s.command_filter}")
    check_guidance(s.guidance_schedule, s.guidance_norm)
    if s.command_horizon < 0:  # its upper end, the checkpoint's T, is checked when the policy loads
        raise ValueError(f"command_horizon must be >= 0 (0 = all of the prior's steps), got {s.command_horizon}")
    if s.mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {s.mode!r}")


def rollout_policy(s: RolloutSettings, seed: int | None):
    """The DexGenPolicy of these settings: checkpoint, precision, guidance schedule / norm / command horizon."""
    from controller.model import load_policy
    from controller.model.checkpoint import DEFAULT_CHECKPOINT_DIR

    return load_policy(s.checkpoint or DEFAULT_CHECKPOINT_DIR, seed=seed, precision=s.precision,
                       guidance_schedule=s.guidance_schedule, guidance_norm=s.guidance_norm,
                       command_horizon=s.command_horizon)


def guidance_offsets(s: RolloutSettings, policy, world, obs: np.ndarray, command: np.ndarray,
                     keypoints: np.ndarray) -> np.ndarray:
    """The keypoint motion (T, K, 3) DexGen is guided by for this command, shaped by the settings' switches."""
    from controller.model import command_keypoint_offsets, command_motion

    reference = keypoints if s.command_reference == "keypoints" else world.kinematics.keypoints(world.hand_target)
    if s.command_motion == "fk":
        dx_in = command_keypoint_offsets(command, reference)
    else:
        dx_in = command_motion(policy, obs, command, keypoints, world.hand_target, s.command_motion,
                               s.command_squeeze)
    if s.command_max_intent_m > 0.0:
        squeeze = command_keypoint_offsets(world.hand_target, reference)
        dx_in = squeeze + clip_offsets(dx_in - squeeze, s.command_max_intent_m)
    if s.command_max_offset_m > 0.0:
        dx_in = clip_offsets(dx_in, s.command_max_offset_m)
    return dx_in


def run_trial(task, expert: SuboptimalExpert, policy, alpha: float | None, settings: RolloutSettings, *,
              max_steps: int | None = None, filter_raw: bool = False) -> dict:
    """Reset `task` (its rng decides the start) and run until a drop, the task's time limit or max_steps.

    Args:
        task: an AnygraspTask; expert: the command (`act(obs, goal, current_targets)`); policy: a DexGenPolicy
            (unused when raw).
        alpha: None = raw, the expert's targets go to the hand; else through DexGen at guidance strength alpha.
        settings: DDIM steps and how the command becomes the guidance target (`RolloutSettings`).
        filter_raw: run `settings.command_filter` on the raw command too (the `filtered` reference).
    Returns:
        duration_s, steps, dropped, goals, wall_s, start_redraws (start grasps that dropped while held still and were
        redrawn) and the per-step means correction_m, id_error_m, sampled_motion_m.
    """
    from controller.experts.anygrasp_env import goal_features

    check_settings(settings)
    s = settings
    ddim_steps, command_filter = s.ddim_steps, s.command_filter
    task.reset()
    filtered = None
    t0 = time.perf_counter()
    correction, id_error, sampled = [], [], []
    while True:
        world = task.world
        obs = world.history.flat()
        pos, quat = world.object_pose_in_hand()
        command = expert.act(obs, goal_features(obs, pos, quat, *task.goal), world.hand_target)
        if command_filter > 0.0 and (alpha is not None or filter_raw):
            # The filter starts from the targets the hand holds at the reset, not from the first (noisy) command.
            start = task.world.hand_target if filtered is None else filtered
            filtered = command_filter * start + (1.0 - command_filter) * command
            command = filtered
        kp_before = world.keypoints()
        if alpha is not None:
            if s.command_step_limit:
                step = task.cfg.action_scale_rad
                command = np.clip(command, world.hand_target - step, world.hand_target + step)
            dx_in = guidance_offsets(s, policy, world, obs, command, kp_before)
            q, dx = policy.act(obs, s.mode, dx_in, guidance_strength=alpha, ddim_steps=ddim_steps)
            correction.append(float(np.linalg.norm(dx - dx_in, axis=-1).mean()))
        else:
            q = command
        info = task.step_targets(q)
        if alpha is not None:  # closed-loop inverse dynamics: the keypoints' motion against the sampled Δx_1
            id_error.append(float(np.linalg.norm(world.keypoints() - kp_before - dx[0], axis=-1).mean()))
            sampled.append(float(np.linalg.norm(dx[0], axis=-1).mean()))
        if info.dropped or info.timeout or (max_steps is not None and task.steps >= max_steps):
            break
    return {"duration_s": task.steps * task.cfg.control_dt_s, "steps": task.steps, "dropped": bool(info.dropped),
            "goals": task.goals_reached, "wall_s": time.perf_counter() - t0, "start_redraws": task.start_redraws,
            "correction_m": float(np.mean(correction)) if correction else 0.0,
            "id_error_m": float(np.mean(id_error)) if id_error else 0.0,
            "sampled_motion_m": float(np.mean(sampled)) if sampled else 0.0}
