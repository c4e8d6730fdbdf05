"""The paper's noisy-expert experiment: π_exp + U(−a, a) on Anygrasp-to-Anygrasp, raw vs through DexGen.

Raw: the noisy joint targets go straight to the hand. Assisted: they become the teleop-like command — FK keypoint
offsets from the current keypoints — that guides DexGen's sampling; DexGen's inverse dynamics gives the targets.
Both conditions of an episode share its seed: the same start grasp, wrist motion, domain randomization and noise
draws (the draws stay in step; the trajectories diverge as the actions do).
"""
from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass

import numpy as np

from controller.experts.anygrasp_env import AnygraspTask
from controller.experts.loading import check_expert, grasp_cache, load_expert, task_config
from controller.process_local import ProcessLocal
from controller.ray_engine import check_engine
from controller.vocabulary import DEFAULT_GUIDANCE_STRENGTH
from teleop_app.overrides import apply_overrides

from .anygrasp_trial import RolloutSettings, check_settings, rollout_policy, run_trial
from .pool import init_torch_worker, run_pool
from .records import grasp_cache_digests, ratio_ci
from .suboptimal import HoldStill, NoisyExpert, PlainExpert

log = logging.getLogger(__name__)


@dataclass
class NoisyEvalConfig(RolloutSettings):
    """One noisy-expert evaluation: object, noise level a, episodes, the DexGen settings, the expert."""

    object_name: str = "cube_large"
    noise_rad: float = 0.3  # a: uniform noise U(-a, a) added to every joint target of the expert, each step
    episodes: int = 20
    episode_len_s: float = 60.0  # cap: an episode that never drops counts this long
    seed: int = 0
    guidance_strengths: tuple[float, ...] = (DEFAULT_GUIDANCE_STRENGTH,)  # α values to run assisted episodes at
    # The headline α, chosen beforehand on other seeds; None: the best α of this run (chosen on the seeds it reports).
    headline_alpha: float | None = None
    # Raw reference conditions run beside the assisted ones: the clean expert, the noisy expert, hold still, and the
    # noisy expert through the command filter alone (what the filter gives without DexGen).
    references: tuple[str, ...] = ("expert", "noisy", "hold", "filtered")
    # AnygraspConfig overrides for every episode, as `eval diagnose` has them: the yardstick's randomization, e.g.
    # ["randomization.action_noise_std=0.005"] (the defaults are the yardstick's; a figure with any is another one)
    task: tuple[str, ...] = ()


WORKER: ProcessLocal[dict] = ProcessLocal("the eval noisy worker")  # cfg, policy, expert, cache


def init_worker(cfg: NoisyEvalConfig) -> None:
    init_torch_worker()
    WORKER.set({"cfg": cfg, "policy": rollout_policy(cfg, cfg.seed), "expert": load_expert(cfg.expert, cfg.object_name),
                "cache": _grasp_cache(cfg)})


def _grasp_cache(cfg: NoisyEvalConfig):
    return grasp_cache(cfg.object_name, cfg.grasp_cache_dir, cfg.seed)


def _task_config(cfg: NoisyEvalConfig, episode: int):
    base = task_config(cfg.object_name, cfg.episode_len_s, cfg.domain_randomization, cfg.wrist_orientation,
                       cfg.seed + episode)
    return apply_overrides(base, list(cfg.task))


# filtered: the noisy expert through command_filter alone (what the filter does without DexGen).
REFERENCES: tuple[str, ...] = ("expert", "noisy", "hold", "filtered")


def _command(kind: str, cfg: NoisyEvalConfig, episode: int):
    """The command of a condition: the noisy expert (also what DexGen is guided by), the clean one, or hold still."""
    if kind in ("noisy", "filtered"):
        return NoisyExpert(WORKER.value["expert"], cfg.noise_rad, np.random.default_rng([cfg.seed, episode, 7]))
    if kind == "expert":
        return PlainExpert(WORKER.value["expert"])
    if kind == "hold":
        return HoldStill()
    raise ValueError(f"unknown reference {kind!r}; known: {REFERENCES}")


def run_episode(episode: int, alpha: float | None, kind: str = "noisy") -> dict:
    """One episode; alpha None = the raw command of `kind`, else the noisy expert through DexGen at strength alpha."""
    w = WORKER.value
    cfg, policy = w["cfg"], w["policy"]
    task = AnygraspTask(_task_config(cfg, episode), w["cache"], seed=cfg.seed + episode)
    w["expert"].attach(task, seed=cfg.seed + episode)
    command = _command("noisy" if alpha is not None else kind, cfg, episode)
    policy.reseed(cfg.seed + episode)
    r = run_trial(task, command, policy, alpha, cfg, filter_raw=kind == "filtered")
    # A planning expert (MPC) reports its cost per control step; the others plan nothing.
    stats = getattr(w["expert"], "planning_stats", lambda: {"calls": 0})()
    r["expert_plan_ms"] = stats["plan_ms_p50"] if stats["calls"] else None
    return {"episode": episode, "alpha": alpha, "condition": kind if alpha is None else "assisted",
            "duration_s": r["duration_s"], "dropped": r["dropped"], "goals": r["goals"], "wall_s": r["wall_s"],
            "start_redraws": r["start_redraws"], "expert_plan_ms": r["expert_plan_ms"],
            "correction_m": r["correction_m"], "id_error_m": r["id_error_m"], "sampled_motion_m": r["sampled_motion_m"]}


def run_job(job: tuple[int, float | None, str]) -> dict:
    return run_episode(*job)


def _condition_summary(rows: list[dict]) -> dict:
    dur = np.array([r["duration_s"] for r in rows])
    plan = [r["expert_plan_ms"] for r in rows if r["expert_plan_ms"] is not None]
    return {"duration_s": float(dur.mean()), "median_duration_s": float(np.median(dur)),
            "goals_per_episode": float(np.mean([r["goals"] for r in rows])),
            "drop_rate": float(np.mean([r["dropped"] for r in rows])),
            "start_redraws": int(sum(r["start_redraws"] for r in rows)),
            # the expert's planning cost per control step (the MPC expert; None for experts that do not plan)
            "expert_plan_ms_median": float(np.median(plan)) if plan else None}


def run_noisy_eval(cfg: NoisyEvalConfig, progress: bool = True) -> dict:
    """Every episode in each reference condition and at each α, on shared seeds.

    The headline ratio is mean duration assisted / noisy raw at `headline_alpha` (else at the best α of this run);
    with no α (`guidance_strengths=[]`) only the references run and the headline fields are None.
    `references` holds the clean expert, the noisy expert and hold still, so the ratio can be read against them.
    """
    check_engine(cfg.engine)
    check_settings(cfg)  # here too, so a bad setting fails before any worker starts
    check_expert(cfg.expert)
    unknown = [k for k in cfg.references if k not in REFERENCES]
    if unknown:
        raise ValueError(f"unknown references {unknown}; known: {REFERENCES}")
    if cfg.headline_alpha is not None and float(cfg.headline_alpha) not in [float(a) for a in cfg.guidance_strengths]:
        raise ValueError(f"headline_alpha {cfg.headline_alpha} is not among guidance_strengths {cfg.guidance_strengths}")
    try:
        _task_config(cfg, 0)
    except ValueError as exc:
        raise ValueError(f"task override: {exc}") from None
    _grasp_cache(cfg)  # build the cache once here, not in every worker
    kinds = ("noisy",) + tuple(k for k in cfg.references if k != "noisy")  # the noisy raw runs are the baseline
    jobs = [(e, None, k) for k in kinds for e in range(cfg.episodes)]
    jobs += [(e, a, "assisted") for a in cfg.guidance_strengths for e in range(cfg.episodes)]
    t0 = time.perf_counter()
    results = run_pool(init_worker, (cfg,), run_job, jobs, cfg.workers, "eval noisy", progress, cfg.engine, cfg.ray_address)
    references = {k: _condition_summary([r for r in results if r["condition"] == k]) for k in kinds}
    raw = sorted((r for r in results if r["condition"] == "noisy"), key=lambda r: r["episode"])
    raw_d = np.array([r["duration_s"] for r in raw])
    raw_mean = float(raw_d.mean())
    per_alpha = {}
    for a in cfg.guidance_strengths:
        rows = sorted((r for r in results if r["alpha"] == a), key=lambda r: r["episode"])
        dur = np.array([r["duration_s"] for r in rows])
        d = float(dur.mean())
        per_alpha[str(a)] = {
            "assisted_duration_s": d, "ratio": d / raw_mean if raw_mean > 0 else float("inf"),
            "ratio_ci95": ratio_ci(dur, raw_d, seed=cfg.seed),
            "median_duration_s": float(np.median(dur)),
            "drop_rate": float(np.mean([r["dropped"] for r in rows])),
            "goals_per_episode": float(np.mean([r["goals"] for r in rows])),
            "correction_mm": 1e3 * float(np.mean([r["correction_m"] for r in rows])),
            # closed loop: how far the keypoints' achieved motion is from the sampled Δx_1, and its size
            "id_error_mm": 1e3 * float(np.mean([r["id_error_m"] for r in rows])),
            "sampled_motion_mm": 1e3 * float(np.mean([r["sampled_motion_m"] for r in rows])),
        }
    if cfg.headline_alpha is not None:
        best = next(a for a in per_alpha if float(a) == float(cfg.headline_alpha))
    elif per_alpha:
        best = max(per_alpha, key=lambda a: per_alpha[a]["assisted_duration_s"])
    else:  # references only (no α): the headline fields are None
        best = None
    head = per_alpha.get(best, {})
    hold = references.get("hold")
    return {
        "raw_duration_s": raw_mean,
        "raw_median_duration_s": float(np.median(raw_d)),
        "assisted_duration_s": head.get("assisted_duration_s"),
        "ratio": head.get("ratio"),
        "ratio_ci95": head.get("ratio_ci95"),
        "assisted_median_duration_s": head.get("median_duration_s"),
        "assisted_goals_per_episode": head.get("goals_per_episode"),
        "vs_hold": (None if not head or hold is None or hold["duration_s"] <= 0
                    else head["assisted_duration_s"] / hold["duration_s"]),
        "headline_alpha_chosen_on": "other seeds" if cfg.headline_alpha is not None else "these seeds (best α)",
        "best_guidance_strength": None if best is None else float(best),
        "references": references,
        "raw_drop_rate": float(np.mean([r["dropped"] for r in raw])),
        "raw_goals_per_episode": float(np.mean([r["goals"] for r in raw])),
        "per_alpha": per_alpha,
        "config": dataclasses.asdict(cfg),
        "grasp_caches": grasp_cache_digests(cfg.grasp_cache_dir, [cfg.object_name]),
        "wall_s": time.perf_counter() - t0,
        "episodes": sorted(results, key=lambda r: (r["condition"], r["alpha"] or 0, r["episode"])),
    }
