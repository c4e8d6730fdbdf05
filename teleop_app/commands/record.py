"""`dexgen record OUT`: record the rig's bus (every topic by default) to a file, or a synthetic glove straight to a file."""
from __future__ import annotations

import argparse
import logging
import sys

from teleop_app.commands.node import add_topology_arguments, open_tool_bus, topology_from_args

log = logging.getLogger("dexgen.record")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", help="recording to write (relative paths are inside --root)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds to record (bus: default until Ctrl-C; --synthetic: default one script pass)")
    parser.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                        help="topics or key patterns to record, e.g. glove/frame 'health/*' (default: all)")
    parser.add_argument("--synthetic", metavar="SCRIPT", default=None,
                        help="no bus: write the synthetic glove performing SCRIPT (demo, a sample name, a gesture)")
    parser.add_argument("--seed", type=int, default=0, help="--synthetic: the operator's random seed")
    parser.add_argument("--rate-hz", type=float, default=60.0, help="--synthetic: frame rate")
    parser.add_argument("--root", default=None, metavar="DIR", help="folder recordings must stay in (default: recordings/)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing file")
    add_topology_arguments(parser)
    parser.add_argument("--join", action="store_true",
                        help="join as a tool (ephemeral port) instead of taking the rig's `recorder` slot")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a RecorderNodeConfig field, e.g. --set flush_interval_s=0.05")


def _record_synthetic(args: argparse.Namespace) -> int:
    # deferred: they pull in mujoco, tqdm, which importing this module does not need
    from teleop_app.glove.samples import write_synthetic_recording
    from teleop_app.glove.scripts import named_script
    from teleop_app.glove.synthetic import SyntheticGloveConfig
    from teleop_app.recording import resolve_recording_path

    path = resolve_recording_path(args.out, args.root, must_exist=False)
    if path.exists() and not args.overwrite:
        log.error("%s exists (use --overwrite to replace it)", path)
        return 2
    base = named_script(args.synthetic)
    # Longer than one pass: the script repeats rather than freezing on its last gesture.
    duration = base.duration_s if args.duration is None else args.duration
    script = named_script(args.synthetic, loop=duration > base.duration_s or base.loop)
    config = SyntheticGloveConfig(seed=args.seed, rate_hz=args.rate_hz, source=f"synthetic:{args.synthetic}")
    path.parent.mkdir(parents=True, exist_ok=True)
    n = write_synthetic_recording(path, script, config, f"dexgen record --synthetic {args.synthetic}",
                                  duration_s=duration, overwrite=args.overwrite, progress=True)
    log.info("wrote %d synthetic glove frames (%.1f s of %r at %.0f Hz) to %s (%d bytes)", n, duration,
             args.synthetic, args.rate_hz, path, path.stat().st_size)
    return 0


def _record_bus(args: argparse.Namespace) -> int:
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.nodes.recorder import RecorderNodeConfig, check_patterns, serve
    from teleop_app.overrides import apply_overrides
    from teleop_app.recording import resolve_recording_path

    cfg = RecorderNodeConfig(out=args.out, root=args.root or "", topics=list(args.topics or []),
                             duration_s=args.duration or 0.0, overwrite=args.overwrite)
    cfg = apply_overrides(cfg, args.set)
    check_patterns(cfg.topics)
    if cfg.out:  # fail on a bad path before the bus is up (the node checks again)
        path = resolve_recording_path(cfg.out, cfg.root or None, must_exist=False)
        if path.exists() and not cfg.overwrite:
            raise FileExistsError(f"{path} exists (use --overwrite to replace it)")
    topology = topology_from_args(args)
    bus = open_tool_bus(topology, "recorder", args.join, "records alongside it")
    if bus is None:
        return 2
    with bus:
        serve(cfg, bus)
    return 0


def main(args: argparse.Namespace) -> int:
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.recording import UnsafePathError

    try:
        return _record_synthetic(args) if args.synthetic else _record_bus(args)
    except (UnsafePathError, FileExistsError, ValueError) as exc:
        log.error("%s", exc)
        return 2


if __name__ == "__main__":  # `python -m teleop_app.commands.record`: the same command without the whole CLI
    from teleop_app.cli import run_standalone

    sys.exit(run_standalone("record", __doc__, add_arguments, main))
