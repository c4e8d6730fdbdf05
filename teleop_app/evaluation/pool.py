"""The pool every evaluation runs its episodes in: local spawned processes (the default) or Ray tasks."""
from __future__ import annotations

import multiprocessing as mp
from functools import partial
from typing import Callable, Iterable

from controller import ray_engine
from controller.process_local import ProcessLocal
from controller.ray_engine import check_engine


def run_pool(init: Callable, initargs: tuple, job: Callable, jobs: Iterable, workers: int, desc: str,
             progress: bool = True, engine: str = "local", address: str = "") -> list:
    """Every job through `job`, any order: in `workers` spawned processes (each set up once by `init(*initargs)`), or
    with engine "ray" as one Ray task per job on the cluster at `address` (controller.ray_engine.connect), each Ray
    worker process set up once the same way. Both give the same records: a job's result depends on the job alone."""
    from tqdm import tqdm

    check_engine(engine)
    jobs = list(jobs)
    if engine == "ray":

        started = ray_engine.connect(address)
        try:
            results = ray_engine.run_unordered(ray_job, [(init, initargs, job, j) for j in jobs])
            return list(tqdm(results, total=len(jobs), desc=f"{desc} (ray)", disable=not progress))
        finally:
            ray_engine.shutdown_if(started)
    ctx = mp.get_context("spawn")
    # A raising initializer would kill the worker and the pool would start another, forever: the guarded one keeps
    # the worker alive and its first job raises WorkerStartError instead, which ends the run with the reason.
    with ctx.Pool(max(1, workers), initializer=_guarded_init, initargs=(init, initargs)) as pool:
        return list(tqdm(pool.imap_unordered(partial(_guarded_job, job), jobs), total=len(jobs), desc=desc,
                         disable=not progress))


class WorkerStartError(RuntimeError):
    """A pool worker could not be set up (its initializer raised): the run ends with this one-line reason."""


_START_ERROR: ProcessLocal[str] = ProcessLocal("why this pool worker could not start")  # unset: it could


def _guarded_init(init: Callable, initargs: tuple) -> None:
    try:
        init(*initargs)
    except Exception as exc:  # noqa: BLE001 - any failure: reported by the worker's first job
        _START_ERROR.set(f"a worker could not start: {type(exc).__name__}: {exc}".splitlines()[0])


def _guarded_job(job: Callable, item):
    if _START_ERROR.is_set:
        raise WorkerStartError(_START_ERROR.value)
    return job(item)


_RAY_SETUP: ProcessLocal[None] = ProcessLocal("this Ray worker's setup")  # keyed by (init, initargs)


def ray_job(init: Callable, initargs: tuple, job: Callable, item):
    """One job in a Ray worker: set the process up once per (init, initargs), as a pool's initializer would."""
    _RAY_SETUP.get((init, initargs), lambda: init(*initargs))
    return job(item)


def init_torch_worker() -> None:
    """One thread per worker process: the workers are the parallelism (and DexGen is fastest at batch 1 on 1 thread)."""
    import torch

    torch.set_num_threads(1)
