"""Recorder node: writes every (or the chosen) topic of the rig to one recording file, each record as it arrives; a
failed write turns its heartbeat into an error (the console shows it) until the records waiting are written."""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from teleop_app.bus import Bus, keys
from teleop_app.bus.counters import RateLimitedLog
from teleop_app.nodes.lifecycle import stop_on_signals
from teleop_app.recording import (
    RecordingFormatError,
    RecordingHeader,
    RecordingReader,
    RecordingWriter,
    resolve_recording_path,
)
from teleop_app.recording.format import SUFFIX

log = logging.getLogger(__name__)


@dataclass
class RecorderNodeConfig:
    """Where the recorder writes, what it subscribes to and how often it flushes."""

    out: str = ""  # recording path, relative paths inside root ("" = session-<UTC time>.dgrec)
    root: str = ""  # the folder recordings must stay in ("" = the repository's recordings/)
    topics: list[str] = field(default_factory=list)  # topics or key patterns ("health/*"); [] = every topic ("**")
    duration_s: float = 0.0  # stop after this much wall time (0 = until stopped)
    flush_interval_s: float = 0.1  # with fsync: how often records are synced; a failed write is retried 4x as often
    fsync: bool = False  # also survive power loss (costs a disk sync per flush_interval_s)
    overwrite: bool = False
    # A restarted recorder continues its session's file instead of failing on it: with `append`, an existing `out`
    # whose header names the same `session` is appended to (a torn last record cut off first); any other existing
    # file is refused. The launcher sets both for `dexgen run --record` (session at start, append on a restart).
    append: bool = False
    session: str = ""
    heartbeat_hz: float = 2.0


@dataclass
class TopicCount:
    """Per topic: records written, seq gaps seen (messages lost upstream, e.g. DROP under congestion), write errors."""

    written: int = 0
    seq_gaps: int = 0
    missing: int = 0  # sum of the gap sizes
    errors: int = 0
    last_seq: int | None = None


@dataclass
class RecorderStats:
    path: Path
    duration_s: float = 0.0
    topics: dict[str, TopicCount] = field(default_factory=dict)

    @property
    def written(self) -> int:
        return sum(c.written for c in self.topics.values())


def check_patterns(topics: list[str]) -> list[str]:
    """The key patterns to subscribe ([] = every topic); raises ValueError on a concrete topic without a schema."""
    for t in topics:
        if not keys.is_pattern(t) and keys.schema_for(t) is None:
            raise ValueError(f"topic {t!r} carries no schema, so nothing valid can arrive on it; "
                             f"known topics: {', '.join(keys.TOPICS)}, health/<node>, or a pattern like 'health/*'")
    return list(topics) or [keys.ALL]


def _same_session(path: Path, session: str) -> bool:
    """Whether the recording at path was started by recorder session `session`; raises FileExistsError if not."""
    try:
        with RecordingReader(path) as reader:
            theirs = reader.header.meta.get("session")
    except RecordingFormatError as exc:
        raise FileExistsError(f"{path} exists and is not a recording to continue: {exc}") from None
    if not session or theirs != session:
        raise FileExistsError(f"{path} exists and belongs to another recording session ({theirs!r}); "
                              "choose another name")
    return True


def default_recording_name(now_unix_s: float | None = None) -> str:
    return time.strftime("session-%Y%m%d-%H%M%S", time.gmtime(now_unix_s)) + SUFFIX


class RecorderNode:
    """Subscribes to the rig's topics and appends each valid message as a record (topic, wall-clock recv_s, msg)."""

    def __init__(self, cfg: RecorderNodeConfig, bus: Bus, head: Sequence[tuple[str, dict[str, Any]]] = (),
                 header_meta: Mapping[str, Any] | None = None) -> None:
        """Open the recording file and subscribe to the topics.

        Args:
            cfg: the file, the topic patterns, duration.
            bus: the bus whose topics are recorded.
            head: (topic, message) records written first, before any subscription can deliver (e.g. the
                settings in force when the recording starts).
            header_meta: more of the header's `meta` (e.g. `guidance`: the controller's settings in force at the start).
        """
        self.cfg = cfg
        self.bus = bus
        self.patterns = check_patterns(cfg.topics)  # before the file exists: a typo leaves no empty recording
        path = resolve_recording_path(cfg.out or default_recording_name(), cfg.root or None, must_exist=False)
        path.parent.mkdir(parents=True, exist_ok=True)
        if cfg.overwrite:
            path.unlink(missing_ok=True)
        meta = {"rig": bus.rig, "node": bus.node, "recv_clock": "time.time", "patterns": self.patterns,
                **dict(header_meta or {})}
        if cfg.session:
            meta["session"] = cfg.session
        header = RecordingHeader(
            source="recorder",
            topics=self.patterns,  # patterns, not a list of concrete topics: Recording.topic_counts() has those
            meta=meta,
        )
        append = cfg.append and path.exists() and _same_session(path, cfg.session)
        self.writer = RecordingWriter(path, header, append=append, flush_interval_s=cfg.flush_interval_s,
                                      fsync=cfg.fsync)
        if append:
            log.info("recorder: continuing session %s in %s (restarted)", cfg.session, path)
        self.stats = RecorderStats(path)
        self._lock = threading.Lock()
        self._ratelog = RateLimitedLog(log)
        self._stop = threading.Event()
        self._closed = False
        for topic, msg in head:
            self.writer.write(topic, msg, recv_s=time.time())
            self.stats.topics.setdefault(topic, TopicCount()).written += 1
        self._heartbeat = None
        self._fault_told = False  # a heartbeat has said the current write fault
        self._subs = [bus.subscribe_all(self._on_message, pattern=p) for p in self.patterns]
        if cfg.heartbeat_hz > 0:
            self._heartbeat = bus.start_heartbeat(cfg.heartbeat_hz, status=self.status)

    def status(self) -> str:
        """The heartbeat's status: "recording NAME", or "error: ..." while the disk refuses writes (the console shows
        a status starting with "error" in red); records lost to a past fault stay in it."""
        w = self.writer
        name = self.stats.path.name
        lost = f"; {w.dropped} records lost" if w.dropped else ""
        if w.error is not None:
            return f"error: cannot write {name}: {w.error}; {w.waiting} records waiting in memory{lost}"
        return f"recording {name}" + (f" (write fault over{lost})" if w.dropped else "")

    def _on_message(self, topic: str, msg: dict[str, Any]) -> None:
        # Runs on Zenoh's threads: nothing may escape (the bus would count it, but our per-topic counts would lie).
        recv_s = time.time()
        with self._lock:
            count = self.stats.topics.setdefault(topic, TopicCount())
        try:
            written = self.writer.write(topic, msg, recv_s=recv_s)
        except Exception as exc:  # noqa: BLE001 - too large, closed: count, log, keep recording
            self._ratelog.log(f"write:{topic}", "recorder: cannot write a %s message: %s: %s", topic,
                              type(exc).__name__, exc)
            with self._lock:
                count.errors += 1
            return
        if not written:  # the disk refused it: it waits in the writer's backlog (the heartbeat says so)
            with self._lock:
                count.errors += 1
            if not self._fault_told and self._heartbeat is not None:
                self._fault_told = True  # first: the beat's own record fails to write too
                self._heartbeat.beat()  # now, not at the next beat
        elif self._fault_told and self.writer.error is None:
            self._fault_told = False
        seq = msg.get("seq")
        with self._lock:
            count.written += 1
            if isinstance(seq, int):
                # A jump forward is loss upstream; a jump back is a restarted publisher, not loss.
                if count.last_seq is not None and seq > count.last_seq + 1:
                    count.seq_gaps += 1
                    count.missing += seq - count.last_seq - 1
                count.last_seq = seq

    def counts(self) -> dict[str, TopicCount]:
        """A snapshot of the per-topic counts."""
        with self._lock:
            return {t: dataclasses.replace(c) for t, c in self.stats.topics.items()}

    def stop(self) -> None:
        self._stop.set()

    def run(self, progress_every_s: float = 10.0) -> RecorderStats:
        """Record until stop() or duration_s, logging the totals every progress_every_s; closes the file.

        Returns:
            the recording's counters (records per topic, rejected messages) and its path.
        """
        start = time.monotonic()
        log.info("recorder: recording %s of rig %r to %s", ", ".join(self.patterns), self.bus.rig, self.stats.path)
        next_report = start + progress_every_s
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if self.cfg.duration_s and now - start >= self.cfg.duration_s:
                    break
                if now >= next_report:
                    log.info("recorder: %d records so far (%.0f s)", self.writer.records_written, now - start)
                    next_report += progress_every_s
                wait = min(next_report - now, 0.5)
                if self.cfg.duration_s:
                    wait = min(wait, start + self.cfg.duration_s - now)
                self._stop.wait(max(wait, 0.0))
        finally:
            self.stats.duration_s = time.monotonic() - start
            self.close()
        self.log_summary()
        return self.stats

    def log_summary(self) -> None:
        counts = self.counts()
        log.info("recorder: wrote %d records in %.2f s to %s", self.writer.records_written, self.stats.duration_s,
                 self.stats.path)
        if self.writer.dropped or self.writer.first_error:
            log.error("recorder: %d records lost to write faults (first: %s)", self.writer.dropped,
                      self.writer.first_error)
        for topic in sorted(counts):
            c = counts[topic]
            extra = f", {c.seq_gaps} seq gaps ({c.missing} missing)" if c.seq_gaps else ""
            extra += f", {c.errors} write errors" if c.errors else ""
            log.info("recorder:   %-20s %7d%s", topic, c.written, extra)

    def close(self) -> None:
        """Unsubscribe first, so no callback writes into a closed file, then flush and close it."""
        if self._closed:
            return
        self._closed = True
        for s in self._subs:
            s.close()
        self.writer.close()


def serve(cfg: RecorderNodeConfig, bus: Bus) -> RecorderStats:
    """Run a recorder node until SIGINT/SIGTERM or duration_s."""
    node = RecorderNode(cfg, bus)
    stop_on_signals(node.stop)
    return node.run()
