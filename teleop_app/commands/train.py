"""`dexgen train`: train the DexGen model on a dataset folder, in one process or data-parallel under torchrun."""
from __future__ import annotations

import argparse
import logging
import os
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported inside the functions, so `dexgen --help` does not load torch
    from controller.model.train import TrainRunConfig

MODULE = "teleop_app.commands.train"  # not __name__: that is "__main__" under torchrun / python -m
log = logging.getLogger(MODULE)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True,
                   help="dataset folder with manifest.json (dexgen datagen --out); several as A,B are read as one")
    p.add_argument("--config", default=None, help="model config: default | paper | toy (default: default)")
    p.add_argument("--out", required=True, help="run folder: the checkpoint goes here, and training resumes from it")
    p.add_argument("--steps", type=int, default=None, help="total optimizer steps, including those before a resume")
    p.add_argument("--batch-size", type=int, default=None, help="batch size per process")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override, e.g. train.lr=1e-3, train.val_every=500, val_fraction=0.1, "
                        "model_overrides={\"unet_hidden\":128}")
    p.add_argument("--no-resume", action="store_true", help="start over even if --out holds a checkpoint")
    p.add_argument("--nproc", type=int, default=1,
                   help="data-parallel processes on this machine: re-runs itself under torchrun --standalone")
    p.add_argument("--nnodes", type=int, default=1,
                   help="machines in the job (each runs this command with --nproc processes); needs --rdzv-endpoint")
    p.add_argument("--rdzv-endpoint", default="", metavar="HOST:PORT",
                   help="torchrun's c10d rendezvous (on one node of the job, e.g. the first Slurm node)")
    p.add_argument("--rdzv-id", default="dexgen", help="rendezvous job id: the same on every node (e.g. $SLURM_JOB_ID)")
    p.add_argument("--node-rank", type=int, default=None,
                   help="this machine's rank (optional: the c10d rendezvous assigns one; rank 0 saves)")
    p.add_argument("--json", action="store_true", help="print the final summary as one JSON object")


def build_run_config(args: argparse.Namespace) -> "TrainRunConfig":
    """The run config from defaults, --config/--steps/--batch-size and --set (the flags win over --set)."""
    # deferred: they pull in mujoco, torch, tqdm, which importing this module does not need
    from controller.model.train import TrainRunConfig
    from teleop_app.overrides import apply_overrides

    cfg = apply_overrides(TrainRunConfig(), args.set)
    if args.config:
        cfg.model = args.config
    if args.steps is not None:
        cfg.train.steps = args.steps
    if args.batch_size is not None:
        cfg.batch_size = args.batch_size
    return cfg


def main(args: argparse.Namespace) -> int:
    if (args.nproc > 1 or args.nnodes > 1 or args.rdzv_endpoint) and "LOCAL_RANK" not in os.environ:
        if args.nnodes > 1 and not args.rdzv_endpoint:
            log.error("--nnodes %d needs --rdzv-endpoint HOST:PORT (a node every machine of the job reaches)",
                      args.nnodes)
            return 2
        return _spawn_torchrun(args)

    import json
    import time
    from dataclasses import asdict

    # deferred: they pull in mujoco, torch, tqdm, which importing this module does not need
    from controller.data import DataFormatError
    from controller.model.config import config_by_name
    from controller.model.distributed import folder_datasets, init_distributed, shutdown_distributed
    from controller.model.train import train

    t0 = time.monotonic()
    try:
        run = build_run_config(args)
        model_config = config_by_name(run.model, **run.model_overrides)
    except (ValueError, TypeError) as exc:
        log.error("%s", exc)
        return 2
    ctx = init_distributed()
    if not ctx.is_main:
        logging.getLogger().setLevel(logging.WARNING)  # one voice: rank 0 logs, the others only warn
    try:
        # A resumed run reshuffles from a new seed, so it does not replay the first epochs' batch order.
        data = folder_datasets(args.data, ctx, batch_size=run.batch_size, val_fraction=run.val_fraction,
                               seed=run.train.seed + _checkpoint_step(args.out), buffer_shards=run.buffer_shards)
        result = train(model_config, data.train, train_config=run.train, out_dir=args.out,
                       val_data=data.val if ctx.is_main else None, data_manifest_hash=data.manifest_hash,
                       resume=not args.no_resume, dist_context=ctx)
    except (DataFormatError, ValueError, FileNotFoundError) as exc:
        log.error("%s", exc)
        shutdown_distributed(ctx)
        return 1
    summary = {
        "steps": result.step, "start_step": result.start_step, "world_size": result.world_size,
        "device": str(ctx.device), "config": model_config.name,
        "train_loss": result.last_losses.get("loss"),
        "val_loss": result.val_history[-1][1] if result.val_history else None,
        "wall_time_s": round(time.monotonic() - t0, 3), "train_time_s": round(result.wall_time_s, 3),
        "transitions_seen": result.transitions_seen, "data_split": data.split,
        "data_manifest_hash": data.manifest_hash, "checkpoint": str(args.out),
    }
    if ctx.is_main:
        if args.json:
            print(json.dumps(summary))
        else:
            for key, value in summary.items():
                log.info("%s: %s", key, value)
        log.debug("run config: %s", asdict(run))
    shutdown_distributed(ctx)
    return 0


def _checkpoint_step(out: str) -> int:
    """The step of the checkpoint in `out` (0 if none), read from its JSON without loading weights."""
    import json
    from pathlib import Path

    # deferred: it pulls in mujoco, torch, tqdm, which importing this module does not need
    from controller.model.checkpoint import META_FILE

    path = Path(out) / META_FILE
    try:
        return int(json.loads(path.read_text()).get("step", 0))
    except (OSError, ValueError):
        return 0


def _spawn_torchrun(args: argparse.Namespace) -> int:
    """Run this module under torchrun with the same arguments: `--standalone` on one machine, or `--nnodes N` with a
    c10d rendezvous at --rdzv-endpoint (every node runs the same command)."""
    import subprocess

    if args.rdzv_endpoint:
        launch = [f"--nnodes={args.nnodes}", "--rdzv_backend=c10d", f"--rdzv_endpoint={args.rdzv_endpoint}",
                  f"--rdzv_id={args.rdzv_id}"]
        if args.node_rank is not None:
            launch.append(f"--node_rank={args.node_rank}")
    else:
        launch = ["--standalone"]
    argv = [sys.executable, "-m", "torch.distributed.run", *launch, f"--nproc_per_node={args.nproc}",
            "-m", MODULE, "--data", str(args.data), "--out", str(args.out)]
    if args.config:
        argv += ["--config", args.config]
    if args.steps is not None:
        argv += ["--steps", str(args.steps)]
    if args.batch_size is not None:
        argv += ["--batch-size", str(args.batch_size)]
    for item in args.set:
        argv += ["--set", item]
    if args.no_resume:
        argv.append("--no-resume")
    if args.json:
        argv.append("--json")
    argv += ["--log-level", logging.getLevelName(logging.getLogger().getEffectiveLevel())]
    log.info("spawning %s", " ".join(argv))
    return subprocess.call(argv)


def _standalone(argv: list[str] | None = None) -> int:
    """Entry point for `torchrun -m teleop_app.commands.train ...` (and `python -m`)."""
    parser = argparse.ArgumentParser(prog="dexgen train", description=__doc__)
    parser.add_argument("--log-level", default="INFO", help="logging level (DEBUG, INFO, WARNING, ...)")
    add_arguments(parser)
    args = parser.parse_args(argv)
    rank = os.environ.get("RANK", "0")
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        format=f"%(asctime)s %(levelname)s [rank {rank}] %(name)s: %(message)s")
    return main(args)


if __name__ == "__main__":
    sys.exit(_standalone())
