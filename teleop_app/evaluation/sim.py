"""The paper's simulated experiment (its Fig. "simulation"): suboptimal experts raw vs through DexGen over α.

Suboptimal experts built from π_exp (the scripted expert, or a trained PPO policy): π_noisy = π_exp + U(−a, a) on the
joint targets (rad) and π_slow = U(0, a)·π_exp on the expert's joint-target step (`rollout.SlowExpert`). Each
setting (object, expert kind, a, raw or α) is one experiment of `budget_s` simulated seconds, as the paper's
20-minute runs: trials back to back, a trial ends at a drop (or `trial_cap_s`), the next one starts from a fresh
grasp; the trial still running when the budget is spent is cut there (censored). Per setting: mean and median trial
duration and goals reached per trial.

Seeds are shared between conditions: trial k of lane l is episode e = k·lanes + l in every setting, with the same
start grasp, wrist motion, domain randomization, perturbation draws and DexGen noise (seed + e); trajectories then
diverge as the actions do. α = 0 is the plain prior — DexGen ignores the command — so it is run once per object and
its row repeated for every expert kind and a (bit-identical to running it for each).
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.experts.anygrasp_env import AnygraspTask
from controller.experts.loading import check_expert, grasp_cache, load_expert, task_config
from controller.process_local import ProcessLocal
from controller.ray_engine import check_engine
from controller.world import HELD_OUT_OBJECTS, get_object

from .anygrasp_trial import RolloutSettings, check_settings, rollout_policy, run_trial
from .pool import init_torch_worker, run_pool
from .records import grasp_cache_digests, write_csv
from .suboptimal import SUBOPTIMAL_KINDS, HoldStill, PlainExpert, make_suboptimal

log = logging.getLogger(__name__)

REFERENCE_KINDS: tuple[str, ...] = ("expert", "hold")
CONTROL_DT_S = 0.1  # AnygraspConfig.control_dt_s: the budget is counted in these steps
CSV_FIELDS = ("expert_kind", "a", "condition", "alpha", "object", "split", "episodes", "drops", "mean_duration_s",
              "median_duration_s", "goals_per_trial", "sim_time_s", "correction_mm", "wall_s")


@dataclass
class SimEvalConfig(RolloutSettings):
    """The sweep: objects × expert kinds × levels a × (raw, α ...), each for `budget_s` simulated seconds."""

    objects: tuple[str, ...] = ("cube_large", "cube_medium")  # split (train / held-out) from controller.world
    noisy_levels: tuple[float, ...] = (0.1, 0.2, 0.3)  # a (rad) of π_exp + U(−a, a); () = no noisy expert
    slow_levels: tuple[float, ...] = (0.25, 0.5, 1.0)  # a of U(0, a)·π_exp; () = no slow expert
    guidance_strengths: tuple[float, ...] = (0.0, 0.02, 0.05, 0.2)  # α of the assisted runs (0 = plain prior)
    budget_s: float = 180.0  # simulated time per setting (the paper: 20 min = 1200 s)
    lanes: int = 1  # the budget is split into this many independent trial sequences (more jobs to spread)
    trial_cap_s: float = 0.0  # > 0: a trial that has not dropped after this long ends (and counts this long)
    seed: int = 0
    references: tuple[str, ...] = ("expert", "hold")  # raw reference runs per object: the clean expert, hold still

    def levels(self) -> dict[str, tuple[float, ...]]:
        return {k: v for k, v in (("noisy", self.noisy_levels), ("slow", self.slow_levels)) if v}


def split_of(object_name: str) -> str:
    return "held_out" if object_name in HELD_OUT_OBJECTS else "train"


def validate(cfg: SimEvalConfig) -> None:
    """ValueError naming what is wrong: unknown object, negative a or α, no budget, ..."""
    check_engine(cfg.engine)
    check_settings(cfg)
    check_expert(cfg.expert)  # a typo ends the run here, not in every worker
    if not cfg.objects:
        raise ValueError("no objects to evaluate")
    for name in cfg.objects:
        get_object(name)  # raises with the known names
    if not cfg.levels():
        raise ValueError("no expert levels: give noisy_levels and/or slow_levels")
    for kind, levels in cfg.levels().items():
        if any(not math.isfinite(a) or a < 0 for a in levels):
            raise ValueError(f"{kind} levels must be finite and >= 0, got {levels}")
    if any(not math.isfinite(a) or a < 0 for a in cfg.guidance_strengths):
        raise ValueError(f"guidance strengths must be finite and >= 0, got {cfg.guidance_strengths}")
    if not cfg.budget_s > 0 or cfg.lanes < 1 or cfg.trial_cap_s < 0:
        raise ValueError(f"need budget_s > 0, lanes >= 1, trial_cap_s >= 0 (got {cfg.budget_s}, {cfg.lanes}, "
                         f"{cfg.trial_cap_s})")
    unknown = [r for r in cfg.references if r not in REFERENCE_KINDS]
    if unknown:
        raise ValueError(f"unknown references {unknown}; known: {REFERENCE_KINDS}")
    if cfg.budget_s / cfg.lanes < CONTROL_DT_S:
        raise ValueError(f"budget_s / lanes = {cfg.budget_s / cfg.lanes} s is less than one control step")


# ---- one lane of one setting, in a worker ------------------------------------------------------
WORKER: ProcessLocal[dict] = ProcessLocal("the eval sim worker")  # cfg, policy, objects: name -> (task, expert)


def init_worker(cfg: SimEvalConfig) -> None:
    init_torch_worker()
    WORKER.set({"cfg": cfg, "policy": rollout_policy(cfg, cfg.seed), "objects": {}})


def _object(name: str) -> tuple:
    """(task, expert) for an object, built once per worker; the task is re-seeded per trial, so reuse is exact."""
    cfg, objects = WORKER.value["cfg"], WORKER.value["objects"]
    if name not in objects:
        cap = cfg.trial_cap_s if cfg.trial_cap_s > 0 else cfg.budget_s
        task = AnygraspTask(task_config(name, cap, cfg.domain_randomization, cfg.wrist_orientation, cfg.seed),
                            grasp_cache(name, cfg.grasp_cache_dir, cfg.seed), seed=cfg.seed)
        expert = load_expert(cfg.expert, name)
        expert.attach(task, seed=cfg.seed)  # a privileged expert (MPC) plans on this task's simulator state
        objects[name] = (task, expert)
    return objects[name]


def run_lane(object_name: str, kind: str, a: float | None, alpha: float | None, lane: int) -> dict:
    """Trials back to back for budget_s / lanes simulated seconds. kind "prior" (α = 0): the command is π_exp's."""
    cfg, policy = WORKER.value["cfg"], WORKER.value["policy"]
    task, expert = _object(object_name)
    lane_steps = max(1, round(cfg.budget_s / cfg.lanes / CONTROL_DT_S))
    used, k, trials = 0, 0, []
    while used < lane_steps:
        episode = k * cfg.lanes + lane
        task.rng = np.random.default_rng(cfg.seed + episode)  # = a fresh AnygraspTask(seed=seed + episode)
        rng = np.random.default_rng([cfg.seed, episode, 7])
        if kind in ("prior", "expert"):
            sub = PlainExpert(expert)
        elif kind == "hold":
            sub = HoldStill()
        else:
            sub = make_suboptimal(kind, expert, a, rng)
        policy.reseed(cfg.seed + episode)
        r = run_trial(task, sub, policy, alpha, cfg, max_steps=lane_steps - used)
        r["episode"] = episode
        trials.append(r)
        used += r["steps"]
        k += 1
    return {"key": (object_name, kind, a, alpha), "lane": lane, "trials": trials}


def run_job(job: tuple) -> dict:
    return run_lane(*job)


# ---- the sweep ---------------------------------------------------------------------------------
def _jobs(cfg: SimEvalConfig) -> list[tuple]:
    """Assisted settings first (the slow ones), then raw; α = 0 once per object."""
    assisted, raw = [], []
    for obj in cfg.objects:
        if 0.0 in cfg.guidance_strengths:
            assisted += [(obj, "prior", None, 0.0, lane) for lane in range(cfg.lanes)]
        for kind, levels in cfg.levels().items():
            for a in levels:
                assisted += [(obj, kind, a, alpha, lane) for alpha in cfg.guidance_strengths if alpha > 0
                             for lane in range(cfg.lanes)]
                raw += [(obj, kind, a, None, lane) for lane in range(cfg.lanes)]
        raw += [(obj, ref, None, None, lane) for ref in cfg.references for lane in range(cfg.lanes)]
    return assisted + raw


def _row(kind: str, a: float, alpha: float | None, obj: str, trials: list[dict]) -> dict:
    d = np.array([t["duration_s"] for t in trials])
    corr = [t["correction_m"] for t in trials if t["steps"] > 0]
    condition = "reference" if kind in REFERENCE_KINDS else ("raw" if alpha is None else "dexgen")
    return {"expert_kind": kind, "a": a, "condition": condition,
            "alpha": "" if alpha is None else alpha, "object": obj, "split": split_of(obj), "episodes": len(trials),
            "drops": int(sum(t["dropped"] for t in trials)), "mean_duration_s": float(d.mean()),
            "median_duration_s": float(np.median(d)),
            "goals_per_trial": float(np.mean([t["goals"] for t in trials])), "sim_time_s": float(d.sum()),
            "correction_mm": 1e3 * float(np.mean(corr)) if (alpha is not None and corr) else 0.0,
            "wall_s": float(sum(t["wall_s"] for t in trials))}


def _rows(cfg: SimEvalConfig, lanes: list[dict]) -> list[dict]:
    by_key: dict[tuple, list[dict]] = {}
    for lane in sorted(lanes, key=lambda r: r["lane"]):
        by_key.setdefault(tuple(lane["key"]), []).extend(lane["trials"])
    for trials in by_key.values():
        trials.sort(key=lambda t: t["episode"])
    rows = []
    for kind, levels in cfg.levels().items():
        for a in levels:
            for obj in cfg.objects:
                rows.append(_row(kind, a, None, obj, by_key[(obj, kind, a, None)]))
                for alpha in cfg.guidance_strengths:
                    key = (obj, "prior", None, 0.0) if alpha == 0 else (obj, kind, a, alpha)
                    rows.append(_row(kind, a, alpha, obj, by_key[key]))
    for ref in cfg.references:
        for obj in cfg.objects:
            rows.append(_row(ref, "", None, obj, by_key[(obj, ref, None, None)]))
    return rows


def _geomean(x: list[float]) -> float:
    return float(np.exp(np.mean(np.log(x)))) if x else float("nan")


def summarize(rows: list[dict], guidance_strengths: tuple[float, ...]) -> dict:
    """The headline: the one α > 0 (common to every setting) with the largest geometric-mean duration ratio."""
    raw = {(r["expert_kind"], r["a"], r["object"]): r for r in rows if r["condition"] == "raw"}

    def ratios(alpha: float, pred=lambda r: True, metric: str = "mean_duration_s") -> list[float]:
        return [r[metric] / raw[(r["expert_kind"], r["a"], r["object"])][metric]
                for r in rows if r["condition"] == "dexgen" and r["alpha"] == alpha and pred(r)]

    def goals(cond_rows: list[dict]) -> float:
        return float(np.mean([r["goals_per_trial"] for r in cond_rows])) if cond_rows else float("nan")

    refs = {(r["expert_kind"], r["object"]): r for r in rows if r["condition"] == "reference"}
    per_alpha = {}
    for alpha in guidance_strengths:
        sel = [r for r in rows if r["condition"] == "dexgen" and r["alpha"] == alpha]
        vs_hold = [r["mean_duration_s"] / refs[("hold", r["object"])]["mean_duration_s"] for r in sel
                   if ("hold", r["object"]) in refs and refs[("hold", r["object"])]["mean_duration_s"] > 0]
        per_alpha[str(alpha)] = {
            "ratio_geomean": _geomean(ratios(alpha)),
            "ratio_min": float(min(ratios(alpha))), "ratio_max": float(max(ratios(alpha))),
            # the same on median trial durations: less swayed by the one long trial a short budget may hold
            "median_ratio_geomean": _geomean(ratios(alpha, metric="median_duration_s")),
            "mean_duration_s": float(np.mean([r["mean_duration_s"] for r in sel])), "goals_per_trial": goals(sel),
            "vs_hold_geomean": _geomean(vs_hold) if vs_hold else None,
            **{f"ratio_{s}": _geomean(ratios(alpha, lambda r, s=s: r["split"] == s))
               for s in sorted({r["split"] for r in rows})},
            **{f"ratio_{k}": _geomean(ratios(alpha, lambda r, k=k: r["expert_kind"] == k))
               for k in sorted({r["expert_kind"] for r in rows})},
        }
    candidates = [a for a in guidance_strengths if a > 0] or list(guidance_strengths)
    raw_rows = list(raw.values())
    best_row = {}
    if candidates:  # else a raw-only run: no headline
        best = max(candidates, key=lambda a: per_alpha[str(a)]["ratio_geomean"])
        best_row = {**per_alpha[str(best)], "alpha": float(best)}
    return {
        "headline_ratio": best_row.get("ratio_geomean"),
        "best_alpha": best_row.get("alpha"),
        "headline_median_ratio": best_row.get("median_ratio_geomean"),
        "raw_mean_duration_s": float(np.mean([r["mean_duration_s"] for r in raw_rows])),
        "assisted_mean_duration_s": best_row.get("mean_duration_s"),
        "raw_goals_per_trial": goals(raw_rows),
        "assisted_goals_per_trial": best_row.get("goals_per_trial"),
        "prior_ratio": per_alpha["0.0"]["ratio_geomean"] if "0.0" in per_alpha else None,
        "assisted_vs_hold": best_row.get("vs_hold_geomean"),
        "references": {kind: {"mean_duration_s": float(np.mean([r["mean_duration_s"] for r in sel])),
                              "median_duration_s": float(np.mean([r["median_duration_s"] for r in sel])),
                              "goals_per_trial": goals(sel)}
                       for kind in REFERENCE_KINDS
                       if (sel := [r for r in rows if r["condition"] == "reference" and r["expert_kind"] == kind])},
        "per_alpha": per_alpha,
    }


def run_sim_eval(cfg: SimEvalConfig, out_dir: str | Path | None = None, progress: bool = True) -> dict:
    """Run the sweep; with out_dir write eval_sim.csv, eval_sim.png and eval_sim.json (every trial) there."""
    validate(cfg)
    for obj in cfg.objects:
        grasp_cache(obj, cfg.grasp_cache_dir, cfg.seed)  # build the caches once here, not in every worker
    t0 = time.perf_counter()
    lanes = run_pool(init_worker, (cfg,), run_job, _jobs(cfg), cfg.workers, "eval sim", progress, cfg.engine, cfg.ray_address)
    rows = _rows(cfg, lanes)
    result = {**summarize(rows, cfg.guidance_strengths), "wall_s": time.perf_counter() - t0,
              "config": dataclasses.asdict(cfg), "grasp_caches": grasp_cache_digests(cfg.grasp_cache_dir, cfg.objects),
              "rows": rows}
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_csv(out / "eval_sim.csv", CSV_FIELDS, rows)
        plot(rows, out / "eval_sim.png", cfg.budget_s)
        trials = [{"object": lane["key"][0], "kind": lane["key"][1], "a": lane["key"][2], "alpha": lane["key"][3],
                   "lane": lane["lane"], **t} for lane in lanes for t in lane["trials"]]
        with open(out / "eval_sim.json", "w") as f:
            json.dump({**result, "trials": sorted(trials, key=lambda t: (t["object"], t["kind"], t["a"] or 0,
                                                                          -1 if t["alpha"] is None else t["alpha"],
                                                                          t["episode"]))}, f, indent=1)
        result["files"] = {k: str(out / f"eval_sim.{k}") for k in ("csv", "png", "json")}
    return result


def plot(rows: list[dict], path: str | Path, budget_s: float | None = None) -> Path:
    """The paper's layout: per expert kind, duration and goals per trial vs a, raw vs DexGen at each α; one pair of
    columns per split (train / held-out objects, averaged over the split's objects)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in SUBOPTIMAL_KINDS if any(r["expert_kind"] == k for r in rows)]
    splits = [s for s in ("train", "held_out") if any(r["split"] == s for r in rows)]
    alphas = sorted({r["alpha"] for r in rows if r["condition"] == "dexgen"})
    colors = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, max(1, len(alphas))))
    fig, axes = plt.subplots(len(kinds), 2 * len(splits), figsize=(3.0 * 2 * len(splits), 2.5 * len(kinds)),
                             squeeze=False)
    for i, kind in enumerate(kinds):
        for j, split in enumerate(splits):
            sel = [r for r in rows if r["expert_kind"] == kind and r["split"] == split]
            levels = sorted({r["a"] for r in sel})
            objs = sorted({r["object"] for r in sel})
            curves = [("raw", None, "k", "o--")] + [(f"α={al:g}", al, c, "o-") for al, c in zip(alphas, colors)]
            for col, metric, label in ((2 * j, "mean_duration_s", "duration (s)"),
                                       (2 * j + 1, "goals_per_trial", "goals / trial")):
                ax = axes[i][col]
                for name, al, color, style in curves:
                    y = [np.mean([r[metric] for r in sel if r["a"] == a and
                                  (r["condition"] == "raw" if al is None else r["alpha"] == al)]) for a in levels]
                    ax.plot(levels, y, style, color=color, label=name, ms=3, lw=1.2)
                if metric == "mean_duration_s":
                    ax.set_yscale("log")
                    if budget_s:
                        ax.axhline(budget_s, color="0.7", lw=0.8, ls=":")
                ax.set_title(f"{'noisy π+U(−a,a)' if kind == 'noisy' else 'slow U(0,a)·π'} — {split.replace('_', '-')}"
                             f"\n{', '.join(objs)}", fontsize=7)
                ax.set_xlabel("a (rad)" if kind == "noisy" else "a", fontsize=7)
                ax.set_ylabel(label, fontsize=7)
                ax.set_xticks(levels, [f"{a:g}" for a in levels])
                ax.tick_params(labelsize=6)
                ax.grid(alpha=0.3, lw=0.5)
    axes[0][0].legend(fontsize=6, frameon=False)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
