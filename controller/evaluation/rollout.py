"""Shared machinery of the simulated evaluations: suboptimal experts, one trial raw or through DexGen, the pool.

A trial runs the Anygrasp-to-Anygrasp task with a (suboptimal) expert. Raw: its joint targets go straight to the
hand. Assisted: they become the teleop-like command — FK keypoint offsets from the current keypoints — that guides
DexGen's sampling at strength α; DexGen's inverse dynamics gives the targets.
"""
from __future__ import annotations

import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Protocol

import numpy as np


@dataclass
class RolloutSettings:
    """What every evaluation here shares: the DexGen settings, the expert, the task variant, caches, processes."""

    ddim_steps: int = 10
    checkpoint: str = ""  # "" = the shipped default checkpoint
    expert: str = "scripted"  # "scripted" or a folder with a trained ExpertPolicy (dexgen expert train)
    wrist_orientation: str = "random"  # random | palm_up | tilted (AnygraspConfig.wrist.orientation)
    domain_randomization: bool = True
    grasp_cache_dir: str = "data/grasps"  # <object>.npz reused, or generated (and saved here) on first use
    workers: int = 2
    # Guide by the command as the hand would execute it this step (limited to the task's ±action_scale_rad around
    # the current targets, as the raw condition is), instead of the command's full, unreachable offset.
    command_step_limit: bool = False
    # What the command's keypoint offsets are measured from: "keypoints" (the measured keypoints now) or "targets"
    # (FK of the joint targets now applied). A held object stops the fingers short of their targets, so measured
    # from the keypoints the offset carries that standing gap as if it were motion the command asked for.
    command_reference: str = "keypoints"
    # Low-pass the command DexGen is guided by: each step the guidance target moves (1 - command_filter) of the way
    # from its last value to the new command (0 = off). Noise that is new each step averages out; intent that
    # persists over steps stays. The `filtered` reference runs the same filter on the raw command, without DexGen.
    command_filter: float = 0.0


class SuboptimalExpert(Protocol):
    def act(self, obs: np.ndarray, goal: np.ndarray, current_target: np.ndarray) -> np.ndarray:
        """(288,) proprioception, (25,) goal features, (16,) targets now applied -> (16,) commanded joint targets."""
        ...


class PlainExpert:
    """π_exp itself (the command of the α = 0 runs, where DexGen ignores it)."""

    def __init__(self, expert) -> None:
        self.expert = expert

    def act(self, obs: np.ndarray, goal: np.ndarray, current_target: np.ndarray) -> np.ndarray:
        return self.expert.act(obs, goal)


class HoldStill:
    """The *hold* reference: keep the joint targets now applied, whatever the task asks (no command at all)."""

    def act(self, obs: np.ndarray, goal: np.ndarray, current_target: np.ndarray) -> np.ndarray:
        return np.array(current_target, dtype=float)


class NoisyExpert:
    """π_noisy = π_exp + U(−a, a): uniform noise of half-width a (rad) on every joint target, drawn each step."""

    def __init__(self, expert, a_rad: float, rng: np.random.Generator) -> None:
        self.expert, self.a, self.rng = expert, float(a_rad), rng

    def act(self, obs: np.ndarray, goal: np.ndarray, current_target: np.ndarray) -> np.ndarray:
        return self.expert.act(obs, goal) + self.rng.uniform(-self.a, self.a, size=16)


class SlowExpert:
    """π_slow = U(0, a)·π_exp read on the expert's step: q̃ ← q̃ + u (π_exp(s) − q̃), one u ~ U(0, a) per step.

    The paper scales the expert's (relative) action; our experts output absolute joint targets, so the scaled thing is
    their change of the joint targets this step. a = 0 never moves the targets; a = 1 moves them at half speed on
    average (E[u] = a/2); a > 1 can overshoot the expert's step.
    """

    def __init__(self, expert, a: float, rng: np.random.Generator) -> None:
        self.expert, self.a, self.rng = expert, float(a), rng

    def act(self, obs: np.ndarray, goal: np.ndarray, current_target: np.ndarray) -> np.ndarray:
        target = self.expert.act(obs, goal)
        u = self.rng.uniform(0.0, self.a) if self.a > 0 else 0.0
        return current_target + u * (target - current_target)


SUBOPTIMAL_KINDS: dict[str, type] = {"noisy": NoisyExpert, "slow": SlowExpert}


def make_suboptimal(kind: str, expert, a: float, rng: np.random.Generator) -> SuboptimalExpert:
    try:
        return SUBOPTIMAL_KINDS[kind](expert, a, rng)
    except KeyError:
        raise ValueError(f"unknown suboptimal expert {kind!r}; known: {sorted(SUBOPTIMAL_KINDS)}") from None


def load_expert(expert: str, object_name: str):
    """"scripted" -> ScriptedExpert(object_name); else a folder with a trained ExpertPolicy (dexgen expert train)."""
    from controller.experts.policy import ExpertPolicy, ScriptedExpert

    return ScriptedExpert(object_name) if expert == "scripted" else ExpertPolicy.load(expert)


def grasp_cache(object_name: str, cache_dir: str | Path, seed: int):
    """`<cache_dir>/<object>.npz`, generated, hold-filtered and saved there on first use."""
    from controller.experts.policy import default_cache
    from controller.grasps import GraspCache

    path = Path(cache_dir) / f"{object_name}.npz"
    if path.is_file():
        return GraspCache.load(path)
    return default_cache(object_name, seed, save_dir=cache_dir)


def task_config(object_name: str, episode_len_s: float, domain_randomization: bool, wrist_orientation: str,
                seed: int):
    from controller.experts.anygrasp_env import AnygraspConfig, WristConfig

    return AnygraspConfig(object_name=object_name, episode_len_s=episode_len_s,
                          domain_randomization=domain_randomization, seed=seed,
                          wrist=WristConfig(orientation=wrist_orientation))


COMMAND_REFERENCES: tuple[str, ...] = ("keypoints", "targets")


def run_trial(task, expert: SuboptimalExpert, policy, alpha: float | None, ddim_steps: int,
              max_steps: int | None = None, command_step_limit: bool = False,
              command_reference: str = "keypoints", command_filter: float = 0.0,
              filter_raw: bool = False) -> dict:
    """Reset `task` (its rng decides the start) and run until a drop, the task's time limit or max_steps.

    alpha None = raw: the expert's targets go to the hand; else through DexGen at guidance strength alpha.
    command_filter (0 <= f < 1): the exponential filter on the command DexGen is guided by (and, with filter_raw,
    on the raw command too).
    """
    from controller.experts.anygrasp_env import goal_features
    from controller.model import command_keypoint_offsets

    if command_reference not in COMMAND_REFERENCES:
        raise ValueError(f"command_reference must be one of {COMMAND_REFERENCES}, got {command_reference!r}")
    if not 0.0 <= command_filter < 1.0:
        raise ValueError(f"command_filter must be in [0, 1), got {command_filter}")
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
            filtered = command if filtered is None else command_filter * filtered + (1.0 - command_filter) * command
            command = filtered
        kp_before = world.keypoints()
        if alpha is not None:
            if command_step_limit:
                step = task.cfg.action_scale_rad
                command = np.clip(command, world.hand_target - step, world.hand_target + step)
            reference = kp_before if command_reference == "keypoints" else world.kinematics.keypoints(world.hand_target)
            dx_in = command_keypoint_offsets(command, reference)
            q, dx = policy.act(obs, "default", dx_in, guidance_strength=alpha, ddim_steps=ddim_steps)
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
            "goals": task.goals_reached, "wall_s": time.perf_counter() - t0,
            "correction_m": float(np.mean(correction)) if correction else 0.0,
            "id_error_m": float(np.mean(id_error)) if id_error else 0.0,
            "sampled_motion_m": float(np.mean(sampled)) if sampled else 0.0}


def run_pool(init: Callable, initargs: tuple, job: Callable, jobs: Iterable, workers: int, desc: str,
             progress: bool = True) -> list:
    """Every job through `job` in `workers` spawned processes (each set up once by `init(*initargs)`), any order."""
    from tqdm import tqdm

    jobs = list(jobs)
    ctx = mp.get_context("spawn")
    with ctx.Pool(max(1, workers), initializer=init, initargs=initargs) as pool:
        return list(tqdm(pool.imap_unordered(job, jobs), total=len(jobs), desc=desc, disable=not progress))


def init_torch_worker() -> None:
    """One thread per worker process: the workers are the parallelism (and DexGen is fastest at batch 1 on 1 thread)."""
    import torch

    torch.set_num_threads(1)
