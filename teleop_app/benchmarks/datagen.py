"""Data-generation throughput (`dexgen bench datagen`): kept transitions per second of the full pipeline (explore, filter, write shards)."""

from __future__ import annotations

import logging
import tempfile
import time
from dataclasses import dataclass
from typing import ClassVar

from controller.data.datagen import DatagenConfig, SeedProvider, prepare_job, run_local
from controller.data.exploration import Explorer
from controller.world import TRAIN_OBJECTS
from teleop_app.benchmarks import at_least, with_targets

log = logging.getLogger(__name__)


TRANSITIONS_PER_S_TARGET = 1000.0  # on 2 cores (docs/data.md: not met)


@dataclass
class Config:
    seconds: float = 30.0  # wall seconds of collection
    workers: int = 2  # worker processes
    nodes_per_tree: int = 1000
    SHORT: ClassVar[dict] = {"seconds": 20.0}  # under `dexgen bench all`


def run(cfg: Config) -> dict:
    """Run `workers` datagen processes for `seconds` over all train objects and palm orientations; returns figures.

    Fallback grasp seeds are built first (a one-time cost per job, reported as `setup_s`, not in the rate);
    `transitions_per_s` = rows written / wall time of the worker phase (process start, world builds, exploration,
    drop filter, shard writes). Also logged.
    """
    seconds, workers, nodes_per_tree = cfg.seconds, cfg.workers, cfg.nodes_per_tree

    with tempfile.TemporaryDirectory(prefix="dexgen-bench-") as out:
        cfg = DatagenConfig(job="bench", out_dir=out, trees_per_object=1000, nodes_per_tree=nodes_per_tree)
        prepare_job(cfg)
        t0 = time.monotonic()
        provider = SeedProvider(cfg)
        for name in TRAIN_OBJECTS:
            provider.get(Explorer(name, cfg.exploration))
        setup_s = time.monotonic() - t0
        t1 = time.monotonic()
        summary = run_local(cfg, workers=workers, deadline=t1 + seconds, show_progress=False, rebuild=False)
        wall = time.monotonic() - t1
    result = {
        "transitions_per_s": round(summary["transitions"] / wall, 1),
        "transitions": summary["transitions"],
        "wall_s": round(wall, 2),
        "workers": workers,
        "transitions_per_cpu_s": summary["transitions_per_cpu_s"],  # per busy core, whatever else runs
        "worker_cpu_s": summary["worker_cpu_s"],
        "setup_s": round(setup_s, 2),
        "attempts_per_s": round(summary["attempts"] / wall, 1),
        "keep_rate": summary["keep_rate"],
        "drop_rate": summary["drop_rate"],
        "reject_rates": summary["reject_rates"],
        "trees": summary["units"],
        "objects": summary["objects"],
    }
    log.info("datagen bench: %s", result)
    return with_targets(result, {"transitions_per_s": at_least(result["transitions_per_s"], TRANSITIONS_PER_S_TARGET)})
