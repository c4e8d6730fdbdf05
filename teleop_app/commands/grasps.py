"""`dexgen grasps --object NAME --n N`: generate an object's grasp cache (HeuristicSample + RRT), optionally physics-checked."""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

log = logging.getLogger("dexgen.grasps")
DEFAULT_OUT = "data/grasps"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--object", required=True, metavar="NAME", help="object name (see controller.world.OBJECTS)")
    parser.add_argument("--n", type=int, required=True, help="number of grasps to generate")
    parser.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                        help=f"folder for NAME.npz + NAME.json (default {DEFAULT_OUT})")
    parser.add_argument("--seed", type=int, default=0, help="random seed (generation and hold check)")
    parser.add_argument("--hold-check", type=int, default=0, metavar="K",
                        help="simulate K random grasps afterwards and report the fraction that holds")
    parser.add_argument("--filter", action="store_true", help="simulate every grasp and keep only those that hold")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override GraspPipelineConfig, e.g. --set gen.nfo_threshold=0.01 --set hold.tip_squeeze_m=0.03")


def main(args: argparse.Namespace) -> int:
    # deferred: they pull in mujoco, which importing this module does not need
    from controller.grasps import GraspPipelineConfig, check_hold, filter_by_hold, generate_grasps
    from controller.world import get_object
    from teleop_app.overrides import apply_overrides

    try:
        get_object(args.object)
        cfg = apply_overrides(GraspPipelineConfig(), args.set)
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    if args.n < 1:
        log.error("--n must be >= 1")
        return 2
    cache = generate_grasps(args.object, args.n, cfg.gen, seed=args.seed, progress=not args.no_progress)
    stats = cache.meta["stats"]
    counts = cache.counts()
    log.info("%s: %d grasps in %.1f s: %.1f grasps/s overall; %d from HeuristicSample (%.1f/s), %d from RRT (%.1f/s)",
             args.object, len(cache), stats["elapsed_s"], stats["grasps_per_s"], counts["n_heuristic"],
             stats["heuristic_grasps_per_s"], counts["n_rrt"], stats["rrt_grasps_per_s"])
    summary = {"object": args.object, **counts, "grasps_per_s": stats["grasps_per_s"],
               "heuristic_grasps_per_s": stats["heuristic_grasps_per_s"], "rrt_grasps_per_s": stats["rrt_grasps_per_s"]}
    if args.hold_check > 0:
        result = check_hold(cache, args.hold_check, seed=args.seed, cfg=cfg.hold)
        cache.meta["hold_check"] = {k: result[k] for k in ("n", "n_held", "fraction", "by_source", "config")}
        summary["hold_fraction"] = result["fraction"]
        log.info("hold check: %d/%d held (%.0f%%) %s", result["n_held"], result["n"], 100 * result["fraction"],
                 result["by_source"])
    if args.filter:
        before = len(cache)
        cache = filter_by_hold(cache, seed=args.seed, cfg=cfg.hold)
        summary["n_after_filter"] = len(cache)
        log.info("filter_by_hold kept %d of %d grasps", len(cache), before)
        if len(cache) == 0:
            log.error("no grasp held; nothing written")
            return 1
    path = cache.save(Path(args.out) / f"{args.object}.npz")
    summary["path"] = str(path)
    log.info("wrote %s (+ %s)", path, path.with_suffix(".json").name)
    if args.json:
        sys.stdout.write(json.dumps(summary) + "\n")
    return 0
