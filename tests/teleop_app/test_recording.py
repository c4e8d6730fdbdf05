import os
import time

import numpy as np
import pytest

from teleop_app.recording import (
    MAGIC,
    RecordingFormatError,
    RecordingHeader,
    RecordingReader,
    RecordingWriter,
    read_recording,
)
from teleop_app.recording.format import FRAME_HEAD


def _write(path, n=20, **kw):
    header = RecordingHeader(source="test", rate_hz=50.0, topics=["a", "b"], meta={"operator": "x"})
    with RecordingWriter(path, header, **kw) as w:
        for i in range(n):
            w.write("a" if i % 2 else "b", {"i": i, "x": np.arange(6, dtype=np.float32).reshape(2, 3) * i,
                                            "q": np.array([i], dtype=np.int64), "s": "text"}, recv_s=i * 0.02)
    return read_recording(path)


def test_round_trip(tmp_path):
    rec = _write(tmp_path / "r.dgrec")
    assert rec.ok and rec.good_end == rec.size
    assert rec.header.source == "test" and rec.header.meta == {"operator": "x"} and rec.header.rate_hz == 50.0
    assert [r.message["i"] for r in rec.records] == list(range(20))
    r = rec.records[7]
    assert r.topic == "a" and r.recv_s == pytest.approx(0.14)
    assert r.message["x"].dtype == np.float32 and r.message["x"].shape == (2, 3)
    np.testing.assert_array_equal(r.message["x"], np.arange(6).reshape(2, 3) * 7)
    assert r.message["q"].dtype == np.int64 and len(rec.messages("b")) == 10


def test_arrays_are_little_endian_and_big_endian_input_is_converted(tmp_path):
    path = tmp_path / "be.dgrec"
    with RecordingWriter(path, RecordingHeader(source="t")) as w:
        w.write("a", {"x": np.arange(3, dtype=">f8")})
    x = read_recording(path).records[0].message["x"]
    assert x.dtype.str == "<f8" and list(x) == [0.0, 1.0, 2.0]


def test_truncated_tail_is_accepted_and_reported(tmp_path):
    path = tmp_path / "t.dgrec"
    full = _write(path)
    cut = full.records[-1].offset + 9  # inside the last record's frame head + payload
    os.truncate(path, cut)
    rec = read_recording(path)
    assert len(rec.records) == 19 and [i.kind for i in rec.issues] == ["truncated"]
    assert rec.issues[0].offset == full.records[-1].offset == rec.good_end
    os.truncate(path, full.records[-1].offset + FRAME_HEAD.size + 3)  # cut inside the payload
    rec = read_recording(path)
    assert len(rec.records) == 19 and rec.issues[0].kind == "truncated"


def test_corrupted_byte_is_reported_with_its_offset_and_prefix_kept(tmp_path):
    path = tmp_path / "c.dgrec"
    full = _write(path)
    bad = full.records[10].offset + FRAME_HEAD.size + 20  # a byte inside record 10's payload
    data = bytearray(path.read_bytes())
    data[bad] ^= 0xFF
    path.write_bytes(bytes(data))
    rec = read_recording(path)
    assert [r.message["i"] for r in rec.records] == list(range(10))
    (issue,) = rec.issues
    assert issue.kind == "corrupt" and issue.offset == full.records[10].offset == rec.good_end
    assert issue.offset <= bad < full.records[11].offset
    # With resync the reader skips the damaged record and returns the rest too.
    rec = read_recording(path, resync=True)
    assert [r.message["i"] for r in rec.records] == [i for i in range(20) if i != 10]
    assert rec.issues[0].resumed_at == full.records[11].offset and rec.good_end == full.records[10].offset


def test_corrupted_length_field_is_corruption_not_truncation(tmp_path):
    path = tmp_path / "l.dgrec"
    full = _write(path)
    data = bytearray(path.read_bytes())
    data[full.records[5].offset + 6] = 0x7F  # length's third byte: now points past the end of the file
    path.write_bytes(bytes(data))
    rec = read_recording(path)
    assert len(rec.records) == 5 and rec.issues[0].kind == "corrupt" and rec.issues[0].offset == full.records[5].offset


def test_not_a_recording_raises(tmp_path):
    path = tmp_path / "x.dgrec"
    path.write_bytes(b"hello world, not a recording")
    with pytest.raises(RecordingFormatError, match="magic"):
        read_recording(path)
    path.write_bytes(MAGIC + b"\x00" * 30)
    with pytest.raises(RecordingFormatError, match="header"):
        read_recording(path)


def test_writer_refuses_to_overwrite_and_appends_after_a_torn_tail(tmp_path):
    path = tmp_path / "a.dgrec"
    full = _write(path, n=4)
    with pytest.raises(FileExistsError):
        RecordingWriter(path, RecordingHeader(source="other"))
    os.truncate(path, full.records[-1].offset + 5)  # a crash mid-record
    with RecordingWriter(path, RecordingHeader(source="ignored"), append=True) as w:
        assert w.header.source == "test"
        w.write("a", {"i": 99})
    rec = read_recording(path)
    assert rec.ok and [r.message["i"] for r in rec.records] == [0, 1, 2, 99]


def test_writer_flushes_within_100_ms_without_close(tmp_path):
    path = tmp_path / "f.dgrec"
    w = RecordingWriter(path, RecordingHeader(source="t"), flush_interval_s=0.1)
    try:
        size0 = path.stat().st_size
        w.write("a", {"i": 1})
        deadline = time.monotonic() + 0.5
        while path.stat().st_size == size0 and time.monotonic() < deadline:
            time.sleep(0.01)
        waited = 0.5 - (deadline - time.monotonic())
        assert path.stat().st_size > size0 and waited < 0.15
        # What is on disk now is already a complete recording (as a killed process would leave it).
        assert [r.message["i"] for r in read_recording(path).records] == [1]
    finally:
        w.close()


def test_streaming_reader_can_stop_early(tmp_path):
    path = tmp_path / "s.dgrec"
    _write(path)
    with RecordingReader(path) as reader:
        for r in reader:
            if r.message["i"] == 3:
                break
    assert reader.issues == []


def test_payloads_use_the_bus_codec(tmp_path):
    import msgpack

    from teleop_app.bus import codec

    path = tmp_path / "codec.dgrec"
    msg = {"x": np.arange(4, dtype=np.float32)}
    with RecordingWriter(path, RecordingHeader(source="t")) as w:
        w.write("a", msg, recv_s=1.0)
    rec = read_recording(path)
    start = rec.records[0].offset + FRAME_HEAD.size
    _, length, _ = FRAME_HEAD.unpack_from(path.read_bytes(), rec.records[0].offset)
    payload = path.read_bytes()[start:start + length]
    raw = msgpack.unpackb(payload, raw=False)  # no hooks: see the on-disk array map itself
    assert raw["msg"]["x"][codec.ND_TAG] == codec.ND_VERSION and raw["msg"]["x"]["dtype"] == "<f4"
    assert payload == codec.encode({"topic": "a", "recv_s": 1.0, "msg": msg})


def test_a_version_1_recording_is_refused_clearly(tmp_path):
    from teleop_app.recording.format import FORMAT_NAME, frame_record, pack

    path = tmp_path / "v1.dgrec"
    path.write_bytes(MAGIC + frame_record(pack({"kind": "header", "format": FORMAT_NAME, "format_version": 1,
                                                "source": "old"})))
    with pytest.raises(RecordingFormatError, match="version 1"):
        read_recording(path)


def _fd_of(path) -> int:
    """This process's descriptor open on `path` (the writer's own file)."""
    target = os.path.realpath(path)
    for name in os.listdir("/proc/self/fd"):
        try:
            if os.readlink(f"/proc/self/fd/{name}") == target:
                return int(name)
        except OSError:
            continue
    raise AssertionError(f"no descriptor open on {path}")


class _DiskFull:
    """Makes the writer's descriptor refuse every write with ENOSPC (it points at /dev/full) until restored."""

    def __init__(self, path) -> None:
        self.fd = _fd_of(path)
        self.saved = os.dup(self.fd)
        full = os.open("/dev/full", os.O_WRONLY)
        os.dup2(full, self.fd)
        os.close(full)

    def restore(self) -> None:
        os.dup2(self.saved, self.fd)
        os.close(self.saved)


def test_a_full_disk_is_reported_and_what_came_before_it_and_during_it_is_kept(tmp_path):
    """Issue 24 item 5: ENOSPC is not hidden (error, the records waiting), leaves no torn record, and when space comes
    back the records held meanwhile are written in order."""
    path = tmp_path / "full.dgrec"
    w = RecordingWriter(path, RecordingHeader(source="t"))
    try:
        for i in range(5):
            assert w.write("a", {"i": i})
        assert w.error is None
        disk = _DiskFull(path)
        for i in range(5, 9):
            assert not w.write("a", {"i": i})
        assert w.error is not None and "No space left" in w.error and w.waiting == 4
        assert [r.message["i"] for r in read_recording(path).records] == [0, 1, 2, 3, 4]  # all before the fault
        disk.restore()
        assert w.write("a", {"i": 9})
        assert w.error is None and w.waiting == 0 and w.dropped == 0 and "No space left" in w.first_error
    finally:
        w.close()
    rec = read_recording(path)
    assert rec.ok and [r.message["i"] for r in rec.records] == list(range(10))


def test_a_partly_written_record_is_cut_off(tmp_path, monkeypatch):
    import resource

    path = tmp_path / "p.dgrec"
    w = RecordingWriter(path, RecordingHeader(source="t"))
    w.write("a", {"i": 0})
    size = path.stat().st_size
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (size + 20, hard))  # the next record gets 20 bytes in, then EFBIG
    try:
        assert not w.write("a", {"i": 1, "pad": "x" * 200})
        assert path.stat().st_size == size and w.error is not None
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    w.close()
    rec = read_recording(path)
    assert rec.ok and [r.message["i"] for r in rec.records] == [0, 1]


def test_appending_to_a_long_recording_does_not_read_it_through(tmp_path, monkeypatch):
    """A restarted recorder writes at once, however long its file (issue 24 item 5: a study recording read through
    took 27 s); the close record's count is still right, for a killed (torn) file and for a closed one."""
    path = tmp_path / "long.dgrec"
    with RecordingWriter(path, RecordingHeader(source="test")) as w:
        for i in range(3000):
            w.write("a", {"i": i})
    os.truncate(path, path.stat().st_size - 3)  # killed inside the close record
    iterated = []
    original = RecordingReader.__iter__
    monkeypatch.setattr(RecordingReader, "__iter__", lambda self: iterated.append(1) or original(self))
    with RecordingWriter(path, RecordingHeader(source="ignored"), append=True) as w:
        assert iterated == [] and w.header.source == "test"
        w.write("a", {"i": 3000})
    with RecordingWriter(path, RecordingHeader(source="ignored"), append=True) as w:  # a closed one
        w.write("a", {"i": 3001})
    assert iterated == []
    monkeypatch.undo()
    rec = read_recording(path)
    assert rec.ok and [r.message["i"] for r in rec.records] == list(range(3002))
    with RecordingReader(path) as reader:
        assert reader.tail().close_records == 3002
