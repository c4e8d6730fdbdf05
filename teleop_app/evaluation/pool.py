"""The process pool every evaluation runs its episodes in."""
from __future__ import annotations

import multiprocessing as mp
from typing import Callable, Iterable


def run_pool(init: Callable, initargs: tuple, job: Callable, jobs: Iterable, workers: int, desc: str,
             progress: bool = True) -> list:
    """Every job through `job` in `workers` spawned processes (each set up once by `init(*initargs)`), any order."""
    from tqdm import tqdm

    jobs = list(jobs)
    ctx = mp.get_context("spawn")
    with ctx.Pool(max(1, workers), initializer=init, initargs=initargs) as pool:
        return list(tqdm(pool.imap_unordered(job, jobs), total=len(jobs), desc=desc, disable=not progress))


def init_torch_worker() -> None:
    """One thread per worker process: the workers are the parallelism (and DexGen is fastest at batch 1 on 1 thread)."""
    import torch

    torch.set_num_threads(1)
