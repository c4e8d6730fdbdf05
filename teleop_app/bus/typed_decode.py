"""Received payloads checked in C: each schema compiled to a msgspec Struct that accepts only messages `validate`
accepts, free-form maps included; Python then does what C cannot (arrays, quaternion norms).

A payload the fast path refuses goes through the plain one (`codec.decode` + `schemas.validate`) for its exact error,
so the errors, their codes and what passes are the plain path's (a test holds the two together on garbled payloads).
"""
from __future__ import annotations

import sys
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from .codec import MAX_CONTAINER_LEN, MAX_MESSAGE_BYTES, MAX_NDIM, ND_TAG, CodecError, decode, reject_extension
from .schemas import (
    ARRAY_DTYPES,
    MAX_BOUNDED_KEY_LEN,
    MAX_MAP_DEPTH,
    SCHEMAS,
    SMALL_ARRAY,
    Field,
    SchemaError,
    field_checks,
    finite_together,
    validate,
)

_DBL_MAX = sys.float_info.max  # a bound NaN and ±inf fail, as the plain path refuses them
_WIRE_FLOATS: dict[str, np.dtype] = {dt.str: dt for dt in ARRAY_DTYPES}  # the schemas' float array dtypes by wire name


class _Array(msgspec.Struct, forbid_unknown_fields=True, rename={"nd": ND_TAG}):
    """An array's wire map; its dtype, size and the field's shape are checked in Python."""

    nd: Literal[1]
    dtype: str
    shape: Annotated[list[Annotated[int, msgspec.Meta(ge=0)]], msgspec.Meta(max_length=MAX_NDIM)]
    data: bytes


_FiniteFloat = Annotated[float, msgspec.Meta(ge=-_DBL_MAX, le=_DBL_MAX)]
_Scalar = str | int | bool | None | _FiniteFloat


def _plain_value(levels: int) -> Any:
    """A free-form map's values as `schemas._check_plain` takes them (str keys, finite floats, no bytes), nested up to
    `levels` containers deep; deeper ones, and arrays inside maps, are left to the plain path."""
    t: Any = _Scalar
    for _ in range(levels):
        t = str | int | bool | None | _FiniteFloat | _bounded(list[t]) | _bounded(dict[str, t])
    return t


def _bounded(container: Any) -> Any:
    return Annotated[container, msgspec.Meta(max_length=MAX_CONTAINER_LEN)]  # what codec.decode refuses beyond


# A map field is depth 0 and the plain check refuses containers past MAX_MAP_DEPTH: one level short of it is a subset.
_PLAIN_MAP = _bounded(dict[str, _plain_value(MAX_MAP_DEPTH - 2)])


def _map_type(f: Field) -> Any:
    if not f.numeric_values and f.max_items is None:
        return _PLAIN_MAP
    key: Any = str if f.max_items is None else Annotated[str, msgspec.Meta(max_length=MAX_BOUNDED_KEY_LEN)]
    value: Any = (int | _FiniteFloat) if f.numeric_values else _plain_value(MAX_MAP_DEPTH - 2)
    if f.max_items is None:
        return _bounded(dict[key, value])
    return Annotated[dict[key, value], msgspec.Meta(max_length=f.max_items)]


def _field_type(f: Field) -> Any:
    if f.kind == "float":
        t: Any = Annotated[float, msgspec.Meta(ge=-_DBL_MAX if f.min is None else f.min,
                                               le=_DBL_MAX if f.max is None else f.max)]
    elif f.kind == "int":
        t = int if f.min is None and f.max is None else Annotated[int, msgspec.Meta(ge=f.min, le=f.max)]
    elif f.kind == "bool":
        t = bool
    elif f.kind == "str":
        t = str if f.choices is None else Literal[f.choices]  # type: ignore[valid-type]
    elif f.kind == "array":
        t = _Array
    else:
        t = _map_type(f)
    return t


def _struct(schema_name: str) -> type[msgspec.Struct]:
    s = SCHEMAS[schema_name]
    fields: list[Any] = [("schema", Literal[s.name]), ("v", Literal[s.version])]  # type: ignore[valid-type]
    for f in s.fields:
        t = _field_type(f)
        fields.append((f.name, t) if f.required else (f.name, t | None, None))  # type: ignore[operator]
    # Required fields first (a Struct needs them before those with defaults); the order of the wire is free.
    fields.sort(key=lambda x: len(x) == 3)
    return msgspec.defstruct(f"Wire_{schema_name}", fields, forbid_unknown_fields=True)


def _post(f: Field, check: Any, wire_shape: tuple[int, ...] | None) -> tuple[str, bool, Any, tuple[int, ...] | None]:
    """What Python still does with a field the Struct took: arrays built and checked; maps and scalars nothing."""
    if f.kind == "array":
        return f.name, True, check, wire_shape
    return f.name, False, None, None


# schema -> (the decoder of its Struct, its fields as (name, is_array, check, wire shape) in the schema's order)
_DECODERS: dict[str, tuple[msgspec.msgpack.Decoder, tuple[tuple[str, bool, Any, tuple[int, ...] | None], ...]]] = {
    name: (msgspec.msgpack.Decoder(_struct(name), ext_hook=reject_extension),
           tuple(_post(s.field(fname), check, wire_shape)  # type: ignore[arg-type]
                 for fname, _req, check, wire_shape in field_checks(name)))
    for name, s in SCHEMAS.items()
}


def _accept(schema_name: str, wire: Any, fields: tuple[tuple[str, bool, Any, tuple[int, ...] | None], ...]
            ) -> dict[str, Any]:
    out: dict[str, Any] = {"schema": schema_name, "v": wire.v}
    wired: list[tuple[str, np.ndarray, bytes]] = []  # small fixed-shape float arrays: checked finite together
    for name, is_array, check, wire_shape in fields:
        value = getattr(wire, name)
        if value is None:
            continue
        if not is_array:
            out[name] = value if check is None else check(value, False)
            continue
        dt = _WIRE_FLOATS.get(value.dtype)
        if dt is None:
            raise SchemaError("wrong_dtype", name)
        n = dt.itemsize
        for d in value.shape:
            n *= d
        data = value.data
        if n != len(data):
            raise CodecError("bad_array", name)
        # A bytearray copy: receivers get ordinary writable arrays, not read-only views of the network buffer.
        a = np.ndarray(value.shape, dt, bytearray(data))
        if wire_shape is not None and a.shape == wire_shape and a.size <= SMALL_ARRAY:
            wired.append((name, a, data))
            out[name] = a
        else:
            out[name] = check(a, False)
    if wired:
        finite_together(wired)
    return out


def decode_validated(schema_name: str, payload: bytes) -> dict[str, Any]:
    """`schemas.validate(schema_name, codec.decode(payload))`, its result and its errors, at a fraction of the cost.

    Raises CodecError or SchemaError exactly as that would."""
    entry = _DECODERS.get(schema_name)
    if entry is not None and type(payload) is bytes and 0 < len(payload) <= MAX_MESSAGE_BYTES:
        decoder, fields = entry
        try:
            return _accept(schema_name, decoder.decode(payload), fields)
        except Exception:  # noqa: BLE001 - not a message the fast path takes (bad UTF-8 too): the plain path says why
            pass
    return validate(schema_name, decode(payload))
