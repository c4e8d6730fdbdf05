"""Byte-level constants and the array/record encoding of the recording format (`recordings/FORMAT.md` is the spec)."""
from __future__ import annotations

import dataclasses
import struct
import time
import zlib
from typing import Any

import msgpack
import numpy as np

MAGIC = b"\x89DGR\r\n\x1a\n"  # PNG-style: catches text-mode mangling and a truncated first line
RECORD_MARKER = b"\xd7REC"
FRAME_HEAD = struct.Struct("<4sII")  # marker, payload length, CRC-32 of the payload
FORMAT_NAME = "dexgen-recording"
FORMAT_VERSION = 1
SUFFIX = ".dgrec"
MAX_RECORD_BYTES = 64 * 1024 * 1024  # a longer length field is corruption, not a record
_ND = "__ndarray__"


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
        if d.get("format") != FORMAT_NAME:
            raise RecordingFormatError(f"header names format {d.get('format')!r}, expected {FORMAT_NAME!r}")
        if d.get("format_version") != FORMAT_VERSION:
            raise RecordingFormatError(f"recording format version {d.get('format_version')!r} is not {FORMAT_VERSION}")
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biuf":
            raise TypeError(f"cannot record an array of dtype {obj.dtype}")
        arr = np.ascontiguousarray(obj, dtype=obj.dtype.newbyteorder("<"))
        return {_ND: True, "dtype": arr.dtype.str, "shape": list(arr.shape), "data": arr.tobytes()}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot record a {type(obj).__name__}")


def _object_hook(d: dict[Any, Any]) -> Any:
    if d.get(_ND) is True:
        return np.frombuffer(d["data"], dtype=np.dtype(d["dtype"])).reshape(d["shape"]).copy()
    return d


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_default, use_bin_type=True)


def unpack(data: bytes | memoryview) -> Any:
    return msgpack.unpackb(data, object_hook=_object_hook, raw=False, strict_map_key=False)


def frame_record(payload: bytes) -> bytes:
    """marker | u32 LE length | u32 LE CRC-32 | payload."""
    return FRAME_HEAD.pack(RECORD_MARKER, len(payload), zlib.crc32(payload)) + payload
