"""Recordings: framed bus-codec records of bus messages (any topic) after a header, with a damage-tolerant reader."""
from teleop_app.recording.format import (
    FORMAT_VERSION,
    MAGIC,
    SUFFIX,
    RecordingFormatError,
    RecordingHeader,
)
from teleop_app.recording.paths import DEFAULT_RECORDINGS_ROOT, UnsafePathError, resolve_recording_path
from teleop_app.recording.reader import Record, Recording, RecordingIssue, RecordingReader, read_recording
from teleop_app.recording.writer import RecordingWriter

__all__ = [
    "DEFAULT_RECORDINGS_ROOT", "FORMAT_VERSION", "MAGIC", "SUFFIX", "Record", "Recording", "RecordingFormatError",
    "RecordingHeader", "RecordingIssue", "RecordingReader", "RecordingWriter", "UnsafePathError",
    "read_recording", "resolve_recording_path",
]
