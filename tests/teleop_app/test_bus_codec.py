"""Codec and schema tests: round trips for every schema, and 1,000 garbled payloads per topic rejected, counted, never fatal."""
from __future__ import annotations

import logging
import math
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from teleop_app.bus import Bus, BusConfig, CodecError, SchemaError, decode, encode, keys, make, validate
from teleop_app.bus.examples import example
from teleop_app.bus.schemas import ANY, SCHEMAS

TOPIC_OF_SCHEMA = {
    "glove_frame": keys.GLOVE_FRAME, "teleop_command": keys.TELEOP_COMMAND,
    "controller_action": keys.CONTROLLER_ACTION, "robot_state": keys.ROBOT_STATE,
    "robot_applied": keys.ROBOT_APPLIED,
    "app_config": keys.APP_CONFIG, "trial_event": keys.TRIAL_EVENT, "heartbeat": keys.health("robot"),
    "camera_view": keys.CAMERA_VIEW,
}


def assert_msg_equal(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert set(a) == set(b)
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert isinstance(b[k], np.ndarray) and a[k].dtype == b[k].dtype and a[k].shape == b[k].shape
            np.testing.assert_array_equal(a[k], b[k])
        else:
            assert a[k] == b[k], k


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("schema_name", sorted(SCHEMAS))
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("optional", [True, False])
def test_round_trip_every_schema(schema_name: str, dtype: type, optional: bool) -> None:
    msg = example(schema_name, dtype=dtype, optional=optional)
    assert msg["schema"] == schema_name and msg["v"] == SCHEMAS[schema_name].version
    back = validate(schema_name, decode(encode(msg)))
    assert_msg_equal(msg, back)
    assert keys.schema_for(TOPIC_OF_SCHEMA[schema_name]) == schema_name


def test_any_length_dimension() -> None:
    for t in (1, 5):
        msg = example("controller_action", t_len=t)
        assert validate("controller_action", decode(encode(msg)))["keypoint_offsets"].shape == (t, 8, 3)
    with pytest.raises(SchemaError) as e:
        example("controller_action", t_len=0)
    assert e.value.code == "wrong_shape"


def test_make_coerces_lists_and_fills_header() -> None:
    msg = make("glove_frame", t_s=1.0, seq=3, source="live", keypoints=[[0.0, 0.0, 0.0]] * 21,
               wrist_pos=[0, 0, 0], wrist_quat=[1, 0, 0, 0])
    assert msg["keypoints"].dtype == np.float64 and msg["keypoints"].shape == (21, 3)
    assert msg["wrist_quat"].dtype == np.float64  # int lists become float arrays
    assert msg["schema"] == "glove_frame" and msg["v"] == 1
    with pytest.raises(SchemaError):
        make("glove_frame", schema="x", t_s=1.0)


def test_validate_is_strict_where_make_coerces() -> None:
    wire = dict(example("glove_frame"))
    wire["wrist_pos"] = [0.0, 0.0, 0.0]  # a list on the wire is not an array
    with pytest.raises(SchemaError) as e:
        validate("glove_frame", wire)
    assert e.value.code == "wrong_type"
    wire["wrist_pos"] = np.zeros(3, np.int32)
    with pytest.raises(SchemaError) as e:
        validate("glove_frame", wire)
    assert e.value.code == "wrong_dtype"


@pytest.mark.parametrize(
    "mutate, code",
    [
        (lambda m: m.update(schema="robot_state"), "wrong_schema"),
        (lambda m: m.pop("schema"), "wrong_schema"),
        (lambda m: m.update(v=2), "wrong_version"),
        (lambda m: m.update(v=True), "wrong_version"),
        (lambda m: m.update(v=1.0), "wrong_version"),
        (lambda m: m.pop("v"), "wrong_version"),
        (lambda m: m.pop("seq"), "missing_field"),
        (lambda m: m.update(colour="red"), "unknown_field"),
        (lambda m: m.update(seq=1.5), "wrong_type"),
        (lambda m: m.update(seq=True), "wrong_type"),
        (lambda m: m.update(seq=-1), "out_of_range"),
        (lambda m: m.update(t_s=float("nan")), "non_finite"),
        (lambda m: m.update(t_s=float("inf")), "non_finite"),
        (lambda m: m.update(t_s="now"), "wrong_type"),
        (lambda m: m.update(source=7), "wrong_type"),
        (lambda m: m.update(keypoints=np.zeros((20, 3))), "wrong_shape"),
        (lambda m: m.update(keypoints=np.zeros(63)), "wrong_shape"),
        (lambda m: m.update(keypoints=np.full((21, 3), np.inf)), "non_finite"),
        (lambda m: m.update(joint_angles=np.array([0.1, np.nan])), "non_finite"),
        (lambda m: m.update(joint_angles=np.zeros(0)), "wrong_shape"),
        (lambda m: m.update(wrist_quat=np.zeros(4, np.float16)), "wrong_dtype"),
    ],
)
def test_schema_rejections(mutate: Any, code: str) -> None:
    msg = dict(example("glove_frame"))
    mutate(msg)
    with pytest.raises(SchemaError) as e:
        validate("glove_frame", msg)
    assert e.value.code == code


def test_map_values_checked_everywhere() -> None:
    for bad, code in [({"f": [1.0, float("nan")]}, "non_finite"), ({"f": {"g": float("-inf")}}, "non_finite"),
                      ({"f": np.array([np.nan])}, "non_finite"), ({"f": {1: 2}}, "wrong_type"),
                      ({"f": b"bytes"}, "wrong_type")]:
        with pytest.raises(SchemaError) as e:
            validate("robot_state", dict(example("robot_state"), contacts=bad))
        assert e.value.code == code
    with pytest.raises(SchemaError) as e:
        validate("trial_event", dict(example("trial_event"), event="explode"))
    assert e.value.code == "bad_value"
    with pytest.raises(SchemaError) as e:
        validate("nope", {})
    assert e.value.code == "unknown_schema"


# ---------------------------------------------------------------- codec


def test_codec_arrays_and_scalars() -> None:
    obj = {"be": np.arange(6, dtype=">f8").reshape(2, 3), "b": np.array([True, False]), "z": np.zeros((0, 3), np.float32),
           "s": np.float32(1.5), "i": np.int64(7), "t": (1, 2), "u": np.arange(3, dtype=np.uint16)}
    back = decode(encode(obj))
    assert back["be"].dtype == np.dtype("<f8") and back["be"].flags.writeable
    np.testing.assert_array_equal(back["be"], obj["be"])
    assert back["b"].dtype == np.bool_ and back["z"].shape == (0, 3)
    assert back["s"] == 1.5 and back["i"] == 7 and back["t"] == [1, 2] and back["u"].dtype == np.uint16


@pytest.mark.parametrize("bad", [np.array([object()], dtype=object), np.zeros(2, np.complex128), {1, 2}, object(),
                                 np.array(["a"]), np.zeros((1,) * 9)])
def test_encode_rejects(bad: Any) -> None:
    with pytest.raises(CodecError):
        encode({"x": bad})


@pytest.mark.parametrize(
    "payload",
    [
        b"", b"\xc1", b"\x81", b"\x92\x01", msgpack.packb({1: 2}), msgpack.packb({"a": 1}) + b"\x00",
        msgpack.packb(msgpack.ExtType(5, b"abc")), msgpack.packb({"__nd__": 1, "dtype": "|O", "shape": [1], "data": b"\0" * 8}),
        msgpack.packb({"__nd__": 1, "dtype": "<c16", "shape": [1], "data": b"\0" * 16}),
        msgpack.packb({"__nd__": 1, "dtype": "<f4", "shape": [3], "data": b"\0" * 8}),
        msgpack.packb({"__nd__": 1, "dtype": "<f4", "shape": [-1], "data": b""}),
        msgpack.packb({"__nd__": 1, "dtype": "<f4", "shape": [2**40, 2**40], "data": b""}),
        msgpack.packb({"__nd__": 1, "dtype": "<f4", "shape": "3", "data": b"\0" * 12}),
        msgpack.packb({"__nd__": 2, "dtype": "<f4", "shape": [3], "data": b"\0" * 12}),
        msgpack.packb({"__nd__": 1, "dtype": "<f4", "shape": [3], "data": "x" * 12}),
        msgpack.packb({"__nd__": 1, "dtype": "<f4", "shape": [3]}),
        b"\xdd\xff\xff\xff\xff", b"\xdb\x7f\xff\xff\xff",  # huge declared array / string lengths
        b"\x91" * 100_000,  # deep nesting
    ],
)
def test_decode_rejects_with_codec_error(payload: bytes) -> None:
    with pytest.raises(CodecError):
        decode(payload)


def test_decode_size_limit_and_type() -> None:
    from teleop_app.bus.codec import MAX_MESSAGE_BYTES

    with pytest.raises(CodecError) as e:
        decode(b"\x00" * (MAX_MESSAGE_BYTES + 1))
    assert e.value.code == "too_large"
    with pytest.raises(CodecError):
        decode("not bytes")  # type: ignore[arg-type]


# ---------------------------------------------------------------- fuzz through the subscription pipeline


class _FakePayload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _FakeSample:
    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr = key
        self.kind = zenoh.SampleKind.PUT
        self.payload = _FakePayload(data)


class _FakeSession:
    """Stands in for zenoh.Session so the decode/validate/count pipeline runs without a network."""

    def __init__(self) -> None:
        self.callbacks: list[Any] = []

    def declare_subscriber(self, key: str, cb: Any) -> Any:
        self.callbacks.append(cb)

        class _H:
            def undeclare(self) -> None:
                pass

        return _H()

    def close(self) -> None:
        pass


def _wrong_value(kind: str, rng: np.random.Generator) -> Any:
    choices = {
        "float": ["x", [1.0], {"a": 1.0}, True, b"\x00"],
        "int": [1.5, "1", True, [1], float("nan")],
        "bool": [1, 0, "true", 1.0, [True]],
        "str": [1, 2.5, b"bytes", ["a"], {"a": "b"}],
        "map": [[1, 2], "m", 3, 1.5],
        "array": [[0.0, 1.0], 1.0, "arr", np.zeros(3, np.int32), np.zeros(2, np.float16), {"a": 1}],
    }[kind]
    return choices[int(rng.integers(len(choices)))]


def garble(schema_name: str, rng: np.random.Generator, i: int) -> tuple[bytes, bool]:
    """One garbled payload; returns (payload, must_be_rejected). Bit flips may still decode to a valid message."""
    schema = SCHEMAS[schema_name]
    msg = dict(example(schema_name, seed=i))
    kind = i % 10
    if kind == 0:
        return rng.bytes(int(rng.integers(0, 300))), True
    if kind == 1:
        good = encode(msg)
        return good[: int(rng.integers(0, len(good)))], True
    if kind == 2:
        b = bytearray(encode(msg))
        for _ in range(int(rng.integers(1, 4))):
            j = int(rng.integers(len(b)))
            b[j] ^= 1 << int(rng.integers(8))
        return bytes(b), False
    required = [f for f in schema.fields if f.required]
    f = required[int(rng.integers(len(required)))]
    if kind == 3:
        msg[f.name] = _wrong_value(f.kind, rng)
    elif kind == 4:
        floats = [g for g in schema.fields if g.kind in ("float", "array") and g.name in msg]
        g = floats[int(rng.integers(len(floats)))]
        bad = [float("nan"), float("inf"), float("-inf")][int(rng.integers(3))]
        if g.kind == "float":
            msg[g.name] = bad
        else:
            a = msg[g.name].copy()
            a.flat[int(rng.integers(a.size))] = bad
            msg[g.name] = a
    elif kind == 5:
        msg["v"] = [0, 2, "1", 1.0, True, None, 99][int(rng.integers(7))]
    elif kind == 6:
        others = [s for s in SCHEMAS if s != schema_name] + ["", None, 1]
        msg["schema"] = others[int(rng.integers(len(others)))]
    elif kind == 7:
        arrays = [g for g in schema.fields if g.kind == "array"]
        if arrays:
            g = arrays[int(rng.integers(len(arrays)))]
            assert g.shape is not None
            shape = [2 if s == ANY else s for s in g.shape]
            mode = int(rng.integers(3))
            shape = shape[:-1] if mode == 0 and len(shape) > 1 else shape + [1] if mode == 1 else [s + 1 for s in shape]
            msg[g.name] = np.zeros(shape, np.float32)
        else:
            msg.pop(f.name)
    elif kind == 8:
        msg.pop(f.name)
    else:
        # codec-level garbage inside an otherwise valid message
        arrays = [g.name for g in schema.fields if g.kind == "array"]
        name = arrays[0] if arrays else f.name
        bad_arrays = [{"__nd__": 1, "dtype": "|O", "shape": [1], "data": b"\0" * 8},
                      {"__nd__": 1, "dtype": "<f4", "shape": [5], "data": b"\0" * 4},
                      {"__nd__": 1, "dtype": "<f4"}]
        raw = {k: v for k, v in msg.items() if not isinstance(v, np.ndarray)}
        raw[name] = bad_arrays[int(rng.integers(len(bad_arrays)))]
        return msgpack.packb(raw, use_bin_type=True), True
    return encode(msg), True


@pytest.mark.parametrize("schema_name", sorted(SCHEMAS))
def test_thousand_garbled_payloads_per_topic(schema_name: str, caplog: pytest.LogCaptureFixture) -> None:
    session = _FakeSession()
    bus = Bus(BusConfig(), node="fuzz", session=session)  # type: ignore[arg-type]
    topic = TOPIC_OF_SCHEMA[schema_name]
    got: list[dict[str, Any]] = []
    sub = bus.subscribe(topic, got.append)
    lv = bus.latest(topic)
    rng = np.random.default_rng(1234)
    must_reject = 0
    with caplog.at_level(logging.WARNING, logger="teleop_app.bus"):
        for i in range(1000):
            payload, must = garble(schema_name, rng, i)
            must_reject += must
            for cb in session.callbacks:
                cb(_FakeSample(keys.key(topic), payload))
        good = example(schema_name, seed=99999, t_s=2e9, **({"seq": 10**9} if SCHEMAS[schema_name].field("seq") else {}))
        for cb in session.callbacks:
            cb(_FakeSample(keys.key(topic), encode(good)))
    c = sub.counters()[topic]
    assert c["received"] == 1001
    assert c["accepted"] + c["rejected_total"] == 1001
    assert c["rejected_total"] >= must_reject
    assert c["callback_errors"] == 0
    assert len(got) == c["accepted"] and got[-1]["t_s"] == 2e9
    for m in got:  # whatever got through is a valid message
        validate(schema_name, m)
    assert lv.get() is not None  # the reader still works after the flood (a bit flip may have set a later t_s)
    # rate-limited: at most one line per (topic, reason) in this burst, however many rejections
    lines = [r for r in caplog.records if "rejected message" in r.getMessage()]
    assert 0 < len(lines) <= len(bus.counters()[topic]["rejected"])
    bus.close()


def test_callback_exceptions_are_counted_not_fatal() -> None:
    session = _FakeSession()
    bus = Bus(BusConfig(), node="t", session=session)  # type: ignore[arg-type]
    seen: list[int] = []

    def flaky(msg: dict[str, Any]) -> None:
        seen.append(msg["seq"])
        if msg["seq"] % 2:
            raise RuntimeError("boom")

    bus.subscribe(keys.ROBOT_STATE, flaky)
    (cb,) = session.callbacks
    for s in range(6):
        cb(_FakeSample(keys.key(keys.ROBOT_STATE), encode(example("robot_state", seq=s))))
    c = bus.counters()[keys.ROBOT_STATE]
    assert seen == list(range(6)) and c["accepted"] == 6 and c["callback_errors"] == 3
    bus.close()


def test_latest_value_freshness() -> None:
    session = _FakeSession()
    bus = Bus(BusConfig(), node="t", session=session)  # type: ignore[arg-type]
    lv = bus.latest(keys.ROBOT_STATE, restart_after_s=0.2)
    assert lv.get() is None and lv.age_s is None
    (cb,) = session.callbacks

    def send(seq: int, t_s: float) -> None:
        cb(_FakeSample(keys.key(keys.ROBOT_STATE), encode(example("robot_state", seq=seq, t_s=t_s))))

    send(5, 100.0)
    send(4, 101.0)  # older by seq
    send(5, 101.0)  # duplicate seq
    send(6, 99.0)  # going back in time
    assert lv.get()["seq"] == 5
    send(7, 100.0)  # same t_s, newer seq: accepted
    assert lv.get()["seq"] == 7 and lv.age_s is not None and lv.age_s < 0.2
    rej = lv.counters()[keys.ROBOT_STATE]["rejected"]
    assert rej == {"stale.seq": 2, "stale.time": 1}
    import time

    time.sleep(0.25)
    assert lv.get(max_age_s=0.1) is None and lv.get(max_age_s=10.0)["seq"] == 7
    send(0, 50.0)  # after restart_after_s of silence a reset publisher is believed
    assert lv.get()["seq"] == 0
    bus.close()


def test_keys() -> None:
    assert keys.key(keys.ROBOT_STATE, "rigA") == "dexgen/rigA/robot/state"
    assert keys.all_topics("rigA") == "dexgen/rigA/**"
    assert keys.health("retargeter") == "health/retargeter"
    assert keys.schema_for("health/retargeter") == "heartbeat"
    assert keys.schema_for("health/a/b") is None and keys.schema_for("nope") is None
    assert keys.topic_of("dexgen/rigA/glove/frame", "rigA") == "glove/frame"
    assert keys.topic_of("dexgen/other/glove/frame", "rigA") is None
    with pytest.raises(ValueError):
        keys.health("a/b")
    with pytest.raises(ValueError):
        keys.key("x", "bad rig")
    assert math.isfinite(example("heartbeat")["rate_hz"])


def test_latest_value_absurd_seq_holds_nothing() -> None:
    """One message with seq 2**63-1 must not lock out the real publisher (issue 24: it held the robot ~1.1 s): the
    next real message, far below it with a t_s that does not go back, is a new epoch. A far-lower seq that also goes
    back in time stays stale."""
    session = _FakeSession()
    bus = Bus(BusConfig(), node="t", session=session)  # type: ignore[arg-type]
    lv = bus.latest(keys.TELEOP_COMMAND)  # restart_after_s=1.0, as the robot's
    (cb,) = session.callbacks

    def send(seq: int, t_s: float) -> None:
        cb(_FakeSample(keys.key(keys.TELEOP_COMMAND), encode(example("teleop_command", seq=seq, t_s=t_s))))

    send(5, 100.0)
    send(2**63 - 1, 100.01)  # the absurd one: accepted, and superseded by the next real message at once
    send(6, 100.02)
    assert lv.get()["seq"] == 6
    send(7, 100.03)
    assert lv.get()["seq"] == 7
    send(3, 100.04)  # an ordinary stale message still is one
    send(2**40, 100.05)
    send(5000, 99.0)  # far below, but older: stale by time, not a new epoch
    assert lv.get()["seq"] == 2**40
    assert lv.counters()[keys.TELEOP_COMMAND]["rejected"] == {"stale.seq": 2}
    bus.close()


# ---------------------------------------------------------------- the msgspec codec and the typed fast path


def _wire_reference(obj: Any) -> Any:
    """obj as the documented wire structure (arrays as their tagged maps), for msgpack-python to pack."""
    if isinstance(obj, np.ndarray):
        return {"__nd__": 1, "dtype": obj.dtype.str, "shape": list(obj.shape), "data": obj.tobytes()}
    if isinstance(obj, dict):
        return {k: _wire_reference(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_wire_reference(v) for v in obj]
    return obj


@pytest.mark.parametrize("schema_name", sorted(SCHEMAS))
def test_encode_writes_the_documented_bytes(schema_name: str) -> None:
    """The wire format is a public interface (docs/bus.md, recordings): msgspec must write what msgpack-python wrote."""
    for dtype in (np.float32, np.float64):
        msg = example(schema_name, dtype=dtype, optional=True)
        want = msgpack.packb(_wire_reference(msg), use_bin_type=True)
        assert encode(msg) == want
        assert encode(msg, checked=True) == want
    big = {"x": np.arange(70_000, dtype=np.float32)}  # a bin32 header
    assert encode(big) == msgpack.packb(_wire_reference(big), use_bin_type=True)


@pytest.mark.parametrize("bad", [{1, 2}, frozenset({1}), __import__("datetime").datetime(2026, 1, 1),
                                 __import__("uuid").uuid4(), __import__("decimal").Decimal("1.5")])
def test_encode_refuses_what_msgspec_would_write_by_itself(bad: Any) -> None:
    with pytest.raises(CodecError) as e:
        encode({"x": [bad]})
    assert e.value.code == "bad_type"


def test_decode_refuses_the_timestamp_extension() -> None:
    import datetime

    payload = msgpack.packb({"t": datetime.datetime(2026, 1, 1, tzinfo=datetime.timezone.utc)}, datetime=True)
    with pytest.raises(CodecError) as e:
        decode(payload)
    assert e.value.code == "bad_type"


def _outcome(fn: Any) -> Any:
    try:
        return ("ok", fn())
    except (CodecError, SchemaError) as e:
        return (type(e).__name__, e.code)


@pytest.mark.parametrize("schema_name", sorted(SCHEMAS))
def test_typed_fast_path_matches_the_plain_one(schema_name: str) -> None:
    """decode_validated must accept exactly what validate(decode()) accepts, with the same result, and refuse the rest
    with the same error: 1,000 garbled payloads per schema and the valid examples."""
    from teleop_app.bus.typed_decode import decode_validated

    rng = np.random.default_rng(77)
    payloads = [garble(schema_name, rng, i)[0] for i in range(1000)]
    payloads += [encode(example(schema_name, dtype=d, optional=o)) for d in (np.float32, np.float64) for o in (0, 1)]
    accepted = 0
    for p in payloads:
        fast = _outcome(lambda p=p: decode_validated(schema_name, p))
        plain = _outcome(lambda p=p: validate(schema_name, decode(p)))
        assert fast[0] == plain[0], (p[:60], fast, plain)
        if fast[0] == "ok":
            accepted += 1
            assert_msg_equal(plain[1], fast[1])
            assert list(fast[1]) == list(plain[1])
        else:
            assert fast[1] == plain[1], (p[:60], fast, plain)
    assert accepted >= 4


def test_typed_fast_path_takes_valid_messages_without_the_plain_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """A valid message never reaches the plain path (else the fast path would be a no-op that cannot fail)."""
    from teleop_app.bus import typed_decode

    def plain(*_a: Any) -> Any:
        raise AssertionError("the plain path ran for a valid message")

    monkeypatch.setattr(typed_decode, "validate", plain)
    for schema_name in SCHEMAS:
        for o in (True, False):
            msg = example(schema_name, optional=o)
            assert_msg_equal(msg, typed_decode.decode_validated(schema_name, encode(msg)))
    nan = dict(example("robot_state"))
    nan["hand_q"] = nan["hand_q"].copy()
    nan["hand_q"][3] = float("nan")
    with pytest.raises(AssertionError, match="plain path"):  # a refused one does, for its exact error
        typed_decode.decode_validated("robot_state", encode(nan))


def test_typed_fast_path_refuses_what_the_codec_refuses_inside_maps() -> None:
    """Free-form map values are decoded by msgspec without msgpack-python's limits: the checks must refuse them."""
    from teleop_app.bus.codec import MAX_CONTAINER_LEN
    from teleop_app.bus.typed_decode import decode_validated

    hb = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in example("heartbeat").items()}
    for counters in ({"robot/state": {"x": [0] * (MAX_CONTAINER_LEN + 1)}}, {"k": {1: 2}}, {b"k": 1}):
        payload = msgpack.packb({**hb, "counters": counters}, use_bin_type=True)
        with pytest.raises((CodecError, SchemaError)):
            decode_validated("heartbeat", payload)
        with pytest.raises((CodecError, SchemaError)):
            validate("heartbeat", decode(payload))


def _nested(depth: int, leaf: Any, as_list: bool = False) -> Any:
    v = leaf
    for _ in range(depth):
        v = [v] if as_list else {"k": v}
    return v


def _map_variants() -> list[Any]:
    import datetime

    nd = {"__nd__": 1, "dtype": "<f4", "shape": [2], "data": np.zeros(2, np.float32).tobytes()}
    out: list[Any] = [
        {"a": 1, "b": 2.5, "c": "x", "d": None, "e": True, "f": [1, 2.5, "y", None], "g": {"h": {"i": [1, {"j": 0}]}}},
        {"a": float("nan")}, {"a": {"b": [1.0, float("inf")]}}, {"a": [float("-inf")]}, {"a": b"bytes"},
        {"a": {1: 2}}, {"a": {b"k": 2}}, {"a": nd}, {"a": [nd]}, {"t": datetime.datetime(2026, 1, 1, tzinfo=datetime.timezone.utc)},
        {"a": True, "b": 0}, {"k" * 65: 1.0}, {f"k{i}": float(i) for i in range(40)}, {"a": "text"}, {"a": [1, 2]}, {},
        {"a": 2**63}, {"a": -(2**63)}, {"a": 1e308}, [1, 2], "not a map", 3,
    ]
    for d in range(5, 11):
        out += [{"a": _nested(d, 1)}, {"a": _nested(d, {})}, {"a": _nested(d, 1, as_list=True)}, {"a": _nested(d, [])}]
    return out


@pytest.mark.parametrize("schema_name", sorted(s for s in SCHEMAS if any(f.kind == "map" for f in SCHEMAS[s].fields)))
def test_typed_fast_path_matches_the_plain_one_on_maps(schema_name: str) -> None:
    """Free-form and numeric maps (nesting, NaN deep down, bytes, odd keys, bounds, arrays inside): the msgspec types
    of typed_decode must take exactly what schemas._check_plain takes."""
    from teleop_app.bus.typed_decode import decode_validated

    base = _wire_reference(example(schema_name, optional=True))
    maps = [f.name for f in SCHEMAS[schema_name].fields if f.kind == "map"]
    accepted = refused = 0
    for name in maps:
        for variant in _map_variants():
            payload = msgpack.packb({**base, name: variant}, use_bin_type=True, datetime=True)
            fast = _outcome(lambda p=payload: decode_validated(schema_name, p))
            plain = _outcome(lambda p=payload: validate(schema_name, decode(p)))
            assert fast[0] == plain[0], (name, str(variant)[:80], fast, plain)
            if fast[0] == "ok":
                accepted += 1
                assert repr(fast[1]) == repr(plain[1])
            else:
                refused += 1
                assert fast[1] == plain[1], (name, str(variant)[:80], fast, plain)
    assert accepted and refused
    # A nested map of plain values takes the fast path whole (the plain one is not run for it).
    with pytest.MonkeyPatch.context() as mp:
        from teleop_app.bus import typed_decode

        mp.setattr(typed_decode, "validate", lambda *_a: pytest.fail("the plain path ran for a valid map"))
        rich = _map_variants()[0] if not any(f.numeric_values for f in SCHEMAS[schema_name].fields) else {"a": 1.5}
        for name in maps:
            payload = msgpack.packb({**base, name: rich}, use_bin_type=True)
            assert decode_validated(schema_name, payload)[name] == rich
