"""The recording writer: appends framed records and flushes at least every `flush_interval_s`, so a kill loses little."""
from __future__ import annotations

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

log = logging.getLogger(__name__)


class RecordingWriter:
    """Writes MAGIC + header record, then one record per `write(topic, message)`; thread-safe.

    A background thread flushes buffered records to the OS every `flush_interval_s` (no fsync: the OS keeps
    them through a killed process; `fsync=True` also survives power loss, at a cost).
    `append=True` continues an existing recording (a torn last record from a crash, or the close record of a
    closed one, is cut off first). `close()` writes the close record that tells a reader nothing is missing.
    """

    def __init__(self, path: str | Path, header: RecordingHeader, *, append: bool = False,
                 flush_interval_s: float = 0.1, fsync: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self._fsync = fsync
        self._clock = clock
        self._lock = threading.Lock()
        self.records_written = 0
        self._records_before = 0  # data records already in an appended file (for the close record's count)
        if append and self.path.exists() and self.path.stat().st_size > 0:
            self.header = self._prepare_append()
            self._file = open(self.path, "ab")
        else:
            self.header = header
            self._file = open(self.path, "wb" if append else "xb")
            self._file.write(MAGIC + frame_record(pack({"kind": "header", **header.to_payload()})))
            self._file.flush()  # a header on disk at once: even an immediately killed recorder leaves a valid file
        self._dirty = False
        self._last_flush = clock()
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name=f"recording-flush:{self.path.name}", daemon=True)
        self._flusher.start()

    def _prepare_append(self) -> RecordingHeader:
        from teleop_app.recording.reader import RecordingReader  # the reader decides where the good data ends

        with RecordingReader(self.path) as reader:
            self._records_before = sum(1 for _ in reader)
            header, issues, good_end = reader.header, reader.issues, reader.good_end
            closed, close_offset = reader.closed, reader.close_offset
        if any(i.kind == "corrupt" for i in issues):
            raise RecordingFormatError(f"cannot append to {self.path}: {issues[0]}")
        torn = [i for i in issues if i.kind == "truncated"]
        if torn:
            log.warning("appending to %s: cutting a torn tail at byte %d (%s)", self.path, good_end, torn[0].detail)
            os.truncate(self.path, good_end)
        elif closed and close_offset is not None:
            os.truncate(self.path, close_offset)  # the new close record goes after the appended records
        return header

    def write(self, topic: str, message: Mapping[str, Any], recv_s: float | None = None) -> None:
        """Append one record; `recv_s` is when the recorder received the message (default: its clock now)."""
        data = frame_record(pack({"topic": topic, "recv_s": self._clock() if recv_s is None else float(recv_s),
                                  "msg": dict(message)}))
        with self._lock:
            self._file.write(data)
            self.records_written += 1
            self._dirty = True
            if self._clock() - self._last_flush >= self.flush_interval_s:
                self._flush_locked()

    def _flush_locked(self) -> None:
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._dirty = False
        self._last_flush = self._clock()

    def _flush_loop(self) -> None:
        # Writes may stop (a paused stream): without this thread their tail would sit in the buffer indefinitely.
        # Checking 4x per interval keeps a record's time in the buffer near interval/4, leaving the rest of the
        # interval as margin for a loaded machine that wakes this thread late.
        while not self._stop.wait(self.flush_interval_s / 4):
            with self._lock:
                if self._dirty and not self._file.closed:
                    self._flush_locked()

    def flush(self) -> None:
        with self._lock:
            self._flush_locked()

    def close(self) -> None:
        self._stop.set()
        self._flusher.join(timeout=1.0)
        with self._lock:
            if not self._file.closed:
                total = self._records_before + self.records_written
                self._file.write(frame_record(pack({"kind": CLOSE_KIND, "records": total})))
                self._flush_locked()
                self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
