"""One Anygrasp-to-Anygrasp trial with a (suboptimal) expert, raw or through DexGen, and the settings every
Anygrasp evaluation shares (`eval noisy`, `eval sim`).

Raw: the expert's targets go straight to the hand. Assisted: they are the command of the app's guidance pipeline
(`controller.model.guidance`: the shaper, the command motion, guided sampling at strength α), the guidance node's
own; DexGen's inverse dynamics gives the targets.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from controller.experts.anygrasp_env import goal_features
from controller.grasps.cache import SHIPPED_GRASP_DIR
from controller.model.guidance import (
    CommandShaper,
    GuidanceSettings,
    check_settings_and_checkpoint,
    guided_action,
    load_guidance_policy,
)
from controller.model.guidance import check_settings as check_guidance_settings

from .suboptimal import SuboptimalExpert


@dataclass
class RolloutSettings:
    """What every Anygrasp evaluation here shares: the DexGen guidance settings (the app's `GuidanceSettings`), the
    expert, the task variant, caches, processes."""

    # The controller: checkpoint, precision, DDIM steps, mode and how the command guides DexGen. Its α is replaced
    # by each of the evaluation's `guidance_strengths`.
    guidance: GuidanceSettings = field(default_factory=GuidanceSettings)
    expert: str = "scripted"  # "scripted", "mpc" (the MPC expert) or a folder with a trained ExpertPolicy
    wrist_orientation: str = "random"  # random | palm_up | tilted (AnygraspConfig.wrist.orientation)
    domain_randomization: bool = True
    # <object>.npz reused, or generated (and saved here) on first use; default: the caches committed with the code
    grasp_cache_dir: str = SHIPPED_GRASP_DIR
    workers: int = 2
    engine: str = "local"  # local: `workers` processes here; ray: one Ray task per episode (docs/evaluation.md)
    ray_address: str = ""  # engine ray: auto or HOST:PORT of a cluster; "": start Ray on this machine


def check_settings(s: RolloutSettings) -> None:
    """ValueError naming the first guidance setting that is wrong, the checkpoint included: callers check before any
    worker starts."""
    check_settings_and_checkpoint(s.guidance)


def rollout_policy(s: RolloutSettings, seed: int | None):
    """The DexGenPolicy of these settings: checkpoint, precision, guidance schedule / norm / command horizon."""
    return load_guidance_policy(s.guidance, seed)


def run_trial(task, expert: SuboptimalExpert, policy, alpha: float | None, settings: RolloutSettings, *,
              max_steps: int | None = None, filter_raw: bool = False) -> dict:
    """Reset `task` (its rng decides the start) and run until a drop, the task's time limit or max_steps.

    Args:
        task: an AnygraspTask; expert: the command (`act(obs, goal, current_targets)`); policy: a DexGenPolicy
            (unused when raw).
        alpha: None = raw, the expert's targets go to the hand; else through DexGen at guidance strength alpha.
        settings: the guidance settings (`RolloutSettings.guidance`; its α is replaced by `alpha`).
        filter_raw: run `settings.guidance.command_filter` on the raw command (the `filtered` reference).
    Returns:
        duration_s, steps, dropped, goals, wall_s, start_redraws (start grasps that dropped while held still and were
        redrawn) and the per-step means correction_m, id_error_m, sampled_motion_m.
    """
    guidance = settings.guidance if alpha is None else dataclasses.replace(settings.guidance, guidance_strength=alpha)
    check_guidance_settings(guidance)
    shaper = CommandShaper()
    task.reset()
    t0 = time.perf_counter()
    correction, id_error, sampled = [], [], []
    while True:
        world = task.world
        obs = world.history.flat()
        pos, quat = world.object_pose_in_hand()
        command = expert.act(obs, goal_features(obs, pos, quat, *task.goal), world.hand_target)
        kp_before = world.keypoints()
        if alpha is not None:
            q, dx, dx_in = guided_action(policy, shaper, guidance, obs, kp_before, world.hand_target, command)
            correction.append(float(np.linalg.norm(dx - dx_in, axis=-1).mean()))
        elif filter_raw:  # the `filtered` reference: the command filter alone, without DexGen
            q = shaper.filter(command, world.hand_target, guidance.command_filter)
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
