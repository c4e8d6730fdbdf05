"""Versioned message schemas as small declarative field specs, with `make` (build + validate) and `validate` (check a received map)."""
from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .codec import MAX_CONTAINER_LEN

ANY = -1  # a dimension that may take any length >= 1, e.g. T in (T, 8, 3)
ARRAY_DTYPES = (np.dtype("<f4"), np.dtype("<f8"))  # float arrays may travel as float32 or float64
MAX_MAP_DEPTH = 8
# A quaternion whose norm is this far from 1 is not a rotation a producer meant (a zero one from a tracker that
# lost the hand); closer ones are normalised by the consumer.
UNIT_NORM_TOL = 0.05
# Provenance stamps per trace map. Each hop copies the trace it received and adds a few stamps, so each
# downstream schema allows a few more: a received trace always fits in the message built from it.
MAX_BOUNDED_KEY_LEN = 64  # key length in a map with max_items
TRACE_MAX_ITEMS = {"teleop_command": 16, "controller_action": 24, "robot_applied": 32}


class SchemaError(ValueError):
    """A message that does not fit its schema; `code` is a short category for counters, `reason` the detail."""

    def __init__(self, code: str, reason: str) -> None:
        super().__init__(f"{code}: {reason}")
        self.code = code
        self.reason = reason


@dataclass(frozen=True)
class Field:
    """One field: kind is float | int | str | bool | array | map; shape only for arrays (ANY = any length >= 1)."""

    name: str
    kind: str
    shape: tuple[int, ...] | None = None
    required: bool = True
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] | None = None
    doc: str = ""
    # Degenerate-but-well-typed values a consumer cannot use are refused here, once, for every consumer.
    unit_norm: bool = False  # a quaternion: its norm must be within UNIT_NORM_TOL of 1
    max_items: int | None = None  # a map: at most this many entries
    numeric_values: bool = False  # a map: values are numbers only (no strings, lists or maps)


@dataclass(frozen=True)
class Schema:
    name: str
    version: int
    topic: str
    fields: tuple[Field, ...]
    doc: str = ""

    def field(self, name: str) -> Field | None:
        return next((f for f in self.fields if f.name == name), None)


def _f(name: str, doc: str = "", **kw: Any) -> Field:
    return Field(name, "float", doc=doc, **kw)


def _i(name: str, doc: str = "", **kw: Any) -> Field:
    return Field(name, "int", doc=doc, **kw)


def _a(name: str, shape: tuple[int, ...], doc: str = "", **kw: Any) -> Field:
    return Field(name, "array", shape=shape, doc=doc, **kw)


def _s(name: str, doc: str = "", **kw: Any) -> Field:
    return Field(name, "str", doc=doc, **kw)


def _b(name: str, doc: str = "", **kw: Any) -> Field:
    return Field(name, "bool", doc=doc, **kw)


def _m(name: str, doc: str = "", **kw: Any) -> Field:
    return Field(name, "map", doc=doc, **kw)


def _q(name: str, doc: str = "", **kw: Any) -> Field:
    return Field(name, "array", shape=(4,), doc=doc, unit_norm=True, **kw)


def _trace(schema_name: str, doc: str, **kw: Any) -> Field:
    return Field("trace", "map", doc=doc, max_items=TRACE_MAX_ITEMS[schema_name], numeric_values=True, **kw)


def _provenance(schema_name: str, trace_doc: str) -> tuple[Field, Field]:
    """The optional glove_age_s and trace of a command or action: the robot holds on the age of the operator's glove
    frame behind it (the retargeter sets it, the guidance node carries it on), the trace times the hops."""
    glove_age = _f("glove_age_s", "seconds since the operator's glove frame behind this message arrived at the "
                   "retargeter, when this was sent", required=False, min=0.0)
    return glove_age, _trace(schema_name, f"provenance: {trace_doc}", required=False)


# app_config ranges: the console's own control ranges; beyond them no action could come in time (a 10 Hz controller
# cannot run 1000 DDIM steps) or the guidance swamps the prior.
MAX_GUIDANCE_STRENGTH = 10.0
MAX_DDIM_STEPS = 50

T_S = _f("t_s", "source timestamp, seconds (time.time() of the producer)")
SEQ = _i("seq", "per-publisher sequence number, increasing", min=0)

SCHEMAS: dict[str, Schema] = {
    s.name: s
    for s in (
        Schema("glove_frame", 1, "glove/frame", (
            T_S, SEQ,
            _s("source", "adapter that produced the frame (synthetic, replay, live, ...)"),
            _s("session", "id of the publishing process (filled by the bus Publisher); a consumer follows one",
               required=False),
            _a("keypoints", (21, 3), "21 human keypoints, MANO/MediaPipe order, wrist frame, metres"),
            _a("wrist_pos", (3,), "wrist position in the world, metres"),
            _q("wrist_quat", "wrist orientation in the world, wxyz, unit"),
            _a("joint_angles", (ANY,), "human joint angles if the glove gives them, radians", required=False),
            _f("replay_t_s", "replay only: this frame's position in the recording, seconds", min=0.0, required=False),
            _s("handedness", "a tracker's operator hand", required=False, choices=("right", "left")),
            _f("confidence", "a tracker's confidence in the hand, 0..1", required=False, min=0.0),
        ), "one frame of the operator's hand"),
        Schema("teleop_command", 1, "teleop/command", (
            T_S, SEQ,
            _i("glove_seq", "seq of the glove frame this was retargeted from", min=0),
            _a("hand_q_target", (16,), "Allegro joint targets, radians"),
            _a("keypoints", (8, 3), "commanded robot keypoints, hand frame, metres"),
            _a("wrist_pos", (3,), "commanded wrist position, world, metres"),
            _q("wrist_quat", "commanded wrist orientation, world, wxyz, unit"),
            _a("arm_q_target", (7,), "Panda joint targets from IK, radians", required=False),
            _f("glove_t_s", "t_s of the source glove frame", required=False),
            *_provenance("teleop_command", "time.monotonic_ns() stamps along the path (glove_rx_ns, command_ns)"),
        ), "retargeted coarse command"),
        Schema("controller_action", 1, "controller/action", (
            T_S, SEQ,
            _i("command_seq", "seq of the teleop command this action answers", min=0),
            _a("hand_q_target", (16,), "joint targets to execute, radians"),
            _a("keypoint_offsets", (ANY, 8, 3), "guided future keypoint offsets Δx, hand frame, metres"),
            _a("input_offsets", (ANY, 8, 3), "the operator's offsets Δx_input the guidance pulled toward"),
            _b("assist", "False: raw teleop passed through"),
            _f("guidance_strength", "α of the guided sampling", min=0.0),
            _i("ddim_steps", "DDIM steps used", min=0),
            _f("latency_ms", "time from command receipt to action", min=0.0),
            _a("arm_q_target", (7,), "Panda joint targets, radians", required=False),
            _m("guidance", "the guidance settings in force (controller.model.GuidanceSettings as a map)",
               required=False),
            *_provenance("controller_action", "the command's trace plus glove_seq, command_rx_ns, tick_ns, action_ns"),
        ), "DexGen controller output"),
        Schema("robot_state", 1, "robot/state", (
            T_S, SEQ,
            _f("sim_time_s", "simulation time, seconds"),
            _a("hand_q", (16,)), _a("hand_qd", (16,)), _a("hand_q_target", (16,)),
            _a("keypoints", (8, 3), "robot keypoints, hand frame, metres"),
            _a("arm_q", (7,)), _a("arm_q_target", (7,)),
            _s("object_name"),
            _a("object_pos", (3,), "world, metres"), _q("object_quat", "world, wxyz, unit"),
            _m("contacts", "str -> scalars/lists, e.g. per-fingertip force"),
            _s("command_source", "what the hand follows: teleop | controller | hold | estop | no_config | reset"),
            _b("stale", "the robot is holding because its command stream went stale"),
            _a("hand_base_pos", (3,), "hand base (wrist) position, world, metres", required=False),
            _q("hand_base_quat", "hand base (wrist) orientation, world, wxyz, unit", required=False),
            _m("safety", "what the robot's safety layer did: estop, config, hand/arm sources, limits that acted",
               required=False),
            _i("stale_holds", "times the robot began holding for want of a fresh command (since it started)",
               min=0, required=False),
            _m("scene", "what is simulated: task (or free), object_name, wrist, start_index, target_index, "
               "target_object_pos/quat (hand frame), target_hand_q, reset_count", required=False),
        ), "state of the simulated robot and object"),
        Schema("robot_applied", 1, "robot/applied", (
            T_S, SEQ,
            _s("source", "teleop | controller: which stream's hand target was applied"),
            _i("msg_seq", "seq of the teleop command or controller action applied", min=0),
            _trace("robot_applied", "the applied message's trace plus rx_ns, applied_ns, step_ns (time.monotonic_ns())"),
        ), "diagnostic: one hand target the robot node applied (RobotNodeConfig.publish_applied)"),
        Schema("app_config", 1, "app/config", (
            T_S, SEQ,
            _b("assist"),
            _f("guidance_strength", "α of the guided sampling", min=0.0, max=MAX_GUIDANCE_STRENGTH),
            _i("ddim_steps", "DDIM steps per action", min=1, max=MAX_DDIM_STEPS),
            _s("mode"), _s("input_source"), _s("object_name"), _b("estop"),
            _m("extra", required=False),
        ), "operator settings from the console"),
        Schema("trial_event", 1, "trial/event", (
            T_S,
            _s("trial_id"), _s("participant"), _s("condition"), _s("task"),
            _s("event", choices=("start", "stop", "success", "failure", "fall", "note")),
            _m("data", required=False),
        ), "user-study trial log entry"),
        Schema("camera_view", 1, "camera/view", (
            T_S, SEQ,
            _s("source", "the camera or video"),
            _s("state", "tracked | no_hand | low_confidence | wrong_hand | error | finished",
               choices=("tracked", "no_hand", "low_confidence", "wrong_hand", "error", "finished")),
            _s("status", "one line: state, rate, counts (or why there are no frames)"),
            _f("tracking_hz", "frames with a tracked hand per second, last 2 s", min=0.0),
            _m("image", "the picture with the landmarks drawn: {jpeg: uint8 (N,) JPEG bytes, width, height}",
               required=False),
        ), "the camera input as the console shows it"),
        Schema("heartbeat", 1, "health/<node>", (
            T_S, SEQ,
            _s("node"), _i("pid", min=0), _s("status"), _f("rate_hz", min=0.0),
            _m("counters", required=False),
        ), "node liveness and counters"),
    )
}

_RESERVED = ("schema", "v")


def get_schema(schema_name: str) -> Schema:
    try:
        return SCHEMAS[schema_name]
    except (KeyError, TypeError):
        raise SchemaError("unknown_schema", f"no schema named {schema_name!r}") from None


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


_FLOAT_DTYPES = frozenset(ARRAY_DTYPES)  # a set: `dtype in` a tuple compares each one (≈ 1 µs), a set hashes
# Arrays up to this many elements are checked for NaN/inf as Python floats: a numpy call costs more than the work.
SMALL_ARRAY = 64
_SCALARS = (str, int, bool, type(None))  # exact types a free-form map value passes unchanged


def _all_finite(a: np.ndarray) -> bool:
    """Whether every element of a float array is finite."""
    if a.size <= SMALL_ARRAY:
        # A NaN or inf anywhere makes the sum non-finite; a finite sum means every element is finite. Only a sum
        # that overflowed (or a real NaN/inf) is looked at element by element.
        if math.isfinite(sum(a.ravel().tolist())):
            return True
    return bool(np.isfinite(a).all())


def _check_plain(value: Any, where: str, depth: int = 0) -> Any:
    """Validate a free-form map value: str keys, plain scalars/lists/arrays, every float finite."""
    if depth > MAX_MAP_DEPTH:
        raise SchemaError("too_deep", f"{where}: nested deeper than {MAX_MAP_DEPTH}")
    t = type(value)
    if (t is dict or t is list) and len(value) > MAX_CONTAINER_LEN:  # what codec.decode refuses, for typed_decode
        raise SchemaError("too_large", f"{where} has {len(value)} entries > {MAX_CONTAINER_LEN}")
    if t is dict and depth < MAX_MAP_DEPTH:  # the common case, its plain scalars checked inline (no call, no path)
        out = {}
        for k, v in value.items():
            if type(k) is not str and not isinstance(k, str):
                raise SchemaError("wrong_type", f"{where} has a non-str key {k!r}"[:120])
            tv = type(v)
            if tv in _SCALARS:
                out[k] = v
            elif tv is float and math.isfinite(v):
                out[k] = v
            else:
                out[k] = _check_plain(v, f"{where}.{k}", depth + 1)
        return out
    if t is list and depth < MAX_MAP_DEPTH:
        return [v if (type(v) is float and math.isfinite(v)) or type(v) in _SCALARS
                else _check_plain(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value)]
    if value is None or isinstance(value, (bool, str, int)):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise SchemaError("non_finite", f"{where} is {value}")
        return value
    if isinstance(value, (np.bool_, np.integer, np.floating)):
        return _check_plain(value.item(), where, depth)
    if isinstance(value, (list, tuple)):
        return [_check_plain(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value)]
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise SchemaError("wrong_type", f"{where} has a non-str key {k!r}"[:120])
            out[k] = _check_plain(v, f"{where}.{k}", depth + 1)
        return out
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            raise SchemaError("wrong_dtype", f"{where} has dtype {value.dtype}")
        if value.dtype.kind == "f" and not _all_finite(value):
            raise SchemaError("non_finite", f"{where} has NaN/inf")
        return value
    raise SchemaError("wrong_type", f"{where} has type {type(value).__name__}")


FieldCheck = Callable[[Any, bool], Any]  # (value, coerce) -> the normalised value, or raises SchemaError


def _range_check(f: Field) -> Callable[[Any], None] | None:
    lo, hi, where = f.min, f.max, f.name
    if lo is None and hi is None:
        return None

    def check(value: Any) -> None:
        if lo is not None and value < lo:
            raise SchemaError("out_of_range", f"{where}={value} < {lo}")
        if hi is not None and value > hi:
            raise SchemaError("out_of_range", f"{where}={value} > {hi}")
    return check


def _number_check(f: Field, integer: bool) -> FieldCheck:
    """A float field takes ints and floats (as float, finite); an int field ints only (numpy ints as int, no bools)."""
    where, in_range = f.name, _range_check(f)
    want = int if integer else float

    def check(value: Any, _coerce: bool) -> Any:
        if type(value) is not want:
            if integer and isinstance(value, np.integer) and not isinstance(value, np.bool_):
                value = int(value)
            elif not integer and _is_num(value):
                value = float(value)
            else:
                kind = "an int" if integer else "a number"
                raise SchemaError("wrong_type", f"{where} must be {kind}, got {type(value).__name__}")
        if not integer and not math.isfinite(value):
            raise SchemaError("non_finite", f"{where} is {value}")
        if in_range is not None:
            in_range(value)
        return value
    return check


def _bool_check(f: Field) -> FieldCheck:
    where = f.name

    def check(value: Any, _coerce: bool) -> bool:
        if isinstance(value, np.bool_):
            value = bool(value)
        if type(value) is not bool:
            raise SchemaError("wrong_type", f"{where} must be a bool, got {type(value).__name__}")
        return value
    return check


def _str_check(f: Field) -> FieldCheck:
    where, choices = f.name, f.choices

    def check(value: Any, _coerce: bool) -> str:
        if not isinstance(value, str):
            raise SchemaError("wrong_type", f"{where} must be a str, got {type(value).__name__}")
        if choices is not None and value not in choices:
            raise SchemaError("bad_value", f"{where}={value[:40]!r} not in {choices}")
        return value
    return check


def _map_check(f: Field) -> FieldCheck:
    where, max_items, numeric = f.name, f.max_items, f.numeric_values

    def check(value: Any, _coerce: bool) -> dict[str, Any]:
        if not isinstance(value, Mapping):
            raise SchemaError("wrong_type", f"{where} must be a map, got {type(value).__name__}")
        if max_items is not None:
            if len(value) > max_items:
                raise SchemaError("too_large", f"{where} has {len(value)} entries > {max_items}")
            if any(isinstance(k, str) and len(k) > MAX_BOUNDED_KEY_LEN for k in value):
                raise SchemaError("too_large", f"{where} has a key longer than {MAX_BOUNDED_KEY_LEN} characters")
        value = _check_plain(value, where)
        if numeric:
            bad = next((k for k, v in value.items() if not _is_num(v)), None)
            if bad is not None:
                raise SchemaError("wrong_type", f"{where}.{bad[:40]} must be a number")
        return value
    return check


def _array_check(f: Field) -> FieldCheck:
    where, shape, unit = f.name, f.shape, f.unit_norm

    def check(value: Any, coerce: bool) -> np.ndarray:
        # The common case (a float ndarray of the exact shape) is recognised with three cheap tests.
        if not (type(value) is np.ndarray and value.dtype in _FLOAT_DTYPES and value.shape == shape):
            value = _check_array_shape(f, value, coerce)
        if unit:
            vals = value.tolist()  # 4 Python floats: fast, and no overflow for finite entries
            if not math.isfinite(sum(vals)) and not np.isfinite(value).all():
                raise SchemaError("non_finite", f"{where} has NaN/inf")
            norm = math.hypot(*vals)
            if abs(norm - 1.0) > UNIT_NORM_TOL:
                raise SchemaError("not_unit", f"{where} has norm {norm:.3g}, need a unit quaternion (1 ± {UNIT_NORM_TOL})")
        elif not _all_finite(value):
            raise SchemaError("non_finite", f"{where} has NaN/inf")
        return value
    return check


_CHECKS: dict[str, Callable[[Field], FieldCheck]] = {
    "float": lambda f: _number_check(f, integer=False), "int": lambda f: _number_check(f, integer=True), "bool": _bool_check, "str": _str_check, "map": _map_check,
    "array": _array_check,
}


def _check_array_shape(f: Field, value: Any, coerce: bool) -> np.ndarray:
    """An array field's type, dtype and shape (the finiteness is the caller's)."""
    where = f.name
    if coerce and isinstance(value, (list, tuple)):
        try:
            value = np.asarray(value, dtype=np.float64)
        except (ValueError, TypeError) as e:
            raise SchemaError("wrong_type", f"{where}: {e}"[:160]) from None
    if not isinstance(value, np.ndarray):
        raise SchemaError("wrong_type", f"{where} must be an array, got {type(value).__name__}")
    if coerce and value.dtype.kind in "iu":
        value = value.astype(np.float64)
    if value.dtype not in _FLOAT_DTYPES:
        raise SchemaError("wrong_dtype", f"{where} has dtype {value.dtype}, need float32 or float64")
    shape = f.shape
    assert shape is not None
    if value.shape != shape and (
        ANY not in shape
        or value.ndim != len(shape)
        or any((want == ANY and got < 1) or (want != ANY and got != want) for want, got in zip(shape, value.shape))
    ):
        shown = tuple("N" if s == ANY else s for s in shape)
        raise SchemaError("wrong_shape", f"{where} has shape {value.shape}, need {shown}")
    return value


@dataclass(frozen=True)
class _Compiled:
    """A schema's checks, built once: the field names allowed and one check per field."""

    schema: Schema
    known: frozenset[str]
    # (name, required, check, wire shape): the shape of a fixed-shape array field that is not a quaternion, which the
    # typed fast path (typed_decode) checks finite with the message's other such arrays; else None.
    fields: tuple[tuple[str, bool, FieldCheck, tuple[int, ...] | None], ...]


def _wire_shape(f: Field) -> tuple[int, ...] | None:
    if f.kind != "array" or f.unit_norm or f.shape is None or ANY in f.shape:
        return None
    return f.shape


_COMPILED: dict[str, _Compiled] = {
    name: _Compiled(s, frozenset(f.name for f in s.fields) | frozenset(_RESERVED),
                    tuple((f.name, f.required, _CHECKS[f.kind](f), _wire_shape(f)) for f in s.fields))
    for name, s in SCHEMAS.items()
}


# Float arrays' bytes read as Python floats without numpy (memoryview.cast), on a little-endian host only.
_CAST_FORMAT: dict[np.dtype, str] = {np.dtype("<f4"): "f", np.dtype("<f8"): "d"} if sys.byteorder == "little" else {}


def finite_together(arrays: list[tuple[str, np.ndarray, bytes]]) -> None:
    """Whether the small float arrays a message carried are all finite: one sum per dtype over all their bytes
    instead of one numpy call per array (a call costs more than the work). SchemaError names the first that is not."""
    by_format: dict[str, list[bytes]] = {}
    for _name, a, data in arrays:
        fmt = _CAST_FORMAT.get(a.dtype)
        if fmt is None:
            if not bool(np.isfinite(a).all()):
                raise SchemaError("non_finite", f"{_name} has NaN/inf")
            continue
        group = by_format.get(fmt)
        if group is None:
            by_format[fmt] = [data]
        else:
            group.append(data)
    for fmt, datas in by_format.items():
        if not math.isfinite(sum(memoryview(b"".join(datas)).cast(fmt))):
            for name, a, _data in arrays:  # a NaN, an inf, or a sum of huge float64 values that overflowed
                if not bool(np.isfinite(a).all()):
                    raise SchemaError("non_finite", f"{name} has NaN/inf")


def field_checks(schema_name: str) -> tuple[tuple[str, bool, FieldCheck, tuple[int, ...] | None], ...]:
    """A schema's compiled checks, one per field in order: (name, required, check(value, coerce), wire shape), the
    wire shape that of a fixed-shape array field (not a quaternion) `finite_together` may check, else None."""
    return _COMPILED[schema_name].fields


def _validate(schema_name: str, msg: Any, coerce: bool) -> dict[str, Any]:
    try:
        compiled = _COMPILED[schema_name]
    except (KeyError, TypeError):
        raise SchemaError("unknown_schema", f"no schema named {schema_name!r}") from None
    schema = compiled.schema
    if type(msg) is not dict and not isinstance(msg, Mapping):
        raise SchemaError("not_a_map", f"message is {type(msg).__name__}, not a map")
    got_name = msg.get("schema")
    if got_name != schema.name:
        raise SchemaError("wrong_schema", f"schema is {str(got_name)[:40]!r}, expected {schema.name!r}")
    v = msg.get("v")
    if type(v) is not int or v != schema.version:
        raise SchemaError("wrong_version", f"{schema.name} v={str(v)[:20]!r}, this build speaks v{schema.version}")
    out: dict[str, Any] = {"schema": schema.name, "v": schema.version}
    # Unknown fields are an error, not ignored: a typo in a producer would otherwise pass silently.
    if not compiled.known.issuperset(msg):
        extra = [k for k in msg if k not in compiled.known]
        raise SchemaError("unknown_field", f"{schema.name} has unknown fields {[str(k)[:30] for k in extra[:5]]}")
    for name, required, check, _wire_shape in compiled.fields:
        value = msg.get(name)
        if value is None:
            if required:
                raise SchemaError("missing_field", f"{schema.name} lacks {name!r}")
            continue
        out[name] = check(value, coerce)
    return out


def validate(schema_name: str, msg: Any) -> dict[str, Any]:
    """Check a received map against its schema; returns a normalised copy (floats as float, arrays as numpy)."""
    return _validate(schema_name, msg, coerce=False)


def make(schema_name: str, **fields: Any) -> dict[str, Any]:
    """Build a message: fills `schema` and `v`, turns number lists into float64 arrays, and validates."""
    if "schema" in fields or "v" in fields:
        raise SchemaError("reserved_field", "`schema` and `v` are filled by make()")
    msg = {"schema": schema_name, "v": get_schema(schema_name).version, **fields}
    return _validate(schema_name, msg, coerce=True)
