"""cProfile of a bench or node process in every thread that runs our code: its main thread and the bus callbacks
(which run on Zenoh's threads, where a profiler enabled on the main thread never looks).

Off unless the environment names a folder (`DEXGEN_PROFILE_DIR`, set by `dexgen bench bus|e2e --set profile=true`
and inherited by the node processes the bench starts). Then each thread gets its own `cProfile.Profile` (one
profiler per thread is what cProfile supports), and `dump` merges them into `<dir>/<name>-<pid>.pstats`, read with
`python -m pstats FILE` or `summarize`. The figures of a profiled run are slower than an unprofiled one: it says
where the time goes, not how much there is.
"""
from __future__ import annotations

import cProfile
import functools
import os
import pstats
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

ENV = "DEXGEN_PROFILE_DIR"
TOP = 12  # functions per process in `summarize`, by time spent in the function itself

F = TypeVar("F", bound=Callable[..., Any])
_lock = threading.Lock()
_profiles: dict[int, cProfile.Profile] = {}
_depth = threading.local()  # nesting of wrapped calls on this thread: only the outermost enables and disables


def active_dir() -> Path | None:
    value = os.environ.get(ENV, "")
    return Path(value) if value else None


def activate(folder: str | Path) -> Path:
    """Profile this process and the processes it starts from now on, into `folder` (made if missing)."""
    path = Path(folder).resolve()
    path.mkdir(parents=True, exist_ok=True)
    os.environ[ENV] = str(path)
    return path


def _thread_profile() -> cProfile.Profile:
    ident = threading.get_ident()
    prof = _profiles.get(ident)
    if prof is None:
        with _lock:
            prof = _profiles.setdefault(ident, cProfile.Profile())
    return prof


def wrap(fn: F) -> F:
    """fn itself when profiling is off; else fn run under its calling thread's profiler."""
    if active_dir() is None:
        return fn

    @functools.wraps(fn)
    def profiled(*args: Any, **kwargs: Any) -> Any:
        depth = getattr(_depth, "n", 0)
        prof = _thread_profile()
        if depth == 0:
            prof.enable()
        _depth.n = depth + 1
        try:
            return fn(*args, **kwargs)
        finally:
            _depth.n = depth
            if depth == 0:
                prof.disable()
    return profiled  # type: ignore[return-value]


def dump(folder: Path, name: str) -> Path | None:
    """Merge this process's thread profiles into `<folder>/<name>-<pid>.pstats`; None when nothing was profiled."""
    with _lock:
        profiles = list(_profiles.values())
        _profiles.clear()
    stats: pstats.Stats | None = None
    for prof in profiles:
        try:
            if stats is None:
                stats = pstats.Stats(prof)
            else:
                stats.add(prof)
        except TypeError:  # a profiler that never ran has no stats
            continue
    if stats is None:
        return None
    out = Path(folder) / f"{name}-{os.getpid()}.pstats"
    stats.dump_stats(out)
    return out


def dump_if_active(name: str) -> Path | None:
    folder = active_dir()
    return None if folder is None else dump(folder, name)


def summarize(folder: Path, top: int = TOP) -> dict[str, Any]:
    """{"dir", "files": {file name: {"total_ms", "top": [[function, self ms, cumulative ms, calls], ...]}}}: each
    process's functions with the most time in themselves."""
    files: dict[str, Any] = {}
    for path in sorted(Path(folder).glob("*.pstats")):
        st = pstats.Stats(str(path))
        rows = sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:top]  # type: ignore[attr-defined]
        files[path.name] = {
            "total_ms": round(st.total_tt * 1e3, 1),  # type: ignore[attr-defined]
            "top": [[f"{Path(fname).name}:{line}({func})", round(tt * 1e3, 1), round(ct * 1e3, 1), nc]
                    for (fname, line, func), (_cc, nc, tt, ct, _callers) in rows],
        }
    return {"dir": str(folder), "files": files}
