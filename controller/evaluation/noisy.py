"""The paper's noisy-expert experiment: π_exp + U(−a, a) on Anygrasp-to-Anygrasp, raw vs through DexGen.

Raw: the noisy joint targets go straight to the hand. Assisted: they become the teleop-like command — FK keypoint
offsets from the current keypoints — that guides DexGen's sampling; DexGen's inverse dynamics gives the targets.
Both conditions of an episode share its seed: the same start grasp, wrist motion, domain randomization and noise
draws (the draws stay in step; the trajectories diverge as the actions do).
"""
from __future__ import annotations

import dataclasses
import logging
import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


@dataclass
class NoisyEvalConfig:
    """One noisy-expert evaluation: object, noise level a, episodes, the DexGen settings, the expert."""

    object_name: str = "cube_large"
    noise_rad: float = 0.3  # a: uniform noise U(-a, a) added to every joint target of the expert, each step
    episodes: int = 20
    episode_len_s: float = 60.0  # cap: an episode that never drops counts this long
    seed: int = 0
    guidance_strengths: tuple[float, ...] = (0.05,)  # α values to run assisted episodes at
    ddim_steps: int = 10
    checkpoint: str = ""  # "" = the shipped default checkpoint
    expert: str = "scripted"  # "scripted" or a folder with a trained ExpertPolicy (dexgen expert train)
    wrist_orientation: str = "random"  # random | palm_up | tilted (AnygraspConfig.wrist.orientation)
    domain_randomization: bool = True
    grasp_cache_dir: str = "data/grasps"  # <object>.npz reused, or generated (and saved here) on first use
    workers: int = 2


_WORKER: dict = {}


def _init_worker(cfg: NoisyEvalConfig) -> None:
    import torch

    torch.set_num_threads(1)
    from controller.experts.policy import ExpertPolicy, ScriptedExpert
    from controller.model import load_policy
    from controller.model.checkpoint import DEFAULT_CHECKPOINT_DIR

    _WORKER["cfg"] = cfg
    _WORKER["policy"] = load_policy(cfg.checkpoint or DEFAULT_CHECKPOINT_DIR, seed=cfg.seed)
    _WORKER["expert"] = (ScriptedExpert(cfg.object_name) if cfg.expert == "scripted"
                         else ExpertPolicy.load(cfg.expert))
    _WORKER["cache"] = _grasp_cache(cfg)


def _grasp_cache(cfg: NoisyEvalConfig):
    """`<grasp_cache_dir>/<object>.npz`, generated, hold-filtered and saved there on first use."""
    from controller.experts.policy import default_cache
    from controller.grasps import GraspCache

    path = Path(cfg.grasp_cache_dir) / f"{cfg.object_name}.npz"
    if path.is_file():
        return GraspCache.load(path)
    return default_cache(cfg.object_name, cfg.seed, save_dir=cfg.grasp_cache_dir)


def _task_config(cfg: NoisyEvalConfig, episode: int):
    from controller.experts.anygrasp_env import AnygraspConfig, WristConfig

    return AnygraspConfig(object_name=cfg.object_name, episode_len_s=cfg.episode_len_s,
                          domain_randomization=cfg.domain_randomization, seed=cfg.seed + episode,
                          wrist=WristConfig(orientation=cfg.wrist_orientation))


def run_episode(episode: int, alpha: float | None) -> dict:
    """One episode; alpha None = raw noisy expert, else through DexGen at guidance strength alpha."""
    from controller.experts.anygrasp_env import AnygraspTask, goal_features
    from controller.model import command_keypoint_offsets

    cfg, policy, expert = _WORKER["cfg"], _WORKER["policy"], _WORKER["expert"]
    task = AnygraspTask(_task_config(cfg, episode), _WORKER["cache"], seed=cfg.seed + episode)
    noise_rng = np.random.default_rng([cfg.seed, episode, 7])
    policy.reseed(cfg.seed + episode)
    task.reset()
    t0 = time.perf_counter()
    correction = []
    while True:
        world = task.world
        obs = world.history.flat()
        pos, quat = world.object_pose_in_hand()
        targets = expert.act(obs, goal_features(obs, pos, quat, *task.goal))
        noisy = targets + noise_rng.uniform(-cfg.noise_rad, cfg.noise_rad, size=16)
        if alpha is not None:
            dx_in = command_keypoint_offsets(noisy, world.keypoints())
            q, dx = policy.act(obs, "default", dx_in, guidance_strength=alpha, ddim_steps=cfg.ddim_steps)
            correction.append(float(np.linalg.norm(dx - dx_in, axis=-1).mean()))
        else:
            q = noisy
        info = task.step_targets(q)
        if info.dropped or info.timeout:
            break
    return {"episode": episode, "alpha": alpha, "duration_s": task.steps * task.cfg.control_dt_s,
            "dropped": bool(info.dropped), "goals": task.goals_reached, "wall_s": time.perf_counter() - t0,
            "correction_m": float(np.mean(correction)) if correction else 0.0}


def _run_job(job: tuple[int, float | None]) -> dict:
    return run_episode(*job)


def run_noisy_eval(cfg: NoisyEvalConfig, progress: bool = True) -> dict:
    """Every episode raw and at each α; the headline ratio is at the best α (mean duration assisted / raw)."""
    from tqdm import tqdm

    _grasp_cache(cfg)  # build the cache once here, not in every worker
    jobs = [(e, None) for e in range(cfg.episodes)] + [(e, a) for a in cfg.guidance_strengths
                                                       for e in range(cfg.episodes)]
    t0 = time.perf_counter()
    results = []
    ctx = mp.get_context("spawn")
    with ctx.Pool(max(1, cfg.workers), initializer=_init_worker, initargs=(cfg,)) as pool:
        for r in tqdm(pool.imap_unordered(_run_job, jobs), total=len(jobs), desc="eval noisy", disable=not progress):
            results.append(r)
    raw = [r for r in results if r["alpha"] is None]
    raw_mean = float(np.mean([r["duration_s"] for r in raw]))
    per_alpha = {}
    for a in cfg.guidance_strengths:
        rows = [r for r in results if r["alpha"] == a]
        d = float(np.mean([r["duration_s"] for r in rows]))
        per_alpha[str(a)] = {
            "assisted_duration_s": d, "ratio": d / raw_mean if raw_mean > 0 else float("inf"),
            "drop_rate": float(np.mean([r["dropped"] for r in rows])),
            "goals_per_episode": float(np.mean([r["goals"] for r in rows])),
            "correction_mm": 1e3 * float(np.mean([r["correction_m"] for r in rows])),
        }
    best = max(per_alpha, key=lambda a: per_alpha[a]["assisted_duration_s"])
    return {
        "raw_duration_s": raw_mean,
        "assisted_duration_s": per_alpha[best]["assisted_duration_s"],
        "ratio": per_alpha[best]["ratio"],
        "best_guidance_strength": float(best),
        "raw_drop_rate": float(np.mean([r["dropped"] for r in raw])),
        "raw_goals_per_episode": float(np.mean([r["goals"] for r in raw])),
        "per_alpha": per_alpha,
        "config": dataclasses.asdict(cfg),
        "wall_s": time.perf_counter() - t0,
        "episodes": sorted(results, key=lambda r: (r["alpha"] is not None, r["alpha"] or 0, r["episode"])),
    }
