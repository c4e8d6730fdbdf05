"""Per-topic message counters and rate-limited rejection logging, so a flood of garbage is counted but never floods the log."""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterable


class Counters:
    """received == accepted + sum(rejected.values()); callback_errors counts accepted messages whose callback raised."""

    def __init__(self) -> None:
        self._lock = threading.Lock()  # zenoh may call back from several threads
        self.received = 0
        self.accepted = 0
        self.rejected: dict[str, int] = {}
        self.callback_errors = 0

    def count_received(self) -> None:
        with self._lock:
            self.received += 1

    def count_accepted(self) -> None:
        with self._lock:
            self.accepted += 1

    def count_rejected(self, reason: str) -> None:
        with self._lock:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def count_callback_error(self) -> None:
        with self._lock:
            self.callback_errors += 1

    @property
    def rejected_total(self) -> int:
        with self._lock:
            return sum(self.rejected.values())

    def as_dict(self) -> dict[str, object]:
        with self._lock:
            return {
                "received": self.received,
                "accepted": self.accepted,
                "rejected": dict(self.rejected),
                "rejected_total": sum(self.rejected.values()),
                "callback_errors": self.callback_errors,
            }


def merge_counts(dicts: Iterable[dict[str, object]]) -> dict[str, object]:
    """Sum several Counters.as_dict() results."""
    out: dict[str, object] = {"received": 0, "accepted": 0, "rejected": {}, "rejected_total": 0, "callback_errors": 0}
    rej: dict[str, int] = out["rejected"]  # type: ignore[assignment]
    for d in dicts:
        for k in ("received", "accepted", "rejected_total", "callback_errors"):
            out[k] = int(out[k]) + int(d[k])  # type: ignore[call-overload]
        for r, n in d["rejected"].items():  # type: ignore[union-attr]
            rej[r] = rej.get(r, 0) + n
    return out


class RateLimitedLog:
    """Logs the first event of each key at once, then at most one line per interval_s with the count suppressed meanwhile."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0, level: int = logging.WARNING) -> None:
        self._logger = logger
        self._interval_s = interval_s
        self._level = level
        self._lock = threading.Lock()
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def log(self, key: str, msg: str, *args: object) -> bool:
        """Log msg % args under key unless rate-limited; returns True if a line was written."""
        now = time.monotonic()
        with self._lock:
            last = self._last.get(key)
            if last is not None and now - last < self._interval_s:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return False
            self._last[key] = now
            suppressed = self._suppressed.pop(key, 0)
        if suppressed:
            self._logger.log(self._level, msg + " (%d similar suppressed)", *args, suppressed)
        else:
            self._logger.log(self._level, msg, *args)
        return True
