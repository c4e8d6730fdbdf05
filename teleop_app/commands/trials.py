"""`dexgen trials ...`: create a study, print a participant's order, summarise the log as the paper's table, export CSV."""
from __future__ import annotations

import argparse
import json
import logging
import sys

log = logging.getLogger("dexgen.trials")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="trials_command", required=True, metavar="ACTION")
    study_help = "study folder, or a name under studies/"

    p = sub.add_parser("new", help="create a study folder with study.json and its counterbalanced order")
    p.add_argument("study", metavar="STUDY", help=study_help)
    p.add_argument("--tasks", nargs="+", required=True, metavar="TASK")
    p.add_argument("--participants", nargs="*", default=[], metavar="ID")
    p.add_argument("--conditions", nargs="+", default=None, metavar="COND",
                   help="default: teleop teleop+dexgen")
    p.add_argument("--blind", action="store_true", help="show conditions as A/B; the key stays in study.json")
    p.add_argument("--episode-length", type=float, default=60.0, metavar="S", help="episode length, seconds")
    p.add_argument("--familiarization", type=float, default=1800.0, metavar="S",
                   help="familiarization time per condition, seconds (paper: 30 min)")
    p.add_argument("--design", choices=("blocked", "cells"), default="blocked",
                   help="blocked: condition blocks, each with every task; cells: one Latin square over task x condition")
    p.add_argument("--repetitions", type=int, default=1, help="trials per task x condition")
    p.add_argument("--overwrite", action="store_true", help="replace an existing study.json (the log is kept)")

    p = sub.add_parser("add-participant", help="append a participant (their order follows from their position)")
    p.add_argument("study", metavar="STUDY", help=study_help)
    p.add_argument("participant", metavar="PARTICIPANT")

    p = sub.add_parser("order", help="print a participant's trial order")
    p.add_argument("study", metavar="STUDY", help=study_help)
    p.add_argument("participant", metavar="PARTICIPANT")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--unblind", action="store_true", help="show conditions, not the A/B labels")

    p = sub.add_parser("summary", help="success rate and time-to-fall / episode length per task x condition")
    p.add_argument("study", metavar="STUDY", help=study_help)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--participant", default=None, metavar="ID", help="that participant's trials only")

    p = sub.add_parser("export", help="one CSV row per finished trial, and the summary table beside it")
    p.add_argument("study", metavar="STUDY", help=study_help)
    p.add_argument("out", metavar="OUT.csv", help="the CSV; the table goes to OUT.summary.txt")
    p.add_argument("--participant", default=None, metavar="ID", help="that participant's trials only")


def _new(args: argparse.Namespace) -> int:
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.trials import DEFAULT_CONDITIONS, Study, StudyConfig, resolve_study_dir

    directory = resolve_study_dir(args.study)
    cfg = StudyConfig(name=directory.name, tasks=args.tasks, conditions=args.conditions or list(DEFAULT_CONDITIONS),
                      participants=args.participants, episode_length_s=args.episode_length,
                      familiarization_s=args.familiarization, blinded=args.blind, design=args.design,
                      repetitions=args.repetitions)
    study = Study.create(directory, cfg, overwrite=args.overwrite)
    print(f"study {cfg.name!r} at {study.dir}")
    for p in cfg.participants:
        print(f"  {p}: " + ", ".join(f"{s.task}/{s.label}" for s in study.order(p)))
    return 0


def _order(args: argparse.Namespace) -> int:
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.trials import Study, resolve_study_dir

    study = Study.load(resolve_study_dir(args.study))
    slots = study.order(args.participant)
    if args.json:
        rows = [s.to_dict() if args.unblind else {k: v for k, v in s.to_dict().items() if k != "condition"}
                for s in slots]
        print(json.dumps({"participant": args.participant, "order": rows}))
        return 0
    for s in slots:
        shown = f"{s.condition} ({s.label})" if args.unblind and s.label != s.condition else s.label
        rep = f"  #{s.repetition + 1}" if study.config.repetitions > 1 else ""
        print(f"{s.index + 1:3d}. {s.task:<24} {shown}{rep}")
    return 0


def main(args: argparse.Namespace) -> int:
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.trials import Study, StudyError, export_csv, format_table, resolve_study_dir, summarize
    from teleop_app.trials.summary import summary_path_for

    try:
        action = args.trials_command
        if action == "new":
            return _new(args)
        if action == "order":
            return _order(args)
        if action == "add-participant":
            study = Study.load(resolve_study_dir(args.study))
            i = study.add_participant(args.participant)
            print(f"{args.participant} is participant {i + 1} of {study.config.name!r}")
            return 0
        if action == "summary":
            study = Study.load(resolve_study_dir(args.study))
            if args.participant is not None and args.participant not in study.config.participants:
                raise StudyError(f"participant {args.participant!r} is not in study {study.config.name!r}")
            summary = summarize(study, participant=args.participant)
            print(json.dumps(summary.to_dict()) if args.json else format_table(summary))
            return 0
        if action == "export":
            n = export_csv(resolve_study_dir(args.study), args.out, participant=args.participant)
            print(f"{n} trials written to {args.out} (summary table: {summary_path_for(args.out)})")
            return 0
        log.error("unknown action %r", action)
        return 2
    except (StudyError, FileNotFoundError, FileExistsError) as exc:
        log.error("%s", exc)
        return 2


if __name__ == "__main__":  # `python -m teleop_app.commands.trials`: the same command without the whole CLI
    from teleop_app.cli import run_standalone

    sys.exit(run_standalone("trials", __doc__, add_arguments, main))
