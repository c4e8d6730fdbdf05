"""Recordings: framed bus-codec records of bus messages (any topic) after a header, with a damage-tolerant reader."""
# What the app and the tests import from the package; the rest is imported from its module.
from teleop_app.recording.format import MAGIC, SUFFIX, RecordingFormatError, RecordingHeader
from teleop_app.recording.paths import DEFAULT_RECORDINGS_ROOT, UnsafePathError, resolve_recording_path
from teleop_app.recording.reader import Recording, RecordingReader, read_recording
from teleop_app.recording.writer import RecordingWriter

__all__ = [
    "DEFAULT_RECORDINGS_ROOT", "MAGIC", "SUFFIX", "Recording", "RecordingFormatError", "RecordingHeader",
    "RecordingReader", "RecordingWriter", "UnsafePathError", "read_recording", "resolve_recording_path",
]
