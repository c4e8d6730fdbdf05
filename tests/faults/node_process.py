"""Helpers for the fault tests: a node started as its own process (as `dexgen run` starts it) and its heartbeats."""
from __future__ import annotations

import subprocess
import threading
from pathlib import Path
from typing import Any

from teleop_app.benchmarks.faults.rig import node_command, rejected
from teleop_app.bus import Bus, keys

REPO = Path(__file__).resolve().parents[2]


def start_node(name: str, base_port: int, overrides: list[str], log_path: Path) -> subprocess.Popen:
    """`python -m teleop_app.cli node NAME` on the node table at base_port, its output in log_path."""
    out = open(log_path, "wb")
    return subprocess.Popen(node_command(name, base_port, overrides), cwd=REPO, stdout=out, stderr=subprocess.STDOUT)


def stop_node(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Heartbeats:
    """The newest heartbeat of one node, from a subscription on health/<node>."""

    def __init__(self, bus: Bus, node: str) -> None:
        self._lock = threading.Lock()
        self.latest: dict[str, Any] | None = None
        self._sub = bus.subscribe(keys.health(node), self._on)

    def _on(self, msg: dict[str, Any]) -> None:
        with self._lock:
            self.latest = msg

    def get(self) -> dict[str, Any] | None:
        with self._lock:
            return self.latest

    def rejected(self, topic: str, reason: str) -> int:
        return rejected(self.get() or {}, topic, reason)
