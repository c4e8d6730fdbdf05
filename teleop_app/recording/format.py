"""Byte-level constants, the header and the framing of the recording format (`recordings/FORMAT.md` is the spec)."""
from __future__ import annotations

import dataclasses
import struct
import time
import zlib
from typing import Any

from teleop_app.bus import codec

MAGIC = b"\x89DGR\r\n\x1a\n"  # PNG-style: catches text-mode mangling and a truncated first line
RECORD_MARKER = b"\xd7REC"
FRAME_HEAD = struct.Struct("<4sII")  # marker, payload length, CRC-32 of the payload
FORMAT_NAME = "dexgen-recording"
# v2: payloads use the bus codec (arrays as `__nd__` maps); v1 had its own `__ndarray__` maps.
FORMAT_VERSION = 2
SUFFIX = ".dgrec"
# The last record of a cleanly closed file, {"kind": "close", "records": n}: without it the reader reports the
# file `unclosed` (a writer killed between two records leaves no torn bytes, so nothing else would tell).
CLOSE_KIND = "close"
# One bus message plus the record's envelope (topic, recv_s); a longer length field is corruption, not a record.
MAX_RECORD_BYTES = codec.MAX_MESSAGE_BYTES + 4096


class RecordingFormatError(ValueError):
    """The file is not a readable recording at all (wrong magic, unreadable header, unknown version)."""


@dataclasses.dataclass
class RecordingHeader:
    """The first record: what the stream is and how to interpret it."""

    source: str
    rate_hz: float | None = None  # nominal rate of the main stream, if it has one
    hand_model: dict[str, Any] | None = None  # HandModel.to_dict() for glove streams
    topics: list[str] = dataclasses.field(default_factory=list)
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)  # free: script, config, operator, rig ...
    created_unix_s: float = dataclasses.field(default_factory=time.time)
    format_version: int = FORMAT_VERSION

    def to_payload(self) -> dict[str, Any]:
        return {"format": FORMAT_NAME, **dataclasses.asdict(self)}

    @classmethod
    def from_payload(cls, d: dict[str, Any]) -> RecordingHeader:
        """The header record's payload as a header; RecordingFormatError for another format or format version."""
        fmt, version = d.get("format"), d.get("format_version")
        if fmt != FORMAT_NAME:
            raise RecordingFormatError(f"header names format {fmt!r}, expected {FORMAT_NAME!r}")
        if version != FORMAT_VERSION:
            raise RecordingFormatError(f"recording format version {version!r} is not {FORMAT_VERSION}")
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def pack(obj: Any) -> bytes:
    """A record payload as bytes: the bus codec, so arrays are the bus's `__nd__` maps (one codec everywhere)."""
    return codec.encode(obj)


def unpack(data: bytes | memoryview) -> Any:
    """Inverse of pack; raises codec.CodecError on anything malformed."""
    return codec.decode(data)


def frame_record(payload: bytes) -> bytes:
    """marker | u32 LE length | u32 LE CRC-32 | payload."""
    return FRAME_HEAD.pack(RECORD_MARKER, len(payload), zlib.crc32(payload)) + payload
