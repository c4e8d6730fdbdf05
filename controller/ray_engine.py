"""Ray as the engine for independent work units (datagen trees, evaluation episodes): connect, run, retry.

Ray is imported only inside these functions, so the default (local process pool) path never loads it. Each unit is
one Ray task with `max_retries`: a worker process (or node) that dies mid-unit has that unit re-run elsewhere; an
exception raised by the unit's own code is not retried (it would fail the same way again) and reaches the caller.
"""
from __future__ import annotations

import logging
import socket
import time
from typing import Callable, Iterable, Iterator

from .process_local import ProcessLocal

log = logging.getLogger(__name__)

ENGINES = ("local", "ray")
DEFAULT_MAX_RETRIES = 3  # re-runs of a unit whose worker died (Ray's own default for tasks)
PROBE_TIMEOUT_S = 5.0  # TCP probe of the cluster's address: ray.init itself waits minutes on a dead address

_REMOTE_CALL: ProcessLocal = ProcessLocal("the Ray task wrapping call")  # made on first use: ray is imported only then


def check_engine(engine: str) -> None:
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")


def connect(address: str = "") -> bool:
    """Make sure this process is a Ray driver; returns True when it started Ray here (the caller shuts it down).

    address "": reuse an initialised Ray, else start a local instance on this machine's cores. "auto" or HOST:PORT: an
    existing cluster (`ray start --head` prints the address); ConnectionError naming the address if none answers.
    """
    import ray

    if ray.is_initialized():
        return False
    if not address:
        ray.init(logging_level=logging.WARNING, log_to_driver=False)
        return True
    from ray._private.services import canonicalize_bootstrap_address_or_die  # the same lookup ray.init does

    try:
        resolved = canonicalize_bootstrap_address_or_die(address)
    except (ConnectionError, ValueError) as exc:
        raise ConnectionError(f"no Ray cluster at address {address!r}: {exc}") from exc
    host, _, port = resolved.rpartition(":")
    try:
        socket.create_connection((host, int(port)), timeout=PROBE_TIMEOUT_S).close()
    except (OSError, ValueError) as exc:
        raise ConnectionError(f"no Ray cluster at address {address!r} ({resolved}: {exc}); start one with "
                              f"`ray start --head` or pass its address") from exc
    ray.init(address=resolved, logging_level=logging.WARNING, log_to_driver=False)
    return True


def call(fn: Callable, args: tuple):
    """What each Ray task runs: one unit, `fn(*args)` (fn a module-level function, shipped by reference)."""
    return fn(*args)


def submit(fn: Callable, args: tuple, max_retries: int = DEFAULT_MAX_RETRIES):
    """Start `fn(*args)` as a 1-CPU Ray task with retries on worker death; returns its ObjectRef."""
    import ray

    remote_call = _REMOTE_CALL.get(None, lambda: ray.remote(num_cpus=1)(call))
    return remote_call.options(max_retries=max_retries, retry_exceptions=False).remote(fn, args)


def run_unordered(fn: Callable, arg_list: Iterable[tuple], max_retries: int = DEFAULT_MAX_RETRIES) -> Iterator:
    """`fn(*args)` for every args as Ray tasks; yields each result as it finishes (any order)."""
    import ray

    pending = [submit(fn, args, max_retries) for args in arg_list]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield ray.get(done[0])


def shutdown_if(started: bool) -> None:
    if started:
        import ray

        ray.shutdown()


def _noop(x: int) -> int:
    return x


def measure_task_overhead(tasks: int = 200, unit: Callable | None = None, unit_args: tuple = ()) -> dict:
    """Ray's per-task cost on this machine: `tasks` round trips of a no-op (one at a time, then all in flight)
    against the same call inline; with `unit`, also that unit's time as a task vs inline and the overhead's fraction.

    Needs a connected Ray (`connect()`); docs/data.md gives the command it was measured with.
    """
    import ray

    t0 = time.perf_counter()
    for i in range(tasks):
        _noop(i)
    inline_s = (time.perf_counter() - t0) / tasks
    ray.get(submit(_noop, (0,)))  # warm: a worker process exists
    t0 = time.perf_counter()
    for i in range(tasks):
        ray.get(submit(_noop, (i,)))
    serial_s = (time.perf_counter() - t0) / tasks
    t0 = time.perf_counter()
    ray.get([submit(_noop, (i,)) for i in range(tasks)])
    pipelined_s = (time.perf_counter() - t0) / tasks
    out = {"tasks": tasks, "inline_call_us": round(1e6 * inline_s, 2),
           "round_trip_ms": round(1e3 * serial_s, 3), "pipelined_ms_per_task": round(1e3 * pipelined_s, 3)}
    if unit is not None:
        unit(*unit_args)  # warm the process-local caches inline
        t0 = time.perf_counter()
        unit(*unit_args)
        unit_inline = time.perf_counter() - t0
        ray.get(submit(unit, unit_args))  # warm the Ray worker's caches
        t0 = time.perf_counter()
        ray.get(submit(unit, unit_args))
        unit_ray = time.perf_counter() - t0
        out.update(unit_inline_s=round(unit_inline, 3), unit_ray_s=round(unit_ray, 3),
                   overhead_fraction=round(serial_s / unit_inline, 6),
                   measured_fraction=round((unit_ray - unit_inline) / unit_inline, 4))
    return out

