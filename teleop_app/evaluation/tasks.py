"""`dexgen eval tasks`: the operator tasks with a synthetic operator, teleop vs teleop + DexGen.

One episode, in one process, in simulated time (no bus, no wall clock pacing):

  intent (ScriptedExpert's update rule, open loop, from the start grasp's to the target grasp's squeezed targets)
    → InverseRetargeter (human joint angles h(t)) → OperatorGlove (the synthetic adapter's imperfections) → glove
    frames at `rate_hz` → the RetargeterNode's own tick (hand retargeting + wrist calibration, mocap wrist) →
    teleop/command → [teleop + DexGen: the GuidanceNode's own tick at 10 Hz → controller/action] → the robot
    node's `decide` → World (mocap wrist, DR on), one physics step per glove frame → fall detector + criterion.

The nodes are the real classes on in-memory buses (`teleop_app.bus.MemoryBus`, fed through their public calls:
`evaluation.chain`), so their code runs unchanged; `tests/teleop_app/test_eval_tasks.py` runs the same operator through the
retargeter and guidance nodes over Zenoh. Both conditions of trial k of a task share its seed: the same start and
target grasp, operator (hand size, pose offset, tremor, noise, drops), domain randomization and DexGen noise.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from controller.model.guidance import check_settings_and_checkpoint
from controller.ray_engine import check_engine
from teleop_app.nodes.robot import world_state_fields
from teleop_app.overrides import apply_overrides
from teleop_app.tasks.catalog import NOT_IMPLEMENTED, PAPER_TABLE, TASKS, get_task, snapshot, task_start
from teleop_app.tasks.operator import OperatorGlove
from teleop_app.trials.fall import FallDetector, FallDetectorConfig
from teleop_app.trials.summary import CellSummary, StudySummary, format_table

from .chain import OperatorChain
from .mpc_operator import MPCOperator
from .operator_episodes import (
    ALL_CONDITIONS,
    MPC_CONDITION,
    TasksEvalConfig,
    current_worker,
    operator_intent,
    run_episodes,
    trial_seed,
)
from .records import grasp_cache_digests, json_default, write_csv
from .staged import STAGED_TASKS, run_staged_eval

log = logging.getLogger(__name__)

CSV_FIELDS = ("task", "split", "object", "condition", "n", "successes", "success_rate", "falls", "ttf_norm_mean",
              "ttf_norm_std", "paper_teleop_sr", "paper_teleop_ttf", "paper_dexgen_sr", "paper_dexgen_ttf")


def validate(cfg: TasksEvalConfig) -> None:
    check_engine(cfg.engine)
    for name in cfg.tasks:
        if name not in STAGED_TASKS:
            get_task(name)
    if not cfg.tasks:
        raise ValueError("no tasks given")
    if cfg.trials < 1:
        raise ValueError(f"trials must be >= 1, got {cfg.trials}")
    if cfg.episode_s <= 0 or cfg.operator.rate_hz <= 0:
        raise ValueError("episode_s and operator.rate_hz must be positive")
    check_settings_and_checkpoint(cfg.guidance)  # before any worker starts: a wrong path ends the run here
    unknown = [c for c in cfg.conditions if c not in ALL_CONDITIONS]
    if unknown or not cfg.conditions or len(set(cfg.conditions)) != len(cfg.conditions):
        raise ValueError(f"conditions must be distinct names from {ALL_CONDITIONS}, got {list(cfg.conditions)}")
    if MPC_CONDITION in cfg.conditions:
        if any(t in STAGED_TASKS for t in cfg.tasks):
            raise ValueError("the mpc condition runs the single-stage tasks only (not screwdriver, syringe)")
        from controller.experts.mpc import MPCConfig  # deferred: mujoco.rollout, for this condition only

        apply_overrides(MPCConfig(), list(cfg.mpc))  # a wrong MPC key ends the run here, not in a worker
    if cfg.stage_s <= 0:
        raise ValueError("stage_s must be positive")


def run_episode(task_name: str, trial: int, condition: str, max_frames: int | None = None) -> dict[str, Any]:
    """One trial of one task under one condition (in a worker set up by `operator_episodes.init_worker`)."""
    worker = current_worker()
    cfg: TasksEvalConfig = worker.cfg
    task = get_task(task_name)
    assisted = condition == "teleop+dexgen"
    if condition not in ALL_CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}")
    seed = trial_seed(cfg, task_name, trial)
    rng = np.random.default_rng([seed, 1])
    cache = worker.cache(task.object_name)
    world, kin = worker.world(task.object_name)
    t0 = time.perf_counter()

    # Start and target grasps; the robot starts holding the start grasp with squeezed targets.
    start = task_start(task, cache, kin, rng)
    i, j = start.start_index, start.target_index
    q_start = start.hand_q_target
    q_goal = start.target_hand_q_target
    world.reset(seed=seed, hand_q=start.hand_q, object_pose=start.object_pose_world(),
                wrist_pose=(start.wrist_pos, start.wrist_quat))
    world.set_hand_target(q_start)
    target = start.target

    if condition == MPC_CONDITION:  # the privileged MPC sets the targets itself (no glove, no chain)
        chain, glove = MPCOperator(worker.mpc(), world, target, seed, cfg.operator.rate_hz), None
    else:
        # The operator: intent -> human hand -> glove (imperfections from the synthetic adapter).
        times, path = operator_intent(q_start, q_goal, cfg)
        op = cfg.operator
        glove = OperatorGlove(times, worker.inverse.trajectory(path), op.glove_config(seed), wrist_motion="palm_up")
        # The chain after the glove; the retargeter (mocap wrist) is calibrated against the robot hand's start pose.
        chain = OperatorChain(cfg, glove, assisted, seed, world.hand_base_pose())
    n_frames = int(round(cfg.episode_s * chain.rate)) if max_frames is None else int(max_frames)
    fall = FallDetector(FallDetectorConfig(armed_at_start=True))
    hold_needed = max(1, int(round(cfg.success_hold_s * chain.rate)))
    streak, success_t, fall_t, best = 0, None, None, {"pos_err_m": np.inf, "rot_err_rad": np.inf}

    chain.warm_up()
    for f in range(n_frames):
        chain.apply(world, chain.decide(f, world))
        t = (f + 1) * chain.dt
        snap = snapshot(world, target)
        best = {k2: min(best[k2], snap[k2]) for k2 in best}
        streak = streak + 1 if task.success(snap) else 0
        if success_t is None and streak >= hold_needed:
            success_t = t
        if fall.update(world_state_fields(world), t) is not None:
            fall_t = fall.fall.t_s
            break
    episode_len = cfg.episode_s
    ttf = fall_t
    return {
        "task": task_name, "trial": trial, "condition": condition, "seed": seed, "start": i, "target": j,
        "success": success_t is not None, "success_t_s": success_t, "fell": fall_t is not None,
        "time_to_fall_s": ttf, "ttf_norm": 1.0 if ttf is None else min(max(ttf / episode_len, 0.0), 1.0),
        "episode_s": episode_len, "best_pos_err_m": float(best["pos_err_m"]), "best_rot_err_rad": float(best["rot_err_rad"]),
        "correction_mm": chain.correction_mm(),
        "operator_scale": None if glove is None else glove.config.scale, "wall_s": time.perf_counter() - t0,
        **chain.extra_fields(),
    }


def _job(job: tuple[str, int, str]) -> dict[str, Any]:
    return run_episode(*job)


# ---- the table --------------------------------------------------------------------------------------------------
def summarize(cfg: TasksEvalConfig, episodes: list[dict[str, Any]]):
    """A teleop_app.trials StudySummary (cells per task × condition) from the episode records."""
    cells = []
    for t in cfg.tasks:
        for c in cfg.conditions:
            eps = [e for e in episodes if e["task"] == t and e["condition"] == c]
            cell = CellSummary(t, c, c, n=len(eps), n_success=sum(e["success"] for e in eps),
                               n_fall=sum(e["fell"] for e in eps), ttf_norm=[e["ttf_norm"] for e in eps])
            if eps:
                cell.success_rate = cell.n_success / cell.n
                cell.ttf_norm_mean = float(np.mean(cell.ttf_norm))
                cell.ttf_norm_std = float(np.std(cell.ttf_norm))
            cells.append(cell)
    return StudySummary("eval tasks (synthetic operator)", list(cfg.tasks), list(cfg.conditions), cells, len(episodes), [],
                        [])


def rows(cfg: TasksEvalConfig, summary) -> list[dict[str, Any]]:
    out = []
    for cell in summary.cells:
        spec = TASKS[cell.task]
        paper = PAPER_TABLE.get(spec.paper or "", ("", "", "", ""))
        out.append({"task": cell.task, "split": spec.split, "object": spec.object_name, "condition": cell.condition,
                    "n": cell.n, "successes": cell.n_success, "success_rate": cell.success_rate, "falls": cell.n_fall,
                    "ttf_norm_mean": cell.ttf_norm_mean, "ttf_norm_std": cell.ttf_norm_std,
                    "paper_teleop_sr": paper[0], "paper_teleop_ttf": paper[1], "paper_dexgen_sr": paper[2],
                    "paper_dexgen_ttf": paper[3]})
    return out


def markdown_table(cfg: TasksEvalConfig, summary) -> str:
    """The paper's layout, a row per task: SR (k/n) and TTF (mean of time-to-fall / L) per condition, paper beside."""
    lines = []
    for split, title in (("train", "Training objects"), ("held_out", "Held-out objects (controller.world.HELD_OUT_OBJECTS)")):
        names = [t for t in cfg.tasks if TASKS[t].split == split]
        if not names:
            continue
        heads = {"teleop": "teleop", "teleop+dexgen": "teleop + DexGen", MPC_CONDITION: "MPC (privileged)"}
        shown = [c for c in heads if c in cfg.conditions]
        lines += [f"**{title}**", "",
                  "| task | object | " + " | ".join(f"{heads[c]} SR | {heads[c]} TTF" for c in shown)
                  + " | paper teleop SR / TTF | paper teleop + DexGen SR / TTF |",
                  "|---|---|" + "---|---|" * len(shown) + "---|---|"]
        for t in names:
            spec = TASKS[t]
            paper = PAPER_TABLE.get(spec.paper or "")
            ptxt = (f"{paper[0]} / {paper[1]}", f"{paper[2]} / {paper[3]}") if paper else ("—", "—")

            def cell(c) -> str:
                ttf = "—" if c.ttf_norm_mean is None else f"{100 * c.ttf_norm_mean:.0f}%"
                return f"{c.n_success}/{c.n} | {ttf}"

            lines.append(f"| {t} | {spec.object_name} | " + " | ".join(cell(summary.cell(t, c)) for c in shown)
                         + f" | {ptxt[0]} | {ptxt[1]} |")
        lines.append("")
    lines.append(f"SR: trials whose success criterion held {cfg.success_hold_s:g} s before any fall; TTF: mean of "
                 f"time-to-fall / episode length ({cfg.episode_s:g} s; 1.0 = held to the end). Not implemented: "
                 + "; ".join(NOT_IMPLEMENTED) + ".")
    return "\n".join(lines) + "\n"


def run_tasks_eval(cfg: TasksEvalConfig, out_dir: str | Path, progress: bool = True) -> dict[str, Any]:
    """Every task × condition × trial over `workers` processes; writes eval_tasks.{csv,md,json} into out_dir.

    Staged tasks (screwdriver, syringe: teleop_app.evaluation.staged) among cfg.tasks run first (their own pool) and
    write eval_staged.{csv,md,json}; their result is under "staged" (or is the whole result when only they ran)."""
    validate(cfg)
    staged = tuple(t for t in cfg.tasks if t in STAGED_TASKS)
    if staged:
        single = tuple(t for t in cfg.tasks if t not in STAGED_TASKS)
        staged_result = run_staged_eval(dataclasses.replace(cfg, tasks=staged), out_dir, progress)
        if not single:
            return {**staged_result, "staged": staged_result, "table": "", "markdown": staged_result["markdown"]}
        result = run_tasks_eval(dataclasses.replace(cfg, tasks=single), out_dir, progress)
        result["staged"] = staged_result
        result["markdown"] += "\n" + staged_result["markdown"]
        return result
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    episodes = run_episodes(cfg, cfg.tasks, [TASKS[t].object_name for t in cfg.tasks], _job, "eval tasks", progress,
                            cfg.conditions)
    summary = summarize(cfg, episodes)
    table_rows = rows(cfg, summary)
    write_csv(out / "eval_tasks.csv", CSV_FIELDS, table_rows)
    md = markdown_table(cfg, summary)
    (out / "eval_tasks.md").write_text(md)
    text = format_table(summary)
    result = {"table": text, "markdown": md, "rows": table_rows, "episodes": episodes,
              "config": dataclasses.asdict(cfg), "wall_s": time.perf_counter() - t0,
              "grasp_caches": grasp_cache_digests(cfg.grasp_cache_dir, [TASKS[t].object_name for t in cfg.tasks])}
    (out / "eval_tasks.json").write_text(json.dumps(result, indent=1, default=json_default))
    return result
