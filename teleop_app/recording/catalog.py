"""The recordings picker's catalog: every recording under a root that replay would open, each with its status."""
from __future__ import annotations

import logging
from pathlib import Path

from teleop_app.bus import keys
from teleop_app.recording.format import SUFFIX
from teleop_app.recording.paths import UnsafePathError, resolve_recording_path
from teleop_app.recording.reader import RecordingFormatError, read_recording
from teleop_app.tasks.catalog import TaskStart
from web import RecordingEntry

log = logging.getLogger(__name__)

_SCAN_CACHE: dict[tuple[str, float, int, str], RecordingEntry] = {}


def list_recordings(root: Path) -> list[RecordingEntry]:
    """Every recording under root that replay would open, readable or not; damage is described, never raised
    (cached by mtime and size). A path that resolves outside root (a symlink pointing out) is not listed:
    replay refuses it (`resolve_recording_path`), so the picker must not offer it."""
    out: list[RecordingEntry] = []
    if not root.is_dir():
        return out
    for path in sorted(root.rglob(f"*{SUFFIX}")):
        name = str(path.relative_to(root))
        try:
            path = resolve_recording_path(name, root, must_exist=False)
        except UnsafePathError as exc:
            log.debug("recordings: not listing %s: %s", name, exc)
            continue
        try:
            st = path.stat()
        except OSError as exc:
            out.append(RecordingEntry(name, ok=False, status=f"unreadable: {exc}"))
            continue
        key = (str(path), st.st_mtime, st.st_size, name)
        if key not in _SCAN_CACHE:
            # Whole-session recordings can be large; reading each one once per change is enough.
            _SCAN_CACHE[key] = _scan(path, name)
        out.append(_SCAN_CACHE[key])
    return out


def _scan(path: Path, name: str) -> RecordingEntry:
    """One recording's picker entry."""
    try:
        rec = read_recording(path, resync=True)
    except (RecordingFormatError, OSError, ValueError) as exc:
        return RecordingEntry(name, ok=False, status=f"unreadable: {str(exc)[:80]}")
    frames = rec.messages(keys.GLOVE_FRAME)
    ts = [float(r.message.get("t_s", 0.0)) for r in frames]
    duration = max(ts) - min(ts) if len(ts) > 1 else 0.0
    if not frames:
        return RecordingEntry(name, ok=False, status="no glove frames")
    start, note = recorded_task_start(rec.header.meta)
    if rec.issues:
        # The replay source skips damaged stretches, so the file still plays; the operator is told.
        return RecordingEntry(name, ok=True, status=f"damaged ({rec.issues[0]}); plays {len(frames)} intact frames",
                              duration_s=duration, frames=len(frames), task_start=start)
    return RecordingEntry(name, ok=True, status=note or "ok", duration_s=duration, frames=len(frames),
                          task_start=start)


def recorded_task_start(meta: object) -> tuple[dict, str]:
    """A scene recording's task start from its header meta (checked), or ({}, why not) when it carries a bad one; the
    picker and `dexgen replay` judge a start alike."""
    raw = meta.get("task_start") if isinstance(meta, dict) else None
    if raw is None:
        return {}, ""
    try:
        return TaskStart.from_dict(raw).to_dict(), ""
    except ValueError as exc:
        return {}, f"plays without its task scene ({exc})"
