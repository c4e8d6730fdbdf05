"""Paired comparison of two `dexgen eval noisy --out` results, or of two `dexgen eval tasks` results
(`DIR/eval_tasks.json`), on the episodes they share.

Both conditions of an episode index run from the same seed (start grasp, wrist motion, randomization, noise draws),
so the difference episode by episode removes most of the between-episode spread: a paired difference of goals or
hold resolves a change that two separate means, each with its own standard error, do not.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Condition:
    """One condition of a result file: "assisted" at an α, or a reference (expert, noisy, hold, filtered)."""

    name: str
    alpha: float | None = None

    @classmethod
    def parse(cls, text: str) -> "Condition":
        """"0.2" or "assisted@0.2" → DexGen at α 0.2; "hold" (any other word) → that reference."""
        text = text.strip()
        head, _, tail = text.partition("@")
        try:
            return cls("assisted", float(tail if tail else head)) if tail or head[:1].isdigit() else cls(head)
        except ValueError:
            raise ValueError(f"a condition is an α (0.2), assisted@α or a reference name, got {text!r}") from None

    def label(self) -> str:
        return f"assisted@{self.alpha:g}" if self.name == "assisted" else self.name


def load_result(path: str | Path) -> dict:
    """A result written by `dexgen eval noisy --out` or `dexgen eval tasks` (its eval_tasks.json; a run's folder
    names it too); ValueError if missing, not JSON, or without episodes."""
    p = Path(path)
    if p.is_dir() and (p / "eval_tasks.json").is_file():
        p = p / "eval_tasks.json"
    if not p.is_file():
        raise ValueError(f"{p}: no such file (write one with dexgen eval noisy --out FILE)")
    try:
        result = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not JSON ({exc})") from None
    if not isinstance(result, dict) or not isinstance(result.get("episodes"), list) or "config" not in result:
        raise ValueError(f"{p}: not a dexgen eval noisy --out or eval tasks result (no episodes/config)")
    return result


def default_condition(result: dict) -> Condition:
    """The file's headline α (DexGen), as `eval noisy` chose or was told it."""
    alpha = result.get("best_guidance_strength")
    if alpha is None:
        raise ValueError("the result has no headline α: name the condition")
    return Condition("assisted", float(alpha))


def episodes_of(result: dict, cond: Condition) -> dict[int, dict]:
    """{episode index: record} of one condition."""
    out = {}
    for e in result["episodes"]:
        if e["condition"] != cond.name:
            continue
        if cond.name == "assisted" and not math.isclose(float(e["alpha"]), cond.alpha, rel_tol=0, abs_tol=1e-9):
            continue
        out[int(e["episode"])] = e
    if not out:
        have = sorted({(e["condition"], e.get("alpha")) for e in result["episodes"]}, key=str)
        raise ValueError(f"no {cond.label()} episodes in the result; it has {have}")
    return out


# What must agree for the two files' episode i to be the same episode (the seed and the task).
SAME_TASK_KEYS: tuple[str, ...] = ("seed", "object_name", "noise_rad", "episode_len_s", "wrist_orientation",
                                   "domain_randomization", "expert")


def paired(a: np.ndarray, b: np.ndarray, n_boot: int = 5000, seed: int = 0) -> dict:
    """mean(b − a), its standard error and a 95 % bootstrap interval over the pairs."""
    d = b - a
    idx = np.random.default_rng(seed).integers(0, len(d), size=(n_boot, len(d)))
    lo, hi = np.percentile(d[idx].mean(axis=1), [2.5, 97.5])
    se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else float("nan")
    return {"a": float(a.mean()), "b": float(b.mean()), "diff": float(d.mean()), "se": se,
            "ci95": [float(lo), float(hi)]}


def compare_results(result_a: dict, result_b: dict, cond_a: Condition | None = None,
                    cond_b: Condition | None = None) -> dict:
    """B against A on their shared episode indices: paired differences of hold (s) and goals, and win counts.

    Raises ValueError if the files are not the same episodes (seed, object, noise, cap, wrist, DR, task overrides,
    expert differ)
    or share none.
    """
    ca, cb = result_a["config"], result_b["config"]
    differ = [k for k in SAME_TASK_KEYS if ca.get(k) != cb.get(k)]
    # the task overrides (the yardstick's randomization); results before they existed had none
    if list(ca.get("task") or []) != list(cb.get("task") or []):
        differ.append("task")
    if differ:
        raise ValueError("not the same episodes: " + ", ".join(f"{k} {ca.get(k)!r} vs {cb.get(k)!r}" for k in differ))
    caches_a, caches_b = result_a.get("grasp_caches") or {}, result_b.get("grasp_caches") or {}
    obj = ca.get("object_name")
    if obj in caches_a and obj in caches_b and caches_a[obj] != caches_b[obj]:  # results before 2026-12-17 have none
        raise ValueError(f"not the same episodes: the {obj} grasp caches differ ({caches_a[obj]} vs {caches_b[obj]}), "
                         "so the same seeds drew other start grasps")
    cond_a = cond_a or default_condition(result_a)
    cond_b = cond_b or default_condition(result_b)
    ea, eb = episodes_of(result_a, cond_a), episodes_of(result_b, cond_b)
    shared = sorted(set(ea) & set(eb))
    if not shared:
        raise ValueError("the two results share no episode index")
    hold_a = np.array([ea[i]["duration_s"] for i in shared], float)
    hold_b = np.array([eb[i]["duration_s"] for i in shared], float)
    goals_a = np.array([ea[i]["goals"] for i in shared], float)
    goals_b = np.array([eb[i]["goals"] for i in shared], float)
    return {
        "a": cond_a.label(), "b": cond_b.label(), "episodes": len(shared),
        "first_episode": shared[0], "last_episode": shared[-1], "seed": ca.get("seed"),
        "hold_s": paired(hold_a, hold_b), "goals": paired(goals_a, goals_b),
        "median_hold_s": [float(np.median(hold_a)), float(np.median(hold_b))],
        "b_longer": int(np.sum(hold_b > hold_a + 1e-9)), "b_shorter": int(np.sum(hold_b < hold_a - 1e-9)),
        "ties": int(np.sum(np.abs(hold_b - hold_a) <= 1e-9)),
    }


# ---- eval tasks ------------------------------------------------------------------------------------------------------
# What must agree for two `eval tasks` runs' (task, trial) to be the same trial (its seed derives from these).
SAME_TRIAL_KEYS: tuple[str, ...] = ("seed", "episode_s", "stage_s", "hold_start_s", "success_hold_s", "warmup_s",
                                    "domain_randomization", "operator", "expert_gain", "expert_max_step_rad")


def is_tasks_result(result: dict) -> bool:
    """True for an `eval tasks` result (its records are task x condition x trial)."""
    first = result["episodes"][0] if result["episodes"] else {}
    return "task" in first and "trial" in first and "ttf_norm" in first


def compare_tasks_results(result_a: dict, result_b: dict, condition: str = "teleop+dexgen") -> dict:
    """B against A on the single-stage trials both ran in `condition`: successes, and the paired difference of the
    time-to-fall fraction (each trial's seed, start and target grasps are the same in both runs).

    Raises ValueError if the runs are not the same trials (seed, lengths, operator, ... differ, or a trial's seed
    does) or share none.
    """
    ca, cb = result_a["config"], result_b["config"]
    differ = [k for k in SAME_TRIAL_KEYS if ca.get(k) != cb.get(k)]
    if differ:
        raise ValueError("not the same trials: " + ", ".join(f"{k} {ca.get(k)!r} vs {cb.get(k)!r}" for k in differ))

    def trials(result: dict) -> dict[tuple[str, int], dict]:
        return {(e["task"], int(e["trial"])): e for e in result["episodes"]
                if e["condition"] == condition and "stage" not in e}

    ea, eb = trials(result_a), trials(result_b)
    shared = sorted(set(ea) & set(eb))
    if not shared:
        have = sorted({e["condition"] for e in result_a["episodes"]})
        raise ValueError(f"the two results share no {condition!r} trial (A's conditions: {have})")
    moved = [k for k in shared if ea[k]["seed"] != eb[k]["seed"] or ea[k]["start"] != eb[k]["start"]
             or ea[k]["target"] != eb[k]["target"]]
    if moved:
        raise ValueError(f"not the same trials: {len(moved)} trials have another seed or start/target grasp "
                         f"(first: {moved[0]}); the grasp caches differ?")
    ttf_a = np.array([ea[k]["ttf_norm"] for k in shared], float)
    ttf_b = np.array([eb[k]["ttf_norm"] for k in shared], float)
    per_task = {}
    for task in sorted({t for t, _ in shared}):
        keys = [k for k in shared if k[0] == task]
        per_task[task] = {"trials": len(keys), "successes": [sum(bool(ea[k]["success"]) for k in keys),
                                                             sum(bool(eb[k]["success"]) for k in keys)],
                          "ttf": [float(np.mean([ea[k]["ttf_norm"] for k in keys])),
                                  float(np.mean([eb[k]["ttf_norm"] for k in keys]))]}
    return {
        "kind": "tasks", "condition": condition, "trials": len(shared), "tasks": sorted(per_task),
        "seed": ca.get("seed"),
        "successes": [int(sum(bool(ea[k]["success"]) for k in shared)),
                      int(sum(bool(eb[k]["success"]) for k in shared))],
        "ttf": paired(ttf_a, ttf_b), "b_longer": int(np.sum(ttf_b > ttf_a + 1e-9)),
        "b_shorter": int(np.sum(ttf_b < ttf_a - 1e-9)), "ties": int(np.sum(np.abs(ttf_b - ttf_a) <= 1e-9)),
        "per_task": per_task,
    }
