"""The append-only trial log `trials.jsonl`: one JSON object per line, an `event` line per trial event and a `trial` line per finished trial."""
from __future__ import annotations

import json
import logging
import os
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teleop_app.trials.study import current_task_name

log = logging.getLogger(__name__)

LOG_FORMAT = "dexgen.trials"
LOG_VERSION = 1
KIND_EVENT = "event"
KIND_TRIAL = "trial"


def to_jsonable(value: Any) -> Any:
    """Bus messages to plain JSON: numpy arrays and scalars become lists and numbers."""
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


class TrialLogWriter:
    """Appends lines to the log; `append` flushes each line to the OS, `sync` also fsyncs (at every trial end).

    The file is only ever opened for appending. If it ends in a torn line (a crash mid-write), a newline is
    written first so the torn fragment stays a line of its own and the next record starts clean.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._file = open(self.path, "ab")
        size = self._file.tell()
        if size > 0:
            with open(self.path, "rb") as f:
                f.seek(size - 1)
                if f.read(1) != b"\n":
                    log.warning("trial log %s ends in a torn line (byte %d); it is kept and skipped by readers",
                                self.path, size)
                    self._file.write(b"\n")
                    self._file.flush()

    def append(self, record: Mapping[str, Any], *, sync: bool = False) -> None:
        # One write per line: with O_APPEND a line is never interleaved with another writer's.
        line = json.dumps(to_jsonable(record), sort_keys=True, allow_nan=False, separators=(",", ":")) + "\n"
        with self._lock:
            self._file.write(line.encode("utf-8"))
            self._file.flush()
            if sync:
                os.fsync(self._file.fileno())

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.flush()
                os.fsync(self._file.fileno())
                self._file.close()


@dataclass(frozen=True)
class LogIssue:
    """A line that was skipped: `torn` (the last line, cut short) or `corrupt` (not a JSON object)."""

    kind: str
    line: int  # 1-based
    offset: int  # byte offset of the line's start
    detail: str

    def __str__(self) -> str:
        return f"{self.kind} line {self.line} at byte {self.offset}: {self.detail}"


@dataclass
class TrialLog:
    """A log read back: finished trials and events in file order, and the lines that were skipped."""

    path: Path
    trials: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    issues: list[LogIssue] = field(default_factory=list)
    # Notes added to a trial after its `trial` line was written, in file order.
    later_notes: dict[str, list[str]] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.issues

    def incomplete_trials(self) -> list[str]:
        """Trial ids that started but never finished (the process died mid-trial)."""
        done = {t["trial_id"] for t in self.trials}
        started = [e["trial_id"] for e in self.events if e.get("event") == "start"]
        return [t for t in dict.fromkeys(started) if t not in done]

    def notes_of(self, trial_id: str) -> list[str]:
        """The trial's notes: those taken during it and any added to it afterwards."""
        trial = next((t for t in self.trials if t["trial_id"] == trial_id), None)
        notes = [str(n) for n in trial.get("notes", [])] if trial else []
        return notes + self.later_notes.get(trial_id, [])


def read_log(path: str | Path) -> TrialLog:
    """Read a trial log; damaged lines are reported in `issues` and skipped, every intact line is kept."""
    path = Path(path)
    out = TrialLog(path)
    if not path.exists():
        return out
    data = path.read_bytes()
    offset = 0
    finished: set[str] = set()
    lines = data.split(b"\n")
    for i, raw in enumerate(lines):
        is_last = i == len(lines) - 1
        start = offset
        offset += len(raw) + 1
        if not raw.strip():
            continue
        try:
            rec = json.loads(raw.decode("utf-8"))
            if not isinstance(rec, dict):
                raise ValueError(f"a JSON {type(rec).__name__}, not an object")
        except (ValueError, UnicodeDecodeError) as exc:
            # Only the file's final, unterminated line can be a write cut short by a crash; elsewhere it is damage.
            kind = "torn" if is_last else "corrupt"
            out.issues.append(LogIssue(kind, i + 1, start, f"{type(exc).__name__}: {str(exc)[:120]}"))
            continue
        kind = rec.get("kind")
        if isinstance(rec.get("task"), str):
            rec["task"] = current_task_name(rec["task"])  # a log written under the old task names
        if kind == KIND_TRIAL and "trial_id" in rec:
            out.trials.append(rec)
            finished.add(rec["trial_id"])
        elif kind == KIND_EVENT:
            out.events.append(rec)
            text = (rec.get("data") or {}).get("text") if isinstance(rec.get("data"), dict) else None
            if rec.get("event") == "note" and rec.get("trial_id") in finished and text is not None:
                out.later_notes.setdefault(rec["trial_id"], []).append(str(text))
        else:
            out.issues.append(LogIssue("corrupt", i + 1, start, f"unknown record kind {str(kind)[:40]!r}"))
    for issue in out.issues:
        log.warning("trial log %s: skipped %s", path, issue)
    return out
