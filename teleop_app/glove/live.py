"""The live glove source: frames pushed in by any transport (the bus subscriber, a driver thread), served fresh-or-nothing."""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from typing import Any, Callable, Mapping

from teleop_app.glove.base import GloveSource
from teleop_app.glove.frame import GloveFrame

log = logging.getLogger(__name__)


@dataclasses.dataclass
class LiveSourceConfig:
    stale_after_s: float = 0.1  # a frame older than this (by receive time) is not served: better no command than an old one


@dataclasses.dataclass
class LiveCounters:
    received: int = 0
    served: int = 0
    stale: int = 0  # polls that found only a frame older than stale_after_s
    out_of_order: int = 0  # pushes with a seq not above the last one from the same source (late or duplicated)
    malformed: int = 0  # messages that did not parse as glove_frame v1


class LiveSource(GloveSource):
    """A GloveSource fed by `push`/`push_message` from another thread; receive times use `clock` (the poller's clock)."""

    def __init__(self, config: LiveSourceConfig | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config or LiveSourceConfig()
        self.counters = LiveCounters()
        self._clock = clock
        self._lock = threading.Lock()
        self._latest: GloveFrame | None = None
        self._latest_recv_s = float("-inf")
        self._last_seq: dict[str, int] = {}
        self._served_seq: tuple[str, int] | None = None
        self._closed = False

    def push(self, frame: GloveFrame, recv_s: float | None = None) -> bool:
        """Offer a frame; returns False if it was refused (closed, or older than the newest from its source)."""
        recv = self._clock() if recv_s is None else recv_s
        with self._lock:
            if self._closed:
                return False
            self.counters.received += 1
            last = self._last_seq.get(frame.source)
            # A restarted publisher begins again at seq 0: accept a big jump back as a new stream.
            if last is not None and last - 1000 < frame.seq <= last:
                self.counters.out_of_order += 1
                return False
            self._last_seq[frame.source] = frame.seq
            self._latest, self._latest_recv_s = frame, recv
            return True

    def push_message(self, msg: Mapping[str, Any], recv_s: float | None = None) -> bool:
        """Offer a decoded bus message; a malformed one is counted and logged, never raised into the transport."""
        try:
            frame = GloveFrame.from_message(msg)
        except (ValueError, TypeError, KeyError) as exc:
            with self._lock:
                self.counters.malformed += 1
                n = self.counters.malformed
            if n == 1 or n % 100 == 0:  # log the first and then every 100th, not every one
                log.warning("malformed glove_frame message (%d so far): %s", n, exc)
            return False
        return self.push(frame, recv_s)

    def is_stale(self, now_s: float) -> bool:
        with self._lock:
            return now_s - self._latest_recv_s > self.config.stale_after_s

    def next_frame(self, now_s: float) -> GloveFrame | None:
        with self._lock:
            frame = self._latest
            if frame is None or self._served_seq == (frame.source, frame.seq):
                return None
            if now_s - self._latest_recv_s > self.config.stale_after_s:
                self.counters.stale += 1
                return None
            self._served_seq = (frame.source, frame.seq)
            self.counters.served += 1
            return frame

    def describe(self) -> str:
        return "live glove frames pushed by a device program"

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._latest = None
