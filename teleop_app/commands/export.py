"""`dexgen export SRC DST`: a deployable copy of a training checkpoint (EMA weights only, no optimizer state)."""
from __future__ import annotations

import argparse
import json
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", help="a checkpoint folder written by dexgen train")
    p.add_argument("dst", help="where to write the exported checkpoint (e.g. controller/checkpoints/default)")
    p.add_argument("--raw", action="store_true", help="export the raw weights instead of the EMA weights")
    p.add_argument("--note", default="", help="free text stored in the checkpoint's extra.data (where it came from)")


def main(args: argparse.Namespace) -> int:
    # deferred: it pulls in mujoco, torch, tqdm, which importing this module does not need
    from controller.model import export_checkpoint

    try:
        out = export_checkpoint(args.src, args.dst, use_ema=not args.raw,
                                extra={"data": args.note} if args.note else None)
    except (OSError, ValueError, KeyError) as e:
        print(f"dexgen export: cannot export {args.src}: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"exported": str(out)}))
    return 0
