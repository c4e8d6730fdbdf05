"""Dataset generation workers: work units (object, palm orientation, seed) -> one exploration tree -> one shard."""

from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing as mp
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller import ray_engine
from controller.grasps.cache import SHIPPED_GRASP_DIR
from controller.process_local import ProcessLocal
from controller.world import OBJECTS, TRAIN_OBJECTS

from .expert_rollouts import ExpertDataConfig, ExpertRecorder
from .exploration import ORIENTATIONS, ExplorationConfig, Explorer
from .seeds import GraspSeed, build_fallback_seeds, find_grasp_cache, load_grasp_cache, save_grasp_cache
from .shards import (
    JOB_CONFIG_NAME,
    build_manifest,
    check_shard_versions,
    clean_temp_files,
    completed_units,
    load_json,
    shard_name,
    write_json,
    write_shard,
)

log = logging.getLogger(__name__)


@dataclass
class DatagenConfig:
    """One dataset job: which objects and palm orientations, how many trees of what size, where to write."""

    job: str = "explore"
    source: str = "explore"  # explore: physics-verified exploration trees; expert: goal-directed expert episodes
    out_dir: str = "data/explore"
    objects: tuple[str, ...] = TRAIN_OBJECTS
    orientations: tuple[str, ...] = ORIENTATIONS
    trees_per_object: int = 6  # work units = objects × trees_per_object (orientations cycle)
    nodes_per_tree: int = 2000  # kept states per tree (≈ rows per shard)
    seed: int = 0
    grasp_cache_dir: str = ""  # folder with <object>.npz grasp caches; empty: fallback seeds built here
    fallback_seeds: int = 6
    keep_dropped: bool = False  # write rows with drop_flag=1 too (the reader skips them by default)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    expert: ExpertDataConfig = field(default_factory=ExpertDataConfig)

    @property
    def num_units(self) -> int:
        return len(self.objects) * self.trees_per_object


@dataclass(frozen=True)
class WorkUnit:
    """One tree; its index fixes the object, orientation, random seed and shard name."""

    index: int
    object_name: str
    orientation: str
    seed: int


def work_unit(cfg: DatagenConfig, index: int) -> WorkUnit:
    """Unit `index` of the job: objects vary fastest, then orientations, so any prefix of units is balanced."""
    n_obj = len(cfg.objects)
    obj = cfg.objects[index % n_obj]
    orientation = cfg.orientations[(index // n_obj) % len(cfg.orientations)]
    seed = int(np.random.SeedSequence([cfg.seed, index]).generate_state(1)[0])
    return WorkUnit(index, obj, orientation, seed)


def units_for_worker(cfg: DatagenConfig, worker_index: int, num_workers: int) -> list[WorkUnit]:
    """Static round-robin partition: worker k takes units k, k + n, ... (a Slurm array task or Ray task each)."""
    if not 0 <= worker_index < num_workers:
        raise ValueError(f"worker index {worker_index} not in 0..{num_workers - 1}")
    return [work_unit(cfg, u) for u in range(worker_index, cfg.num_units, num_workers)]


def config_to_dict(cfg: DatagenConfig) -> dict:
    """JSON-ready config (tuples become lists, as they come back from job.json) plus the object id table."""
    out = dataclasses.asdict(cfg)
    out["objects_all"] = list(OBJECTS)
    return json.loads(json.dumps(out))


def prepare_job(cfg: DatagenConfig) -> Path:
    """Create the output folder and write the job config once (a rerun must use the same config); refuse a folder
    with shards of another schema version, naming the file."""
    root = Path(cfg.out_dir)
    if root.is_dir():
        check_shard_versions(root, cfg.job)  # before any work: the manifest at the end would refuse them anyway
    root.mkdir(parents=True, exist_ok=True)
    path = root / JOB_CONFIG_NAME
    mine = config_to_dict(cfg)
    if path.exists():
        theirs = load_json(path)
        if theirs != mine:
            diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
            raise ValueError(f"{path}: a job with a different config already writes here (differs in {diff})")
    else:
        write_json(path, mine)
    return root


class SeedProvider:
    """Grasp seeds per object: the grasp cache if there is one, else fallback seeds saved under `<out>/seeds/`."""

    def __init__(self, cfg: DatagenConfig) -> None:
        self.cfg = cfg
        self._cache: dict[str, list[GraspSeed]] = {}

    def get(self, explorer: Explorer) -> list[GraspSeed]:
        name = explorer.object_name
        if name in self._cache:
            return self._cache[name]
        cache = find_grasp_cache(self.cfg.grasp_cache_dir, name)
        fallback = Path(self.cfg.out_dir) / "seeds" / f"{name}.npz"
        if cache is not None:
            seeds = load_grasp_cache(cache)
        elif fallback.exists():
            seeds = load_grasp_cache(fallback)
        else:
            # Deterministic in (job seed, object), so every worker that builds them builds the same ones.
            rng = np.random.default_rng([self.cfg.seed, list(OBJECTS).index(name)])
            seeds = build_fallback_seeds(explorer.world, self.cfg.fallback_seeds, rng)
            if seeds:
                save_grasp_cache(fallback, seeds)
        self._cache[name] = seeds
        return seeds


@dataclass
class UnitResult:
    """What one unit produced (the per-worker summary adds these up)."""

    unit: int
    object_name: str
    orientation: str
    rows: int
    stats: dict
    seconds: float


def run_unit(cfg: DatagenConfig, unit: WorkUnit, worker_index: int, explorers: dict[str, Explorer],
             seeds: SeedProvider, deadline: float | None = None, write: bool = True) -> UnitResult:
    """Grow the unit's tree and write its shard (an empty shard if no seed held: the unit is still done)."""
    if cfg.source == "expert":
        return _run_expert_unit(cfg, unit, worker_index, explorers, deadline, write)
    t0 = time.monotonic()
    explorer = explorers.get(unit.object_name)
    if explorer is None:
        explorer = explorers[unit.object_name] = Explorer(unit.object_name, cfg.exploration)
    explorer.set_seeds(seeds.get(explorer))
    tree = explorer.start_tree(unit.seed, unit.orientation, cfg.nodes_per_tree) if explorer.seeds else None
    object_id = list(OBJECTS).index(unit.object_name)
    if tree is None:
        log.warning("unit %d (%s, palm %s): no seed grasp held; writing an empty shard", unit.index,
                    unit.object_name, unit.orientation)
        rows = explorer.empty_samples()
        stats = {"attempts": 0, "kept": 0, "start_failed": 1}
    else:
        explorer.grow(tree, max_nodes=cfg.nodes_per_tree, deadline=deadline)
        rows = explorer.samples(tree, tree_id=unit.index, object_id=object_id)
        stats = dict(tree.stats, start_failed=0, rows_before_filter=len(rows["mode"]),
                     drop_filtered=int(rows["drop_flag"].sum()))
    return _finish_unit(cfg, unit, worker_index, rows, stats, t0, write, unit.orientation, {})


def _finish_unit(cfg: DatagenConfig, unit: WorkUnit, worker_index: int, rows: dict, stats: dict, t0: float,
                 write: bool, orientation: str, meta_extra: dict) -> UnitResult:
    """Every source's last steps: the drop filter (unless keep_dropped), the unit's stats, its shard."""
    if not cfg.keep_dropped:
        keep = rows["drop_flag"] == 0
        rows = {k: v[keep] for k, v in rows.items()}
    n = len(rows["mode"])
    stats["mode1"] = int(np.count_nonzero(rows["mode"] == 1))
    seconds = time.monotonic() - t0
    stats["seconds"] = round(seconds, 3)
    if write:
        meta = {"job": cfg.job, "unit": unit.index, "worker": worker_index, "object": unit.object_name,
                "orientation": orientation, "seed": unit.seed, **meta_extra, "stats": stats}
        write_shard(Path(cfg.out_dir) / shard_name(cfg.job, worker_index, unit.index), rows, meta)
    return UnitResult(unit.index, unit.object_name, orientation, n, stats, seconds)


def expert_cache_dir(cfg: DatagenConfig) -> str:
    return cfg.grasp_cache_dir or SHIPPED_GRASP_DIR


def _run_expert_unit(cfg: DatagenConfig, unit: WorkUnit, worker_index: int, recorders: dict,
                     deadline: float | None, write: bool) -> UnitResult:
    """One unit of expert episodes on the unit's object (the palm orientation is the task's random wrist)."""
    t0 = time.monotonic()
    key = ("expert", unit.object_name)
    if key not in recorders:
        recorders[key] = ExpertRecorder(unit.object_name, cfg.expert, expert_cache_dir(cfg), seed=cfg.seed)
    rows, stats = recorders[key].run(unit.seed, tree_id=unit.index, object_id=list(OBJECTS).index(unit.object_name),
                                     deadline=deadline)
    stats["rows_before_filter"] = len(rows["mode"])
    stats["drop_filtered"] = int(rows["drop_flag"].sum())
    stats["attempts"] = stats["kept"] = stats["steps"]
    return _finish_unit(cfg, unit, worker_index, rows, stats, t0, write, "random", {"source": "expert"})


def prepare_expert_caches(cfg: DatagenConfig) -> None:
    """Build missing grasp caches once, before workers start (two workers must not write the same cache)."""
    if cfg.source != "expert":
        return
    # deferred: it pulls in torch, which importing this module does not need
    from controller.experts.loading import grasp_cache

    for name in cfg.objects:
        grasp_cache(name, expert_cache_dir(cfg), cfg.seed)


def run_worker(cfg: DatagenConfig, worker_index: int = 0, num_workers: int = 1, progress=None,
               deadline: float | None = None, max_units: int | None = None) -> list[UnitResult]:
    """Worker k of n: skip units whose shard exists, run the rest in order. Safe to rerun after a crash.

    `progress` (a multiprocessing queue or None) receives one UnitResult per finished unit.
    """
    root = prepare_job(cfg)
    clean_temp_files(root)
    done = completed_units(root, cfg.job)
    todo = [u for u in units_for_worker(cfg, worker_index, num_workers) if u.index not in done]
    if max_units is not None:
        todo = todo[:max_units]
    log.info("worker %d/%d: %d units to do (%d of the job already done)", worker_index, num_workers, len(todo), len(done))
    explorers: dict[str, Explorer] = {}
    seeds = SeedProvider(cfg)
    results = []
    for unit in todo:
        if deadline is not None and time.monotonic() > deadline:
            break
        result = run_unit(cfg, unit, worker_index, explorers, seeds, deadline=deadline)
        results.append(result)
        if progress is not None:
            progress.put(result)
    return results


def _worker_entry(cfg: DatagenConfig, k: int, n: int, queue, deadline: float | None, log_level: int) -> None:
    logging.basicConfig(level=log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cpu0 = time.process_time()
    try:
        run_worker(cfg, k, n, progress=queue, deadline=deadline)
    finally:
        queue.put(("exit", k, time.process_time() - cpu0))  # CPU seconds: a rate that ignores other users of the cores


def run_local(cfg: DatagenConfig, workers: int = 2, deadline: float | None = None, show_progress: bool = True,
              rebuild: bool = True) -> dict:
    """Run workers 0..n-1 as local processes (the same partition a cluster array uses), then rebuild the manifest."""
    from tqdm import tqdm

    if cfg.source not in ("explore", "expert"):
        raise ValueError(f"source must be explore or expert, got {cfg.source!r}")
    prepare_job(cfg)
    if cfg.source == "expert":
        # deferred: it pulls in torch, which importing this module does not need
        from controller.experts.loading import check_expert

        check_expert(cfg.expert.expert)  # a typo ends the run here, not in every worker
    prepare_expert_caches(cfg)
    ctx = mp.get_context("fork" if hasattr(os, "fork") else "spawn")
    queue = ctx.Queue()
    t0 = time.monotonic()
    already = len(completed_units(cfg.out_dir, cfg.job))
    procs = [ctx.Process(target=_worker_entry, args=(cfg, k, workers, queue, deadline, logging.getLogger().level),
                         daemon=True) for k in range(workers)]
    for p in procs:
        p.start()
    results: list[UnitResult] = []
    bar = tqdm(total=cfg.num_units, initial=already, desc=f"datagen {cfg.job}", unit="tree", disable=not show_progress)
    exited, cpu_s = 0, 0.0
    try:
        while exited < workers:
            item = queue.get()
            if isinstance(item, tuple) and item[0] == "exit":
                exited += 1
                cpu_s += item[2]
                continue
            results.append(item)
            rows = sum(r.rows for r in results)
            bar.update(1)
            bar.set_postfix(rows=rows, rows_per_s=f"{rows / max(time.monotonic() - t0, 1e-9):.0f}")
    finally:
        bar.close()
        for p in procs:
            p.join()
    failed = [p.exitcode for p in procs if p.exitcode]
    if failed:
        raise RuntimeError(f"{len(failed)} datagen worker(s) failed (exit codes {failed}); rerun to resume")
    return _job_summary(cfg, results, time.monotonic() - t0, cpu_s, rebuild)


def _job_summary(cfg: DatagenConfig, results: list[UnitResult], wall: float, cpu_s: float, rebuild: bool) -> dict:
    """Both engines' last step: the summary with the workers' CPU seconds, then the manifest from the shards."""
    summary = summarize(results, wall)
    summary["worker_cpu_s"] = round(cpu_s, 2)
    summary["transitions_per_cpu_s"] = round(summary["transitions"] / max(cpu_s, 1e-9), 1)
    if rebuild:
        manifest = build_manifest(cfg.out_dir, cfg.job)
        summary["dataset_rows"] = manifest["totals"]["rows"]
        summary["dataset_shards"] = manifest["num_shards"]
    return summary


# ---- the Ray engine: one task per unit; the unit runner, resume and manifest are the ones above ----------------
# (explorers, seeds) of this Ray worker process, reused across its units of one config.
_RAY_UNITS: ProcessLocal[tuple[dict, SeedProvider]] = ProcessLocal("the datagen Ray worker's explorers")


def ray_unit_task(cfg: DatagenConfig, index: int, worker_index: int,
                  deadline_epoch: float | None) -> tuple[UnitResult | None, float]:
    """One unit as a Ray task: (its result, CPU seconds), or (None, 0) if skipped. A retry of a unit whose shard got
    written before its worker died finds the shard and writes nothing (shards are atomic: present means complete)."""
    deadline = None
    if deadline_epoch is not None:
        deadline = time.monotonic() + (deadline_epoch - time.time())  # wall clock crosses machines; monotonic doesn't
        if time.monotonic() > deadline:
            return None, 0.0
    if (Path(cfg.out_dir) / shard_name(cfg.job, worker_index, index)).exists():
        return None, 0.0
    cpu0 = time.process_time()
    explorers, seeds = _RAY_UNITS.get(cfg, lambda: ({}, SeedProvider(cfg)))
    result = run_unit(cfg, work_unit(cfg, index), worker_index, explorers, seeds, deadline=deadline)
    return result, time.process_time() - cpu0


def run_ray(cfg: DatagenConfig, address: str = "", workers: int = 2, deadline: float | None = None,
            show_progress: bool = True, rebuild: bool = True, max_retries: int | None = None) -> dict:
    """Every unit not yet on disk as one Ray task, then the manifest; shards named as run_local(workers) names them.

    `workers` is only the partition the shard names carry (unit u is `-w{u % workers}-`); Ray's CPUs set the
    parallelism. `address` as controller.ray_engine.connect takes it; a dead address fails before anything is written.
    """
    from tqdm import tqdm


    if cfg.source not in ("explore", "expert"):
        raise ValueError(f"source must be explore or expert, got {cfg.source!r}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    started = ray_engine.connect(address)
    try:
        root = prepare_job(cfg)
        prepare_expert_caches(cfg)
        clean_temp_files(root)
        done = completed_units(root, cfg.job)
        todo = [u for u in range(cfg.num_units) if u not in done]
        log.info("ray: %d units to do (%d of the job already done)", len(todo), len(done))
        deadline_epoch = None if deadline is None else time.time() + (deadline - time.monotonic())
        t0 = time.monotonic()
        results: list[UnitResult] = []
        cpu_s = 0.0
        retries = ray_engine.DEFAULT_MAX_RETRIES if max_retries is None else max_retries
        bar = tqdm(total=cfg.num_units, initial=len(done), desc=f"datagen {cfg.job} (ray)", unit="tree",
                   disable=not show_progress)
        try:
            for result, cpu in ray_engine.run_unordered(
                    ray_unit_task, [(cfg, u, u % workers, deadline_epoch) for u in todo], retries):
                cpu_s += cpu
                if result is None:
                    continue
                results.append(result)
                bar.update(1)
        finally:
            bar.close()
        return _job_summary(cfg, results, time.monotonic() - t0, cpu_s, rebuild)
    finally:
        ray_engine.shutdown_if(started)


def summarize(results: list[UnitResult], wall_s: float) -> dict:
    """Totals over finished units: rows, objects, modes, reject/drop rates, kept transitions per second."""
    stats: dict[str, float] = {}
    for r in results:
        for k, v in r.stats.items():
            if isinstance(v, (int, float)) and k != "seconds":
                stats[k] = stats.get(k, 0) + v
    attempts = max(stats.get("attempts", 0), 1)
    rows = sum(r.rows for r in results)
    objects: dict[str, int] = {}
    for r in results:
        objects[r.object_name] = objects.get(r.object_name, 0) + r.rows
    rejects = {k[len("reject_"):]: round(v / attempts, 4) for k, v in stats.items() if k.startswith("reject_") and k != "reject_held"}
    return {
        "units": len(results),
        "transitions": rows,
        "transitions_per_s": round(rows / max(wall_s, 1e-9), 1),
        "wall_s": round(wall_s, 2),
        "attempts": int(stats.get("attempts", 0)),
        "keep_rate": round(stats.get("kept", 0) / attempts, 4),
        "reject_rates": rejects,
        "drop_rate": round(stats.get("drops", 0) / attempts, 4),
        "drop_filtered_rows": int(stats.get("drop_filtered", 0)),
        "mode_counts": {"0": rows - int(stats.get("mode1", 0)), "1": int(stats.get("mode1", 0))},
        "objects": objects,
        "trees_without_start": int(stats.get("start_failed", 0)),
    }


# measure_ray_overhead's explorers and seeds (one set per process and config).
_OVERHEAD_UNITS: ProcessLocal[tuple[dict, SeedProvider]] = ProcessLocal("the Ray overhead probe's explorers")


def _unit_unwritten(cfg: DatagenConfig, index: int) -> int:
    """One real unit, its shard not written (the overhead figure's unit); returns its rows."""
    explorers, seeds = _OVERHEAD_UNITS.get(cfg, lambda: ({}, SeedProvider(cfg)))
    return run_unit(cfg, work_unit(cfg, index), 0, explorers, seeds, write=False).rows


def measure_ray_overhead(out_dir: str, nodes_per_tree: int = 2000, tasks: int = 200) -> dict:
    """controller.ray_engine.measure_task_overhead with unit 0 of a default job (`nodes_per_tree` nodes; fallback
    seeds saved under out_dir) as the unit, on a local Ray of this machine's cores (docs/data.md: command, figures)."""
    cfg = DatagenConfig(out_dir=out_dir, nodes_per_tree=nodes_per_tree)
    started = ray_engine.connect("")
    try:
        return ray_engine.measure_task_overhead(tasks, _unit_unwritten, (cfg, 0))
    finally:
        ray_engine.shutdown_if(started)
