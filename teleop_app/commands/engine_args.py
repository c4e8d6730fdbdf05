"""`--engine` / `--address` of the evaluation commands: where the episodes run (teleop_app/evaluation/pool.py)."""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from teleop_app.evaluation.pool import WorkerStartError


def add_engine_arguments(p: argparse.ArgumentParser, default=None) -> None:
    """--engine / --address: where the episodes run (RolloutSettings / TasksEvalConfig engine and ray_address)."""
    p.add_argument("--engine", choices=("local", "ray"), default=default,
                   help="local: --workers processes here (default); ray: one Ray task per episode")
    p.add_argument("--address", default=default, metavar="auto|HOST:PORT",
                   help="with --engine ray: the Ray cluster (default: start Ray on this machine)")


def connect_engine(cfg) -> None:
    """Engine ray: join (or start) Ray before any grasp cache or output is written; ConnectionError names the address."""
    if cfg.engine == "ray":
        # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
        from controller.ray_engine import connect

        connect(cfg.ray_address)


def run_on_engine(command: str, cfg, run: Callable[[], dict],
                  errors: tuple[type[Exception], ...] = (ConnectionError,)) -> dict | None:
    """Connect the engine, then run; one of `errors` (ConnectionError: no Ray cluster at the address) or a worker that
    could not start (WorkerStartError) is printed as `<command>: <why>` and gives None, so the command exits 2."""
    try:
        connect_engine(cfg)
        return run()
    except (*errors, WorkerStartError) as e:
        print(f"{command}: {e}", file=sys.stderr)
        return None


def apply_engine_arguments(cfg, args: argparse.Namespace) -> None:
    for flag, key in (("engine", "engine"), ("address", "ray_address")):
        if getattr(args, flag, None) is not None:
            setattr(cfg, key, getattr(args, flag))

