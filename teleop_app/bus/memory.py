"""An in-process stand-in for `Bus`: the same `latest` / `publisher` / `start_heartbeat` calls, no Zenoh.

The nodes take either. An in-process chain (the task evaluation runs the retargeter, guidance and robot nodes in
one process, in simulated time) puts its inputs with `put` and reads what a node published from its publisher:

    bus = MemoryBus()
    node = GuidanceNode(cfg, bus)
    bus.put(keys.ROBOT_STATE, state)
    bus.put(keys.TELEOP_COMMAND, command)
    action = node.tick()

No freshness, ordering or schema checks: the caller is the only publisher and owns the clock.
"""
from __future__ import annotations

from typing import Any, Callable


class MemoryLatest:
    """The newest message put on one topic (`LatestValue`'s read calls; ages are ignored)."""

    def __init__(self) -> None:
        self._value: dict[str, Any] | None = None
        self._listeners: list[tuple[Callable | None, Callable | None]] = []

    @property
    def value(self) -> dict[str, Any] | None:
        return self._value

    @value.setter
    def value(self, msg: dict[str, Any] | None) -> None:
        self._value = msg
        if msg is None:
            return
        for on_message, on_update in self._listeners:
            if on_message is not None:
                on_message(msg)  # as LatestValue: every message reaches on_message, before the store is seen
            if on_update is not None:
                on_update()

    def listen(self, on_message: Callable | None, on_update: Callable | None) -> None:
        self._listeners.append((on_message, on_update))

    def get(self, max_age_s: float | None = None) -> dict[str, Any] | None:
        return self._value

    def get_stamped(self, max_age_s: float | None = None) -> tuple[dict[str, Any] | None, int]:
        return self._value, 0

    def counters(self) -> dict[str, Any]:
        return {}


class MemoryPublisher:
    """Numbers each message (seq from 1) and keeps the last one."""

    def __init__(self) -> None:
        self.seq = 0
        self.last: dict[str, Any] | None = None

    def publish(self, **fields: Any) -> dict[str, Any]:
        self.seq += 1
        self.last = {**fields, "seq": self.seq}
        return self.last


class MemoryBus:
    """One MemoryLatest and one MemoryPublisher per topic."""

    def __init__(self) -> None:
        self.readers: dict[str, MemoryLatest] = {}
        self.publishers: dict[str, MemoryPublisher] = {}
        # No rig: a node on it keeps no per-rig state on disk (the robot's e-stop file), as an in-process chain in
        # simulated time (an evaluation) must not share one with a running rig or with another evaluation.
        self.rig: str | None = None

    def latest(self, topic: str, on_message: Callable | None = None, on_update: Callable | None = None,
               **_checks: Any) -> MemoryLatest:
        reader = self.readers.setdefault(topic, MemoryLatest())
        if on_message is not None or on_update is not None:
            reader.listen(on_message, on_update)
        return reader

    def publisher(self, topic: str, **_kw: Any) -> MemoryPublisher:
        return self.publishers.setdefault(topic, MemoryPublisher())

    def put(self, topic: str, msg: dict[str, Any]) -> None:
        """Deliver msg to the node(s) reading `topic`."""
        self.latest(topic).value = msg

    def last_received(self, topic: str, max_age_s: float | None = None) -> dict[str, Any] | None:
        """The newest message put on topic (as `Bus.last_received`; ages are ignored)."""
        reader = self.readers.get(topic)
        return None if reader is None else reader.value

    def last_published(self, topic: str) -> dict[str, Any] | None:
        pub = self.publishers.get(topic)
        return None if pub is None else pub.last

    def start_heartbeat(self, *_a: Any, **_kw: Any) -> None:
        return None
