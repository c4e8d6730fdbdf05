"""`dexgen datagen`: generate exploration transitions into shards (local processes, Ray tasks, or one worker of a
cluster array)."""
from __future__ import annotations

import argparse
import json
import logging

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default=None, help="output folder (default: the config's out_dir, data/explore)")
    p.add_argument("--job", default=None, help="job name, the shard name prefix")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local: --workers processes here; ray: one Ray task per tree (docs/data.md)")
    p.add_argument("--address", default="",
                   help="with --engine ray: the cluster (auto or HOST:PORT); empty: start Ray on this machine")
    p.add_argument("--workers", type=int, default=2,
                   help="local worker processes (ignored with --worker-index); with --engine ray only the partition "
                        "the shard names carry")
    p.add_argument("--worker-index", type=int, default=None,
                   help="run only worker k of --num-workers (one Slurm array task / Ray task); no manifest")
    p.add_argument("--num-workers", type=int, default=None, help="total workers of the job (with --worker-index)")
    p.add_argument("--rebuild-manifest", action="store_true", help="only rebuild manifest.json from the shards")
    p.add_argument("--refilter", default=None, metavar="SRC",
                   help="write --out from the expert dataset SRC under a stricter drop filter "
                        "(--set expert.drop_filter_steps=N, N at least SRC's); no simulation")
    p.add_argument("--minutes", type=float, default=None, help="stop after this wall time (rerun to continue)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, e.g. trees_per_object=20 or exploration.action_scale_rad=0.15")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def main(args: argparse.Namespace) -> int:
    import time

    # deferred: they pull in mujoco, which importing this module does not need
    from controller.data.datagen import DatagenConfig, run_local, run_ray, run_worker, summarize
    from controller.data.shards import DataFormatError, build_manifest
    from teleop_app.overrides import apply_overrides

    cfg = apply_overrides(DatagenConfig(), args.set)
    if args.out:
        cfg.out_dir = args.out
    if args.job:
        cfg.job = args.job
    deadline = time.monotonic() + args.minutes * 60 if args.minutes else None
    try:
        if args.refilter:
            # deferred: it pulls in mujoco, which importing this module does not need
            from controller.data.refilter import refilter_expert_dataset

            if not args.out:
                log.error("--refilter needs --out (a new folder)")
                return 2
            manifest = refilter_expert_dataset(args.refilter, args.out, cfg.expert.drop_filter_steps)
            summary = {"shards": manifest["num_shards"], **manifest["totals"]}
        elif args.rebuild_manifest:
            manifest = build_manifest(cfg.out_dir, cfg.job)
            summary = {"shards": manifest["num_shards"], **manifest["totals"]}
        elif args.worker_index is not None:
            if args.num_workers is None:
                log.error("--worker-index needs --num-workers")
                return 2
            t0 = time.monotonic()
            summary = summarize(run_worker(cfg, args.worker_index, args.num_workers, deadline=deadline),
                                time.monotonic() - t0)
        elif args.engine == "ray":
            summary = run_ray(cfg, address=args.address, workers=args.workers, deadline=deadline)
        else:
            summary = run_local(cfg, workers=args.workers, deadline=deadline)
    except (DataFormatError, ValueError, ConnectionError, FileExistsError) as exc:
        log.error("%s", exc)
        return 1
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            log.info("%s: %s", key, value)
    return 0
