"""The recording reader: streams records, and on damage reports the byte offset where it begins and keeps the good part."""
from __future__ import annotations

import dataclasses
import logging
import mmap
import zlib
from pathlib import Path
from typing import Any, Iterator

from teleop_app.recording.format import (
    CLOSE_KIND,
    FRAME_HEAD,
    MAGIC,
    MAX_RECORD_BYTES,
    RECORD_MARKER,
    RecordingFormatError,
    RecordingHeader,
    unpack,
)

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class RecordingIssue:
    """Damage found while reading: `truncated` (the file ends inside a record), `corrupt` (bytes that fail a check)
    or `unclosed` (the file ends at a record boundary but without the close record: a killed writer, or a file
    cut cleanly; records may be missing at the end)."""

    kind: str
    offset: int  # byte offset of the first byte not accepted: the start of the damaged record
    detail: str
    resumed_at: int | None = None  # with resync: offset of the next good record read after the damage

    def __str__(self) -> str:
        return f"{self.kind} at byte {self.offset}: {self.detail}"


@dataclasses.dataclass
class Record:
    topic: str
    recv_s: float
    message: dict[str, Any]
    offset: int  # byte offset of the record's marker in the file


@dataclasses.dataclass
class Recording:
    """A whole recording read into memory: its header, the good records, and what was wrong, if anything."""

    path: Path
    header: RecordingHeader
    records: list[Record]
    issues: list[RecordingIssue]
    good_end: int  # bytes [0, good_end) are an intact recording (the prefix before any damage)
    size: int
    closed: bool = False  # the writer's close record ends the file: nothing was lost at the end

    @property
    def ok(self) -> bool:
        return not self.issues

    def messages(self, topic: str) -> list[Record]:
        return [r for r in self.records if r.topic == topic]

    def topic_counts(self) -> dict[str, int]:
        """{topic: number of records}, for the topics that occur (a bus recording's header names only patterns)."""
        counts: dict[str, int] = {}
        for r in self.records:
            counts[r.topic] = counts.get(r.topic, 0) + 1
        return counts


@dataclasses.dataclass(frozen=True)
class RecordingTail:
    """How a recording ends, found from its end without reading it through (`RecordingReader.tail`)."""

    good_end: int  # bytes [0, good_end) end with an intact record (or the header); after it, at most a torn record
    torn: bool  # a torn record follows good_end (a writer killed inside a record)
    close_offset: int | None  # where the close record ending the file starts, if it ends with one
    close_records: int | None  # the data record count that close record states


class _Damage(Exception):
    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(detail)
        self.kind, self.detail = kind, detail


class RecordingReader:
    """Iterate the records of a recording; after the loop, `issues` and `good_end` tell what was intact.

    Without `resync` reading stops at the first damage (the good prefix is returned). With `resync` it scans
    for the next record marker whose record passes its checksum and goes on from there.
    """

    def __init__(self, path: str | Path, *, resync: bool = False) -> None:
        self.path = Path(path)
        self.resync = resync
        self.issues: list[RecordingIssue] = []
        self.closed = False  # set when the file ends with the writer's close record
        self.close_offset: int | None = None  # where that record starts (an appending writer cuts it off)
        with open(self.path, "rb") as f:
            self.size = f.seek(0, 2)
            if self.size < len(MAGIC):
                raise RecordingFormatError(f"{self.path} is too short to be a recording ({self.size} bytes)")
            self._map = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        if self._map[: len(MAGIC)] != MAGIC:
            self.close()
            raise RecordingFormatError(f"{self.path} is not a dexgen recording (bad magic bytes)")
        try:
            payload, end = self._parse(len(MAGIC))
            head = unpack(payload)
            if not isinstance(head, dict) or head.get("kind") != "header":
                raise _Damage("corrupt", "first record is not a header")
            self.header = RecordingHeader.from_payload(head)
        except _Damage as exc:
            self.close()
            raise RecordingFormatError(f"{self.path}: unreadable header at byte {len(MAGIC)}: {exc.detail}") from None
        except Exception as exc:  # a checksum-valid header that does not decode: not ours
            self.close()
            raise RecordingFormatError(f"{self.path}: header does not decode: {exc}") from None
        self._data_start = end
        self.good_end = end

    def _parse(self, offset: int) -> tuple[bytes, int]:
        """The checked payload of the record at `offset` and the offset after it; raises _Damage."""
        head_size = FRAME_HEAD.size
        left = self.size - offset
        if left < head_size:
            raise _Damage("truncated", f"file ends {left} bytes into a record frame header")
        marker, length, crc = FRAME_HEAD.unpack_from(self._map, offset)
        if marker != RECORD_MARKER:
            raise _Damage("corrupt", f"no record marker (found {bytes(marker)!r})")
        if length > MAX_RECORD_BYTES:
            raise _Damage("corrupt", f"implausible record length {length}")
        end = offset + head_size + length
        if end > self.size:
            # A damaged length field also points past the end: it is truncation only if no good record follows.
            if self._find_next(offset + 1) is not None:
                raise _Damage("corrupt", f"record length {length} runs past a later intact record")
            raise _Damage("truncated", f"record of {length} bytes cut off after {self.size - offset - head_size}")
        payload = self._map[offset + head_size: end]  # a copy: no view may outlive close()
        if zlib.crc32(payload) != crc:
            raise _Damage("corrupt", f"checksum mismatch in the record spanning bytes {offset}..{end}")
        return payload, end

    def _find_next(self, start: int) -> int | None:
        """Offset of the next record at or after `start` that passes its checks, if any."""
        pos = start
        while True:
            pos = self._map.find(RECORD_MARKER, pos)
            if pos < 0:
                return None
            head_size = FRAME_HEAD.size
            if pos + head_size <= self.size:
                _, length, crc = FRAME_HEAD.unpack_from(self._map, pos)
                end = pos + head_size + length
                if length <= MAX_RECORD_BYTES and end <= self.size and zlib.crc32(self._map[pos + head_size: end]) == crc:
                    return pos
            pos += 1

    def __iter__(self) -> Iterator[Record]:
        offset = self._data_start
        damaged = False
        while offset < self.size:
            try:
                payload, end = self._parse(offset)
                try:
                    rec = unpack(payload)
                    if isinstance(rec, dict) and rec.get("kind") == CLOSE_KIND:
                        record = None
                    else:
                        record = Record(str(rec["topic"]), float(rec["recv_s"]), rec["msg"], offset)
                except Exception as exc:  # checksum fine but not a record: a writer bug, treat as corrupt
                    raise _Damage("corrupt", f"record does not decode: {exc}") from None
            except _Damage as exc:
                nxt = self._find_next(offset + 1) if self.resync and exc.kind == "corrupt" else None
                issue = RecordingIssue(exc.kind, offset, exc.detail, nxt)
                self.issues.append(issue)
                log.warning("%s: %s%s", self.path, issue, f"; resuming at byte {nxt}" if nxt is not None else "")
                if nxt is None:
                    return
                damaged = True
                offset = nxt
                continue
            if not damaged:
                self.good_end = end
            if record is None:  # the close record; anything after it (an append) reopens the file
                self.closed, self.close_offset = True, offset
                offset = end
                continue
            self.closed = False
            offset = end
            yield record
        if not self.closed and not any(i.kind == "truncated" for i in self.issues):
            issue = RecordingIssue("unclosed", self.size, "the file ends without its close record (the writer was "
                                                          "killed, or the file was cut at a record boundary)")
            self.issues.append(issue)
            log.warning("%s: %s", self.path, issue)

    def _intact_at(self, pos: int) -> int | None:
        """The end of the record at `pos` if it passes its checks (marker, length, CRC), else None."""
        head_size = FRAME_HEAD.size
        if pos + head_size > self.size:
            return None
        marker, length, crc = FRAME_HEAD.unpack_from(self._map, pos)
        end = pos + head_size + length
        if marker != RECORD_MARKER or length > MAX_RECORD_BYTES or end > self.size:
            return None
        return end if zlib.crc32(self._map[pos + head_size: end]) == crc else None

    def tail(self) -> RecordingTail | None:
        """The file's end, from its last intact record (searched backwards: the cost does not grow with the file),
        for a writer that continues it. None when the bytes after the last intact record are not a torn record (the
        tail is damaged otherwise): then only reading it through can tell where the good part ends."""
        pos, last = self.size, None
        while last is None:
            # rfind's end bound excludes a marker at `pos` itself but not one starting just before it.
            pos = self._map.rfind(RECORD_MARKER, self._data_start, pos + len(RECORD_MARKER) - 1)
            if pos < 0:
                break
            end = self._intact_at(pos)
            if end is not None:
                last = (pos, end)
        good_end = self._data_start if last is None else last[1]
        rest = self._map[good_end:self.size]
        head_size = FRAME_HEAD.size
        if rest:
            if len(rest) < len(RECORD_MARKER):
                torn_frame = RECORD_MARKER.startswith(rest)
            elif not rest.startswith(RECORD_MARKER):
                torn_frame = False
            elif len(rest) < head_size:
                torn_frame = True
            else:
                length = FRAME_HEAD.unpack_from(rest, 0)[1]
                torn_frame = length <= MAX_RECORD_BYTES and head_size + length > len(rest)
            if not torn_frame:
                return None
        close_offset = close_records = None
        if last is not None and not rest:
            try:
                rec = unpack(self._map[last[0] + head_size: last[1]])
            except Exception:  # noqa: BLE001 - CRC-valid but undecodable: damage, for a full read to report
                return None
            if isinstance(rec, dict) and rec.get("kind") == CLOSE_KIND:
                close_offset = last[0]
                close_records = rec.get("records") if isinstance(rec.get("records"), int) else None
        return RecordingTail(good_end, bool(rest), close_offset, close_records)

    def count_records(self, end: int) -> tuple[int, int | None]:
        """(data records before byte `end`, offset of the first bad frame head or None), walking the frame heads
        only (no checksum, no decoding): a quick count for an appending writer's close record."""
        offset, n, head_size = self._data_start, 0, FRAME_HEAD.size
        end = min(end, self.size)
        while offset < end:
            if offset + head_size > end:
                return n, offset
            marker, length, _ = FRAME_HEAD.unpack_from(self._map, offset)
            if marker != RECORD_MARKER or length > MAX_RECORD_BYTES:
                return n, offset
            offset += head_size + length
            n += 1
        return n, None

    def records_from(self, offset: int) -> Iterator[Record]:
        """The data records from the first intact one at or after byte `offset` up to the first damage: what a
        writer added after a known point, without reading the file through."""
        pos = self._find_next(max(offset, self._data_start))
        while pos is not None and pos < self.size:
            try:
                payload, end = self._parse(pos)
                rec = unpack(payload)
            except Exception:  # noqa: BLE001 - damage (or a torn end being written): stop there
                return
            if isinstance(rec, dict) and rec.get("kind") != CLOSE_KIND and "topic" in rec:
                yield Record(str(rec["topic"]), float(rec["recv_s"]), rec["msg"], pos)
            pos = end

    def close(self) -> None:
        if not self._map.closed:
            self._map.close()

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_recording(path: str | Path, *, resync: bool = False) -> Recording:
    """Read a whole recording; damage is reported in `issues`, never raised (only a missing header raises)."""
    with RecordingReader(path, resync=resync) as reader:
        records = list(reader)
        return Recording(reader.path, reader.header, records, reader.issues, reader.good_end, reader.size,
                         reader.closed)
