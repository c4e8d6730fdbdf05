"""Benchmarks (`dexgen bench NAME`): one module per bench, named for what it measures.

Each module has a `Config` dataclass (its defaults — the one place they live — and `SHORT`, the shorter run
`dexgen bench all` takes) and `run(cfg) -> dict`: its figures plus `targets` {name: {value, target, met}} for every
target it states, `missed` (the names of those not met) and `ok`. `dexgen bench` exits 0 when every target is met,
1 when one is missed, 2 for a usage error.
"""
from __future__ import annotations

import importlib
import platform
from dataclasses import dataclass
from types import ModuleType
from typing import Any

# name -> what it measures, in the order `dexgen bench all` runs them.
BENCHES: dict[str, str] = {
    "sim": "MuJoCo world speed (realtime factor), one thread",
    "bus": "round trip and burst loss of robot_state between two processes over Zenoh",
    "retarget": "per-frame retarget() latency and accuracy over the sample recordings, SLSQP baseline, FK timings",
    "round_trip": "robot q -> synthetic human hand -> retargeter -> robot, fingertip error",
    "wrist_ik": "damped least-squares wrist IK on a figure-eight target",
    "datagen": "kept transitions per second of physics-verified exploration into shards",
    "controller": "DexGen act() (guided DDIM) latency at batch 1",
    "guidance": "the app's guided action per command target, and the inverse dynamics' Jacobian vs autograd",
    "console": "console frames per second (scene, labels, plots), optionally with a Chromium tab",
    "e2e": "glove frame on the bus -> hand target applied, real node processes",
    "faults": "issue 16's faults replayed against node processes: reaction and whether each promise held",
    "limits": "joint speeds and ranges in the physics under the worst target sequences, through the robot's limits",
    "mpc": "MPC expert planning: ms per control step on one core, real-time factor, planner over bare physics",
    "mpc_physics": "MPC rollout physics per planning timestep and solver option: ms per rollout, object deviation",
}
# Not in `all`: camera needs a hand video (--set video=FILE); holds runs the whole app with Chromium for minutes.
ALONE: dict[str, str] = {
    "camera": "MediaPipe tracking + glove-frame publishing per frame of a hand video",
    "holds": "robot holds per minute by reason, the app with its console in Chromium + one CPU-bound process",
}


def ms_stats(values_ms) -> dict[str, float | int | None]:
    """n, p50, p99 and max (ms, 3 decimals) of a latency sample: the one summary the benches print."""
    import numpy as np  # deferred: `dexgen --help` imports this package

    a = np.asarray(values_ms, dtype=np.float64)
    if a.size == 0:
        return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
    return {"n": int(a.size), "p50_ms": round(float(np.percentile(a, 50)), 3),
            "p99_ms": round(float(np.percentile(a, 99)), 3), "max_ms": round(float(a.max()), 3)}


def cpu_model() -> str:
    """The CPU's model name (Linux), else the platform's word for it: figures are quoted with the CPU."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def module(name: str) -> ModuleType:
    """The bench module `name` (imported when used: each pulls in its own heavy dependencies)."""
    if name not in BENCHES and name not in ALONE:
        raise KeyError(name)
    return importlib.import_module(f"{__name__}.{name}")


def at_most(value: float | None, limit: float) -> dict[str, Any]:
    return {"value": value, "target": f"<= {limit}", "met": value is not None and value <= limit}


def at_least(value: float | None, limit: float) -> dict[str, Any]:
    return {"value": value, "target": f">= {limit}", "met": value is not None and value >= limit}


def with_targets(result: dict[str, Any], targets: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Add the stated targets, the names of those missed and `ok` to a bench's result (the same keys for all)."""
    result["targets"] = targets
    result["missed"] = [name for name, t in targets.items() if not t["met"]]
    result["ok"] = not result["missed"]
    return result


def format_targets(result: dict[str, Any]) -> str:
    """One line per target: its name, the value measured beside the target, and whether it was met."""
    lines = [f"  {name:28s} {t['value']!s:>10}  target {t['target']!s:10s} {'met' if t['met'] else 'MISSED'}"
             for name, t in result.get("targets", {}).items()]
    return "\n".join(["targets:", *lines] if lines else ["targets: none"])


SECURE_MODES = ("off", "usrpwd", "tls")


def check_secure(mode: str) -> None:
    if mode not in SECURE_MODES:
        raise ValueError(f"secure={mode!r}: one of {', '.join(SECURE_MODES)}")


@dataclass(kw_only=True)
class ProcessBenchConfig:
    """The options of a bench that runs processes of its own (bus, e2e): their bus identity and profiling. Keyword-only,
    so a bench's own fields keep their places."""
    # Bus identity of the bench's processes (docs/bus.md, "Identity on the bus"): "off" (the library default),
    # "usrpwd" (+ ACL) or "tls" (usrpwd + TLS + ACL, what `dexgen run` uses); the plain Zenoh measured beside it runs
    # in the same mode.
    secure: str = "off"
    # cProfile this process and the ones it starts (main thread and bus callbacks) into profile_dir
    # (teleop_app/profiling.py).
    profile: bool = False
    profile_dir: str = "bench-profile"

    def __post_init__(self) -> None:
        check_secure(self.secure)


class UsageError(ValueError):
    """A bench asked for something it cannot run with (e.g. camera without a video): exit status 2."""
