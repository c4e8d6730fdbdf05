"""`dexgen bench NAME`: benchmarks that print their figures (`--json` for machines); teleop_app/benchmarks/.

Each bench's options are its `Config` dataclass's fields, set with `--set key=value` (defaults in the dataclass).
Exit status: 0 when every stated target is met, 1 when one is missed (the output's `missed` names it), 2 for a
usage error (an unknown option or key, a bench that needs something not given).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from pathlib import Path

from teleop_app import benchmarks
from teleop_app.benchmarks import ALONE, BENCHES, UsageError, format_targets, module

TARGET_MISSED, USAGE_ERROR = 1, 2


def config_file(name: str) -> str:
    """Where bench `name`'s Config is written, under teleop_app/benchmarks/: its module, or its package's __init__."""
    return f"{name}/__init__.py" if (Path(benchmarks.__file__).parent / name).is_dir() else f"{name}.py"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="what", required=True, metavar="NAME")
    for name, what in {**BENCHES, **ALONE}.items():
        # The keys are the fields of Config in teleop_app/benchmarks/NAME.py (or NAME/__init__.py); not imported here:
        # every `dexgen` command builds this parser. An unknown key's error lists them.
        b = sub.add_parser(name, help=what, description=what,
                           epilog=f"--set keys: the fields of Config in teleop_app/benchmarks/{config_file(name)} "
                                  "(docs/benchmarks.md)")
        b.add_argument("--json", action="store_true", help="print one JSON object")
        b.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                       help="override a field of this bench's Config (repeatable)")
    b = sub.add_parser("all", help=f"every bench but {', '.join(ALONE)}, each with its shorter `SHORT` settings",
                       description="Runs " + ", ".join(BENCHES) + "; prints {name: result}.")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--set", action="append", default=[], metavar="NAME.KEY=VALUE", dest="overrides",
                   help="override a field of one bench's Config, e.g. bus.n_rtt=500 (repeatable)")


def configs(what: str, overrides: list[str]) -> dict[str, object]:
    """{bench name: its Config} for `what` (one bench, or `all` with each bench's SHORT settings), overridden.
    Raises ValueError for an unknown key."""
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.overrides import apply_overrides

    if what != "all":
        return {what: apply_overrides(module(what).Config(), overrides)}
    out = {}
    for name in BENCHES:
        cfg_type = module(name).Config
        mine = [o.split(".", 1)[1] for o in overrides if o.split(".", 1)[0] == name and "." in o]
        out[name] = apply_overrides(cfg_type(**getattr(cfg_type, "SHORT", {})), mine)
    unknown = [o for o in overrides if o.split(".", 1)[0] not in BENCHES or "." not in o]
    if unknown:
        raise ValueError(f"`all` takes NAME.KEY=VALUE with NAME one of {', '.join(BENCHES)}; got {unknown}")
    return out


@contextlib.contextmanager
def _stdout_to_stderr(enabled: bool):
    """Send file descriptor 1 (this process's and any child's prints) to stderr while the benchmarks run."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def exit_status(results: dict[str, dict]) -> int:
    """The one rule: 0 when every stated target of every bench run is met, 1 otherwise."""
    return TARGET_MISSED if any(r.get("missed") for r in results.values()) else 0


def main(args: argparse.Namespace) -> int:
    import torch

    try:
        cfgs = configs(args.what, args.overrides)
    except ValueError as exc:
        print(f"dexgen bench {args.what}: {exc}", file=sys.stderr)
        return USAGE_ERROR
    torch.set_num_threads(1)  # benchmarks run on one pinned thread so figures compare across runs
    try:
        with _stdout_to_stderr(args.json):  # --json: stdout carries the one JSON object, nothing else
            results = {name: module(name).run(cfg) for name, cfg in cfgs.items()}
    except UsageError as exc:
        print(f"dexgen bench {args.what}: {exc}", file=sys.stderr)
        return USAGE_ERROR
    out = results if args.what == "all" else results[args.what]
    if args.json:
        print(json.dumps(out))
        for name, res in results.items():  # the figures beside their targets, for a reader of the terminal
            print(f"[{name}] {format_targets(res)}", file=sys.stderr)
    else:
        for name, res in results.items():
            print(f"[{name}]")
            fmt = getattr(module(name), "format_text", None)
            if fmt is not None:
                print(fmt(res))
            else:
                for k, v in res.items():
                    print(f"  {k}: {v}")
    return exit_status(results)
