"""`dexgen eval WHAT`: evaluations in simulation.

noisy: the noisy-expert experiment at one a, raw vs DexGen. sim: the paper's simulated experiment, noisy and slow
experts over a and α, CSV + PNG. compare: two noisy results on the same seeds, paired episode by episode. diagnose: the
yardstick and MPC diagnostics (teleop_app/evaluation/diagnostics/). Each evaluation is one entry of EVALUATIONS: (help, add_arguments, main).
"""
from __future__ import annotations

import argparse
import json
import logging
import sys

from teleop_app.commands.engine_args import add_engine_arguments, apply_engine_arguments, run_on_engine

log = logging.getLogger(__name__)


# ---- noisy --------------------------------------------------------------------------------------
def add_noisy_arguments(p: argparse.ArgumentParser, default=None) -> None:
    p.add_argument("--json", action="store_true", default=default, help="print the result as one JSON object")
    p.add_argument("--out", default=default, help="also write the full result (every episode) to this JSON file")
    p.add_argument("--set", action="append", default=default, metavar="KEY=VALUE",
                   help="override NoisyEvalConfig, e.g. noise_rad=0.4 episodes=20 guidance_strengths=[0.02,0.05] "
                        "guidance.command_filter=0.5")
    add_engine_arguments(p, default)


def main_noisy(args: argparse.Namespace) -> int:
    # deferred: they pull in mujoco, torch, tqdm, which importing this module does not need
    from teleop_app.evaluation.noisy import NoisyEvalConfig, run_noisy_eval
    from teleop_app.overrides import apply_overrides

    try:
        cfg = apply_overrides(NoisyEvalConfig(), args.set or [])
    except ValueError as e:
        print(f"dexgen eval noisy: {e}", file=sys.stderr)
        return 2
    apply_engine_arguments(cfg, args)
    cfg.guidance_strengths = tuple(float(a) for a in cfg.guidance_strengths)
    result = run_on_engine("dexgen eval noisy", cfg, lambda: run_noisy_eval(cfg, progress=not args.json),
                           errors=(ValueError, ConnectionError))
    if result is None:
        return 2
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    summary = {k: v for k, v in result.items() if k != "episodes"}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"noisy expert a={cfg.noise_rad} rad, {cfg.episodes} episodes of <= {cfg.episode_len_s:.0f} s, "
              f"{cfg.object_name}")
        g = cfg.guidance
        print(f"  guidance target: command_motion={g.command_motion}, command_filter={g.command_filter}, "
              f"command_squeeze={g.command_squeeze}")
        for name, ref in result["references"].items():
            print(f"  {name:<8} {ref['duration_s']:.2f} s mean hold, median {ref['median_duration_s']:.2f} s, "
                  f"{ref['goals_per_episode']:.2f} goals/episode")
        for a, row in result["per_alpha"].items():
            lo, hi = row["ratio_ci95"]
            print(f"  DexGen α={a}: {row['assisted_duration_s']:.2f} s, median {row['median_duration_s']:.2f} s  "
                  f"(×{row['ratio']:.2f}, 95% CI ×{lo:.2f}–{hi:.2f}, correction {row['correction_mm']:.1f} mm), "
                  f"{row['goals_per_episode']:.2f} goals/episode")
        if result["best_guidance_strength"] is not None:
            print(f"  headline α={result['best_guidance_strength']} (chosen on {result['headline_alpha_chosen_on']}); "
                  f"vs hold ×{result['vs_hold'] or float('nan'):.2f}")
    return 0


# ---- sim ----------------------------------------------------------------------------------------
def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _names(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x.strip())


def add_sim_arguments(p: argparse.ArgumentParser, default=None) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="writes eval_sim.csv, eval_sim.png, eval_sim.json")
    p.add_argument("--json", action="store_true", help="print the summary (headline ratio at the best α) as JSON")
    p.add_argument("--objects", type=_names, help="comma-separated (default cube_large,cube_medium)")
    p.add_argument("--noisy", type=_floats, metavar="A,...", help="noise levels a (rad) of π+U(−a,a) ('' = none)")
    p.add_argument("--slow", type=_floats, metavar="A,...", help="levels a of U(0,a)·π ('' = none)")
    p.add_argument("--alphas", type=_floats, metavar="α,...", help="guidance strengths (0 = plain prior; '' = raw only)")
    p.add_argument("--minutes", type=float, help="simulated minutes per setting (default 3; the paper: 20)")
    p.add_argument("--lanes", type=int, help="independent trial sequences per setting (default 1)")
    p.add_argument("--workers", type=int, help="processes (default 2)")
    add_engine_arguments(p)
    p.add_argument("--seed", type=int)
    p.add_argument("--expert", metavar="DIR", help="a trained ExpertPolicy folder (default: the scripted expert)")
    p.add_argument("--checkpoint", metavar="DIR", help="DexGen checkpoint (default: controller/checkpoints/default)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override SimEvalConfig, e.g. trial_cap_s=60 guidance.ddim_steps=8 wrist_orientation=tilted")


def main_sim(args: argparse.Namespace) -> int:
    # deferred: they pull in mujoco, torch, tqdm, which importing this module does not need
    from teleop_app.evaluation.sim import SimEvalConfig, run_sim_eval
    from teleop_app.overrides import apply_overrides

    try:
        cfg = apply_overrides(SimEvalConfig(), args.set)
        flags = {"objects": args.objects, "noisy_levels": args.noisy, "slow_levels": args.slow,
                 "guidance_strengths": args.alphas, "lanes": args.lanes, "workers": args.workers, "seed": args.seed,
                 "expert": args.expert, "budget_s": None if args.minutes is None else 60.0 * args.minutes}
        for k, v in flags.items():
            if v is not None:
                setattr(cfg, k, v)
        if args.checkpoint is not None:
            cfg.guidance.checkpoint = args.checkpoint
        apply_engine_arguments(cfg, args)
        for k in ("noisy_levels", "slow_levels", "guidance_strengths"):
            setattr(cfg, k, tuple(float(a) for a in getattr(cfg, k)))
        cfg.objects = tuple(cfg.objects)
        # deferred: it pulls in mujoco, torch, tqdm, which importing this module does not need
        from teleop_app.evaluation.sim import validate

        validate(cfg)
    except ValueError as e:
        print(f"dexgen eval sim: {e}", file=sys.stderr)
        return 2
    result = run_on_engine("dexgen eval sim", cfg, lambda: run_sim_eval(cfg, args.out, progress=not args.json))
    if result is None:
        return 2
    summary = {k: v for k, v in result.items() if k not in ("rows", "config")}
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"{len(result['rows'])} settings, {cfg.budget_s:.0f} s simulated each, {result['wall_s']:.0f} s wall")
    print(f"{'kind':6} {'a':>5} {'object':12} {'raw s':>7} " + " ".join(f"{'α=' + format(a, 'g'):>8}"
                                                                        for a in cfg.guidance_strengths))
    rows = result["rows"]
    for r in (r for r in rows if r["condition"] == "raw"):
        same = [x for x in rows if x["condition"] == "dexgen" and (x["expert_kind"], x["a"], x["object"]) ==
                (r["expert_kind"], r["a"], r["object"])]
        print(f"{r['expert_kind']:6} {r['a']:5g} {r['object']:12} {r['mean_duration_s']:7.1f} "
              + " ".join(f"{x['mean_duration_s']:8.1f}" for x in same))
    for r in (r for r in rows if r["condition"] == "reference"):
        print(f"{r['expert_kind']:6} {'':>5} {r['object']:12} {r['mean_duration_s']:7.1f}   "
              f"(reference, {r['goals_per_trial']:.2f} goals/trial)")
    if result["headline_ratio"] is not None:
        print(f"headline: ×{result['headline_ratio']:.2f} mean duration (geometric mean over settings) at the best "
              f"common α = {result['best_alpha']:g}")
    print(f"files in {args.out}")
    return 0


# ---- prior ---------------------------------------------------------------------------------------
def add_prior_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="dataset folder(s), comma-separated")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override DiagnosticsConfig, e.g. rows=1024 checkpoint=DIR guidance_strengths=[0,0.2]")


def main_prior(args: argparse.Namespace) -> int:
    # deferred: they pull in mujoco, which importing this module does not need
    from controller.data import DataFormatError
    from teleop_app.evaluation.prior import DiagnosticsConfig, run_diagnostics
    from teleop_app.overrides import apply_overrides

    try:
        cfg = apply_overrides(DiagnosticsConfig(data=args.data), args.set)
        cfg.guidance_strengths = tuple(float(a) for a in cfg.guidance_strengths)
        result = run_diagnostics(cfg)
    except (ValueError, DataFormatError) as e:
        print(f"dexgen eval prior: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{result['rows']} rows of {cfg.data}: recorded motion |Δx| {result['data_motion_mm']:.2f} mm")
    for a, r in result["per_alpha"].items():
        print(f"  α={a}: sampled |Δx| {r['sample_motion_mm']:.2f} mm, {r['to_command_mm']:.2f} mm from the recorded "
              f"Δx, joint targets {r['q_error_rad']:.3f} rad from the recorded")
    return 0


# ---- compare -------------------------------------------------------------------------------------
def add_compare_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("a", metavar="A", help="a `dexgen eval noisy --out` result, or an `eval tasks` result "
                   "(DIR/eval_tasks.json or DIR): the baseline")
    p.add_argument("b", metavar="B", help="another of the same kind, on the same seeds: the candidate")
    p.add_argument("--a", dest="cond_a", metavar="COND", help="noisy: A's condition, an α (0.2) or a reference name "
                   "(expert, noisy, hold, filtered); default: A's headline α. tasks: the condition both are compared "
                   "in (teleop+dexgen, the default, or teleop)")
    p.add_argument("--b", dest="cond_b", metavar="COND", help="noisy: B's condition, as --a (default: B's headline α)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")


def main_compare(args: argparse.Namespace) -> int:
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.evaluation.compare import (
        Condition,
        compare_results,
        compare_tasks_results,
        is_tasks_result,
        load_result,
    )

    try:
        result_a, result_b = load_result(args.a), load_result(args.b)
        if is_tasks_result(result_a) != is_tasks_result(result_b):
            raise ValueError("one is an eval tasks result and the other an eval noisy result")
        if is_tasks_result(result_a):
            if args.cond_b:
                raise ValueError("eval tasks results are compared in one condition: --a COND only")
            out = compare_tasks_results(result_a, result_b, args.cond_a or "teleop+dexgen")
        else:
            cond_a = Condition.parse(args.cond_a) if args.cond_a else None
            cond_b = Condition.parse(args.cond_b) if args.cond_b else None
            out = compare_results(result_a, result_b, cond_a, cond_b)
    except ValueError as e:
        print(f"dexgen eval compare: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out))
        return 0
    if out.get("kind") == "tasks":
        t = out["ttf"]
        print(f"B against A in {out['condition']}: {out['trials']} paired trials of {len(out['tasks'])} tasks "
              f"(seed {out['seed']})")
        print(f"  successes  {out['successes'][0]} → {out['successes'][1]}")
        print(f"  time-to-fall fraction {t['a']:.3f} → {t['b']:.3f}: {t['diff']:+.3f} ± {t['se']:.3f} "
              f"(95% CI {t['ci95'][0]:+.3f} to {t['ci95'][1]:+.3f})")
        print(f"  B held longer in {out['b_longer']}, shorter in {out['b_shorter']}, as long in {out['ties']}")
        for task, row in out["per_task"].items():
            print(f"  {task:24s} {row['successes'][0]}/{row['trials']} {row['ttf'][0]:.2f} → "
                  f"{row['successes'][1]}/{row['trials']} {row['ttf'][1]:.2f}")
        return 0
    h, g = out["hold_s"], out["goals"]
    print(f"B {out['b']} against A {out['a']}: {out['episodes']} paired episodes "
          f"(seed {out['seed']}, episodes {out['first_episode']}–{out['last_episode']})")
    print(f"  mean hold  {h['a']:.2f} → {h['b']:.2f} s: {h['diff']:+.2f} ± {h['se']:.2f} s "
          f"(95% CI {h['ci95'][0]:+.2f} to {h['ci95'][1]:+.2f}); median {out['median_hold_s'][0]:.2f} → "
          f"{out['median_hold_s'][1]:.2f} s")
    print(f"  goals/ep.  {g['a']:.2f} → {g['b']:.2f}: {g['diff']:+.2f} ± {g['se']:.2f} "
          f"(95% CI {g['ci95'][0]:+.2f} to {g['ci95'][1]:+.2f})")
    print(f"  B held longer in {out['b_longer']}, shorter in {out['b_shorter']}, as long in {out['ties']}")
    return 0


from teleop_app.commands.eval_diagnose import add_diagnose_arguments, main_diagnose  # noqa: E402
from teleop_app.commands.eval_tasks import add_tasks_arguments, main_tasks  # noqa: E402  (tasks: its own module)

EVALUATIONS = {
    "noisy": ("the noisy-expert experiment at one a: raw vs DexGen", add_noisy_arguments, main_noisy),
    "sim": ("the paper's simulated experiment: noisy and slow experts over a and α, CSV + plots", add_sim_arguments,
            main_sim),
    "tasks": ("the operator tasks with a synthetic operator: teleop vs teleop + DexGen, SR / TTF table",
              add_tasks_arguments, main_tasks),
    "prior": ("open-loop diagnostics on dataset rows: prior motion vs the data's, guidance following per α",
              add_prior_arguments, main_prior),
    "compare": ("two eval noisy (or two eval tasks) results on the same seeds, paired: hold and goals (tasks: "
                "successes and time-to-fall) differences",
                add_compare_arguments, main_compare),
    "diagnose": ("yardstick and MPC diagnostics: goal-draw margin, perturbations switched off, extra squeeze, MPC "
                 "screens, MPC prediction error", add_diagnose_arguments, main_diagnose),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    # The noisy options are also accepted before the evaluation's name (`dexgen eval --json noisy`), as they were
    # when `what` was a positional; SUPPRESS keeps the subparser from overwriting them.
    add_noisy_arguments(p, default=None)
    sub = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    for name, (help_text, add, _) in EVALUATIONS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        if name == "noisy":
            add(sp, default=argparse.SUPPRESS)
        else:
            add(sp)


def main(args: argparse.Namespace) -> int:
    return EVALUATIONS[args.what][2](args)
