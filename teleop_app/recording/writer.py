"""The recording writer: every record goes to the OS whole as it is written, so a kill loses nothing written; a
failed write (a full disk) is reported, never hidden, and the records it could not write wait to be written."""
from __future__ import annotations

import collections
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable, Mapping

from teleop_app.recording.format import (
    CLOSE_KIND,
    MAGIC,
    RecordingFormatError,
    RecordingHeader,
    frame_record,
    pack,
)
from teleop_app.recording.reader import RecordingReader

log = logging.getLogger(__name__)

MAX_BACKLOG_BYTES = 64 * 1024 * 1024  # records held while the disk refuses them; beyond this the newest are dropped


class RecordingWriter:
    """Writes MAGIC + header record, then one record per `write(topic, message)`; thread-safe.

    Each record is handed to the OS whole (an unbuffered write), so a killed process leaves every record written
    before it; `fsync=True` also survives power loss (a background thread syncs every `flush_interval_s`). A write
    the OS refuses (ENOSPC, EIO ...) leaves no torn bytes (a partly written record is cut off again): the record
    waits in a backlog, retried on every write and every `flush_interval_s / 4`, and `error` says why until the
    backlog is written; `dropped` counts the records that did not fit the backlog (MAX_BACKLOG_BYTES).
    `append=True` continues an existing recording (a torn last record from a crash, or the close record of a closed
    one, is cut off first), found from the file's end, so a restart on a long recording writes again at once.
    `close()` writes the close record that tells a reader nothing is missing.
    """

    def __init__(self, path: str | Path, header: RecordingHeader, *, append: bool = False,
                 flush_interval_s: float = 0.1, fsync: bool = False,
                 clock: Callable[[], float] = time.monotonic, max_backlog_bytes: int = MAX_BACKLOG_BYTES) -> None:
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self._fsync = fsync
        self._clock = clock
        self._lock = threading.Lock()
        self.records_written = 0  # data records this writer has put in the file
        self.write_errors = 0  # refused write attempts
        self.dropped = 0  # records lost: the backlog was full, or still unwritten at close
        self.error: str | None = None  # why the last write failed, while records wait (None: all written)
        self.first_error: str | None = None
        self._backlog: collections.deque[bytes] = collections.deque()
        self._backlog_bytes = 0
        self._max_backlog = max_backlog_bytes
        self._records_before: int | None = 0  # data records already in an appended file (the close record's count)
        self._counter: threading.Thread | None = None
        if append and self.path.exists() and self.path.stat().st_size > 0:
            self.header, self._size = self._prepare_append()
            self._file = open(self.path, "ab", buffering=0)
        else:
            self.header = header
            self._file = open(self.path, "wb" if append else "xb", buffering=0)
            self._size = 0
            # A header on disk at once: even an immediately killed recorder leaves a valid file.
            self._write_whole(MAGIC + frame_record(pack({"kind": "header", **header.to_payload()})))
        self._dirty = False
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name=f"recording-flush:{self.path.name}", daemon=True)
        self._flusher.start()

    def _prepare_append(self) -> tuple[RecordingHeader, int]:
        with RecordingReader(self.path) as reader:
            header, tail = reader.header, reader.tail()
        if tail is None:  # the tail is not a torn record: read it through (old files, damage)
            return header, self._prepare_append_by_reading()
        if tail.close_offset is not None:
            os.truncate(self.path, tail.close_offset)  # the new close record goes after the appended records
            self._records_before = tail.close_records
            if tail.close_records is None:
                self._count_in_background(tail.close_offset)
            return header, tail.close_offset
        if tail.torn:
            log.warning("appending to %s: cutting a torn tail at byte %d", self.path, tail.good_end)
            os.truncate(self.path, tail.good_end)
        self._count_in_background(tail.good_end)  # only the close record needs it: writing starts now
        return header, tail.good_end

    def _prepare_append_by_reading(self) -> int:
        with RecordingReader(self.path) as reader:
            self._records_before = sum(1 for _ in reader)
            issues, good_end = reader.issues, reader.good_end
            closed, close_offset = reader.closed, reader.close_offset
        if any(i.kind == "corrupt" for i in issues):
            raise RecordingFormatError(f"cannot append to {self.path}: {issues[0]}")
        if any(i.kind == "truncated" for i in issues):
            log.warning("appending to %s: cutting a torn tail at byte %d", self.path, good_end)
            os.truncate(self.path, good_end)
        elif closed and close_offset is not None:
            os.truncate(self.path, close_offset)
            good_end = close_offset
        return good_end

    def _count_in_background(self, end: int) -> None:
        self._records_before = None

        def count() -> None:
            with RecordingReader(self.path) as reader:
                n, bad = reader.count_records(end)
            if bad is not None:
                log.warning("%s: damaged at byte %d, before the appended records (a reader stops there unless it "
                            "resyncs)", self.path, bad)
            self._records_before = n

        self._counter = threading.Thread(target=count, name=f"recording-count:{self.path.name}", daemon=True)
        self._counter.start()

    def _write_whole(self, data: bytes) -> None:
        """Write data at the end; on failure cut off what part of it got written and raise the OSError."""
        view, done = memoryview(data), 0
        try:
            while done < len(data):
                n = self._file.write(view[done:])
                done += n or 0
        except OSError:
            if done:
                try:
                    os.ftruncate(self._file.fileno(), self._size)
                    self._file.seek(self._size)  # a file not opened for appending would write after a hole
                except OSError as exc:  # the file keeps a torn record: a reader reports it as damage there
                    log.error("%s: cannot cut off a partly written record at byte %d: %s", self.path, self._size,
                              exc)
                    self._size += done
            raise
        self._size += len(data)

    def write(self, topic: str, message: Mapping[str, Any], recv_s: float | None = None) -> bool:
        """Append one record; `recv_s` is when the recorder received the message (default: its clock now).
        True when it is in the file, False when it waits in the backlog (the disk refuses writes: see `error`)."""
        data = frame_record(pack({"topic": topic, "recv_s": self._clock() if recv_s is None else float(recv_s),
                                  "msg": dict(message)}))
        with self._lock:
            if self._file.closed:
                raise ValueError(f"{self.path} is closed")
            self._backlog.append(data)
            self._backlog_bytes += len(data)
            return self._drain_locked()

    def _drain_locked(self) -> bool:
        """Write the backlog in order; False (and `error` set) when the OS refuses a write."""
        while self._backlog:
            data = self._backlog[0]
            try:
                self._write_whole(data)
            except OSError as exc:
                self.write_errors += 1
                reason = str(exc)
                if self.error is None:
                    log.error("%s: cannot write (%s): keeping records in memory until it can", self.path, reason)
                self.error, self.first_error = reason, self.first_error or reason
                while self._backlog_bytes > self._max_backlog:
                    self._backlog_bytes -= len(self._backlog.pop())  # the newest: what came before stays first
                    self.dropped += 1
                return False
            self._backlog.popleft()
            self._backlog_bytes -= len(data)
            self.records_written += 1
            self._dirty = True
        if self.error is not None:
            log.warning("%s: writing again (%d records dropped while it could not)", self.path, self.dropped)
            self.error = None
        return True

    @property
    def waiting(self) -> int:
        """Records received but not yet in the file (the disk refuses them)."""
        with self._lock:
            return len(self._backlog)

    def _flush_loop(self) -> None:
        # Retries a backlog when writes stop (a paused stream), and syncs to disk with fsync=True.
        while not self._stop.wait(self.flush_interval_s / 4):
            with self._lock:
                if self._file.closed:
                    return
                if self._backlog:
                    self._drain_locked()
                if self._fsync and self._dirty:
                    self._sync_locked()

    def _sync_locked(self) -> None:
        try:
            os.fsync(self._file.fileno())
        except OSError as exc:
            self.write_errors += 1
            self.error = self.error or f"fsync failed: {exc}"
            return
        self._dirty = False

    def flush(self) -> None:
        """Write what waits in the backlog (if the OS takes it now); with fsync=True sync it to disk."""
        with self._lock:
            self._drain_locked()
            if self._fsync:
                self._sync_locked()

    def close(self) -> None:
        self._stop.set()
        self._flusher.join(timeout=1.0)
        if self._counter is not None:
            self._counter.join()
        with self._lock:
            if self._file.closed:
                return
            if not self._drain_locked():
                self.dropped += len(self._backlog)
                log.error("%s: closing with %d records never written (%s); the file stays unclosed", self.path,
                          len(self._backlog), self.error)
                self._backlog.clear()
            else:
                total = (self._records_before or 0) + self.records_written
                try:
                    self._write_whole(frame_record(pack({"kind": CLOSE_KIND, "records": total})))
                    if self._fsync:
                        os.fsync(self._file.fileno())
                except OSError as exc:
                    self.error = str(exc)
                    self.first_error = self.first_error or self.error
                    log.error("%s: cannot write the close record (%s); the file stays unclosed", self.path, exc)
            self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
