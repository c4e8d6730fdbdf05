"""The `dexgen` command. Each subcommand lives in its own module and is imported only when used."""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Callable

# name -> (module, help). The module provides `add_arguments(parser)` and `main(args) -> int`.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("teleop_app.commands.run",
            "start the application's nodes: robot, input, retargeter, guidance (DexGen), console (web page), "
            "and recorder with --record"),
    "sim": ("teleop_app.commands.sim", "run the robot node with a scripted target driver"),
    "node": ("teleop_app.commands.node", "start one node alone"),
    "credentials": ("teleop_app.commands.credentials",
                    "a rig's bus credentials (made on first use); one role's files for an external program"),
    "grasps": ("teleop_app.commands.grasps", "generate an object's grasp cache (HeuristicSample + RRT), optionally physics-checked"),
    "datagen": ("teleop_app.commands.datagen", "collect physics-verified manipulation transitions into dataset shards"),
    "train": ("teleop_app.commands.train", "train the DexGen model on a dataset folder (one process, --nproc N, or under torchrun)"),
    "export": ("teleop_app.commands.export", "a deployable copy of a training checkpoint (EMA weights, no optimizer)"),
    "eval": ("teleop_app.commands.eval",
             "evaluations in simulation: noisy (one noise level), sim (noisy/slow sweep), tasks (operator tasks)"),
    "expert": ("teleop_app.commands.expert", "Anygrasp-to-Anygrasp PPO expert: train, or evaluate it / the scripted expert"),
    "trials": ("teleop_app.commands.trials", "user-study trials: new study, order, summary, CSV export"),
    "bench": ("teleop_app.commands.bench", "benchmarks that print their figures (--json for machines)"),
    "record": ("teleop_app.commands.record", "record the bus to a file (or a synthetic glove, no bus)"),
    "replay": ("teleop_app.commands.replay", "publish a recording's glove frames on the bus in real time"),
    "record-video": ("teleop_app.commands.record_video",
                     "track the hand in a video (MediaPipe) and write it as a glove recording"),
}

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dexgen", description=__doc__)
    parser.add_argument("--log-level", default="INFO", help="logging level (DEBUG, INFO, WARNING, ...)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        module = importlib.import_module(module_name)
        module.add_arguments(p)
        p.set_defaults(command_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format=LOG_FORMAT,
    )
    try:
        return int(args.command_module.main(args) or 0)
    except BrokenPipeError:  # `dexgen eval compare A B | head`: the reader left; not an error of ours
        # Point stdout at /dev/null so the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def run_standalone(name: str, description: str | None, add_arguments: Callable[[argparse.ArgumentParser], None],
                   command_main: Callable[[argparse.Namespace], int]) -> int:
    """`python -m teleop_app.commands.NAME`: one subcommand without the whole CLI, logging at INFO."""
    parser = argparse.ArgumentParser(prog=f"dexgen {name}", description=description)
    add_arguments(parser)
    logging.basicConfig(level=logging.INFO, format=LOG_FORMAT)
    return command_main(parser.parse_args())


if __name__ == "__main__":
    sys.exit(main())
