"""`dexgen eval diagnose NAME`: the yardstick and MPC diagnostics of docs/dexgen-diagnostics.md
(teleop_app/evaluation/diagnostics/). Each runs in this one process (one core), prints text or `--json`.

Registered in teleop_app/commands/eval.py's EVALUATIONS.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys

log = logging.getLogger(__name__)


def add_diagnose_arguments(p: argparse.ArgumentParser) -> None:
    from teleop_app.evaluation.diagnostics import DIAGNOSTICS

    sub = p.add_subparsers(dest="diagnostic", required=True, metavar="NAME")
    for name, what in DIAGNOSTICS.items():
        d = sub.add_parser(name, help=what, description=what,
                           epilog=f"--set keys: the fields of Config in teleop_app/evaluation/diagnostics/"
                                  f"{name.replace('-', '_')}.py and of episodes.Setup")
        d.add_argument("--json", action="store_true", help="print the result as one JSON object")
        d.add_argument("--out", help="also write the result to this JSON file")
        d.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override the diagnostic's Config, e.g. episodes=3 seed=0 'controllers=[\"hold\"]'")


def main_diagnose(args: argparse.Namespace) -> int:
    from teleop_app.evaluation.diagnostics import module
    from teleop_app.overrides import apply_overrides

    name = args.diagnostic
    mod = module(name)
    try:
        cfg = apply_overrides(mod.Config(), args.set or [])
        result = mod.run(cfg)
    except ValueError as exc:
        print(f"dexgen eval diagnose {name}: {exc}", file=sys.stderr)
        return 2
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    print(json.dumps(result) if args.json else mod.format_text(result))
    return 0
