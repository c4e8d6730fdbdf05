"""`dexgen eval tasks`: the paper's operator tasks in simulation with a synthetic operator, teleop vs teleop + DexGen.

Registered in teleop_app/commands/eval.py's EVALUATIONS; the work is in teleop_app/evaluation (docs/eval_tasks.md).
"""
from __future__ import annotations

import argparse
import json
import sys

from controller.vocabulary import DEFAULT_GUIDANCE_STRENGTH
from teleop_app.commands.engine_args import add_engine_arguments, apply_engine_arguments, run_on_engine


def _names(values: list[str] | None) -> tuple[str, ...] | None:
    if values is None:
        return None
    return tuple(x.strip() for v in values for x in v.split(",") if x.strip())


def add_tasks_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", metavar="DIR", help="writes eval_tasks.csv, eval_tasks.md, eval_tasks.json")
    p.add_argument("--json", action="store_true", help="print the table rows as one JSON object")
    p.add_argument("--tasks", nargs="+", metavar="TASK", help="task names (space- or comma-separated; default all)")
    p.add_argument("--trials", type=int, help="trials per task × condition (default 20)")
    p.add_argument("--workers", type=int, help="processes (default 2)")
    add_engine_arguments(p)
    p.add_argument("--seed", type=int, help="base seed (trial seeds are shared between the conditions)")
    p.add_argument("--alpha", type=float, help=f"DexGen guidance strength α (default {DEFAULT_GUIDANCE_STRENGTH})")
    p.add_argument("--episode-s", type=float, help="episode length L in seconds (default 8)")
    p.add_argument("--stage-s", type=float,
                   help="staged tasks (screwdriver, syringe): time share per stage (default 4)")
    p.add_argument("--checkpoint", metavar="DIR", help="DexGen checkpoint (default controller/checkpoints/default)")
    p.add_argument("--operator", choices=("default", "perfect"), default="default",
                   help="the synthetic operator's imperfections: the default coarse operator, or none at all")
    p.add_argument("--list", action="store_true", help="list the tasks and exit")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override TasksEvalConfig, e.g. operator.latency_s=0.1 operator.pose_jitter_rad=0 "
                        "domain_randomization=false guidance.command_motion=fk guidance.command_filter=0 "
                        "guidance.command_squeeze=0")


def main_tasks(args: argparse.Namespace) -> int:
    # deferred: they pull in mujoco, torch, tqdm, which importing this module does not need
    from teleop_app.evaluation.operator_episodes import TasksEvalConfig
    from teleop_app.evaluation.staged import STAGED_TASKS
    from teleop_app.evaluation.tasks import run_tasks_eval, validate
    from teleop_app.overrides import apply_overrides
    from teleop_app.tasks.catalog import TASKS
    from teleop_app.tasks.operator import OperatorConfig

    if args.list:
        for t in TASKS.values():
            print(f"{t.name:24} {t.split:8} {t.object_name:12} {t.description}")
        for t in STAGED_TASKS.values():
            print(f"{t.name:24} {'staged':8} {t.object_name:12} {' -> '.join(t.stage_names)}: {t.description}")
        return 0
    if not args.out:
        print("dexgen eval tasks: --out DIR is required", file=sys.stderr)
        return 2
    try:
        base = TasksEvalConfig()
        if args.operator == "perfect":
            base.operator = OperatorConfig.perfect()
        cfg = apply_overrides(base, args.set)
        flags = {"tasks": _names(args.tasks), "trials": args.trials, "workers": args.workers, "seed": args.seed,
                 "episode_s": args.episode_s, "stage_s": args.stage_s}
        for k, v in flags.items():
            if v is not None:
                setattr(cfg, k, v)
        for k, v in {"guidance_strength": args.alpha, "checkpoint": args.checkpoint}.items():
            if v is not None:
                setattr(cfg.guidance, k, v)
        apply_engine_arguments(cfg, args)
        cfg.tasks = tuple(cfg.tasks)
        validate(cfg)
    except ValueError as e:
        print(f"dexgen eval tasks: {e}", file=sys.stderr)
        return 2
    result = run_on_engine("dexgen eval tasks", cfg, lambda: run_tasks_eval(cfg, args.out, progress=not args.json))
    if result is None:
        return 2
    if args.json:
        staged = result.get("staged")
        print(json.dumps({"rows": result["rows"], "wall_s": result["wall_s"],
                          **({"staged_rows": staged["rows"]} if staged else {})}))
        return 0
    if result["table"]:
        print(result["table"])
        print()
    print(result["markdown"])
    print(f"{len(result['episodes'])} episodes in {result['wall_s']:.0f} s wall; files in {args.out}")
    return 0
