"""The bus's one codec: msgpack with numpy arrays as tagged maps {"__nd__": 1, "dtype", "shape", "data"} of little-endian bytes.

msgspec reads and writes the msgpack (2-3× msgpack-python's speed on our ~1 KB messages); the bytes are the same as
msgpack-python's. A node's subscriptions decode and check in one step (`typed_decode`); `decode` is for the rest.
"""
from __future__ import annotations

import datetime
from typing import Any

import msgspec
import numpy as np

ND_TAG = "__nd__"
ND_VERSION = 1
# Largest message we send or accept; robot state is ~1 KB, so 4 MiB leaves room for point clouds without inviting abuse.
MAX_MESSAGE_BYTES = 4 * 1024 * 1024
MAX_NDIM = 8
MAX_CONTAINER_LEN = 100_000
MAX_DEPTH = 64  # containers nested deeper than this are refused (no message of ours nests beyond 4)

# Plain numeric dtypes only; object dtypes would mean pickle-like trust in the sender.
ALLOWED_DTYPES: frozenset[str] = frozenset(
    ["|b1", "|i1", "<i2", "<i4", "<i8", "|u1", "<u2", "<u4", "<u8", "<f2", "<f4", "<f8"]
)


_DTYPES: dict[str, np.dtype] = {s: np.dtype(s) for s in ALLOWED_DTYPES}


class CodecError(ValueError):
    """Raised on anything that cannot be encoded or decoded; `code` is a short category, `reason` the detail."""

    def __init__(self, code: str, reason: str) -> None:
        super().__init__(f"{code}: {reason}")
        self.code = code
        self.reason = reason


def _le_dtype(dt: np.dtype) -> np.dtype:
    return dt.newbyteorder("<") if dt.byteorder == ">" else dt


# dtype -> its wire name, for the allowed little-endian (or native, on a little-endian host) dtypes: one dict lookup
# per array instead of building and comparing dtype strings.
_WIRE_NAME: dict[np.dtype, str] = {dt: name for name, dt in _DTYPES.items()}

_PLAIN_ENCODER = msgspec.msgpack.Encoder()
# (wire dtype, shape) -> the encoded array map up to its data bytes: the map, its keys, dtype, shape and the bin
# header. An array is then written as that header and its bytes (msgspec.Raw), not built as a map and packed.
_HEADERS: dict[tuple[str, tuple[int, ...]], bytes] = {}
_MAX_HEADERS = 4096  # distinct (dtype, shape) pairs kept; more (a stream of ever-new shapes) are packed afresh


def _bin_header(n: int) -> bytes:
    if n < 1 << 8:
        return b"\xc4" + n.to_bytes(1, "big")
    if n < 1 << 16:
        return b"\xc5" + n.to_bytes(2, "big")
    return b"\xc6" + n.to_bytes(4, "big")


def _array_header(name: str, shape: tuple[int, ...], nbytes: int) -> bytes:
    head = _HEADERS.get((name, shape))
    if head is None:
        empty = _PLAIN_ENCODER.encode({ND_TAG: ND_VERSION, "dtype": name, "shape": list(shape), "data": b""})
        head = empty[:-2] + _bin_header(nbytes)  # an empty bin is b"\xc4\x00": replaced by this array's length
        if len(_HEADERS) < _MAX_HEADERS:
            _HEADERS[(name, shape)] = head
    return head


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        name = _WIRE_NAME.get(obj.dtype)
        if name is None:  # big-endian, or not allowed
            dt = _le_dtype(obj.dtype)
            if dt.str not in ALLOWED_DTYPES:
                raise CodecError("bad_dtype", f"cannot encode array of dtype {obj.dtype}")
            obj, name = obj.astype(dt), dt.str
        if obj.ndim > MAX_NDIM:
            raise CodecError("bad_array", f"array has {obj.ndim} dims > {MAX_NDIM}")
        # tobytes() is C order whatever the array's layout: no separate ascontiguousarray copy.
        return msgspec.Raw(_array_header(name, obj.shape, obj.nbytes) + obj.tobytes())
    if isinstance(obj, np.generic):
        if isinstance(obj, (np.bool_, np.integer, np.floating)):
            return obj.item()
        raise CodecError("bad_type", f"cannot encode numpy scalar {type(obj).__name__}")
    raise CodecError("bad_type", f"cannot encode {type(obj).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_pack_default)
# Types msgspec would write by itself but that are no message value of ours (a set, a date, a dataclass...): refused,
# as the reader would refuse or misread them.
_PLAIN_TYPES = (dict, list, tuple, str, bytes, int, float, bool, type(None), np.ndarray, np.generic)


def _check_encodable(obj: Any, depth: int = 0) -> None:
    if depth > MAX_DEPTH:
        raise CodecError("bad_type", f"nested deeper than {MAX_DEPTH}")
    t = type(obj)
    if t is dict:
        for k, v in obj.items():
            if type(k) is not str and not isinstance(k, (str, bytes, int)):
                raise CodecError("bad_type", f"cannot encode a map key of type {type(k).__name__}")
            if type(v) not in _SCALARS:
                _check_encodable(v, depth + 1)
    elif t is list or t is tuple:
        for v in obj:
            if type(v) not in _SCALARS:
                _check_encodable(v, depth + 1)
    elif not isinstance(obj, _PLAIN_TYPES) or isinstance(obj, (datetime.date, datetime.time)):
        raise CodecError("bad_type", f"cannot encode {t.__name__}")
    elif isinstance(obj, dict | list | tuple):  # a subclass: checked as its base
        _check_encodable(dict(obj) if isinstance(obj, dict) else list(obj), depth)


_SCALARS = frozenset({str, int, float, bool, type(None), bytes, np.ndarray})


def encode(obj: Any, checked: bool = False) -> bytes:
    """msgpack bytes of obj (dicts with str keys, lists, scalars, str, bytes, numpy arrays and scalars).

    checked=True skips the type walk for a message `schemas.validate`/`make` returned (plain values and arrays only,
    as the publisher sends them); anything else is walked first so that no other Python type goes out."""
    if not checked:
        _check_encodable(obj)
    try:
        out = _ENCODER.encode(obj)
    except CodecError:
        raise
    except (TypeError, ValueError, OverflowError, RecursionError) as e:
        raise CodecError("bad_type", str(e)[:200]) from e
    if len(out) > MAX_MESSAGE_BYTES:
        raise CodecError("too_large", f"message is {len(out)} bytes > {MAX_MESSAGE_BYTES}")
    return out


_ND_KEYS = frozenset({ND_TAG, "dtype", "shape", "data"})


def array_from_map(d: dict[str, Any]) -> np.ndarray:
    """The array a tagged map {"__nd__": 1, "dtype", "shape", "data"} carries; CodecError if it is malformed."""
    if d.keys() != _ND_KEYS or d[ND_TAG] != ND_VERSION:
        raise CodecError("bad_array", f"malformed array map with keys {sorted(map(str, d))[:6]}")
    dtype, shape, data = d["dtype"], d["shape"], d["data"]
    dt = _DTYPES.get(dtype) if type(dtype) is str else None
    if dt is None:
        raise CodecError("bad_dtype", f"array dtype {str(dtype)[:20]!r} not allowed")
    if type(shape) is not list or len(shape) > MAX_NDIM:
        raise CodecError("bad_array", f"array shape {str(shape)[:40]} invalid")
    n = dt.itemsize
    for s in shape:
        if type(s) is not int or s < 0:
            raise CodecError("bad_array", f"array shape {str(shape)[:40]} invalid")
        n *= s
    if type(data) is not bytes or n != len(data):
        raise CodecError("bad_array", f"array data is not {n} bytes of shape {str(shape)[:40]} x {dtype}")
    # A bytearray copy: receivers get ordinary writable arrays, not read-only views of the network buffer.
    return np.ndarray(shape, dt, bytearray(data))


def reject_extension(code: int, data: memoryview) -> Any:
    """msgspec's ext_hook for every decoder of the bus: no msgpack extension type is a message value."""
    raise CodecError("bad_type", f"msgpack extension type {code} not allowed")


_DECODER = msgspec.msgpack.Decoder(ext_hook=reject_extension)


def _decode_msgpack(payload: bytes | bytearray | memoryview) -> Any:
    """The payload's msgpack, arrays still their tagged maps; CodecError (never anything else) if it is not one value."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise CodecError("bad_type", f"payload is {type(payload).__name__}, not bytes")
    if len(payload) > MAX_MESSAGE_BYTES:
        raise CodecError("too_large", f"payload is {len(payload)} bytes > {MAX_MESSAGE_BYTES}")
    if len(payload) == 0:
        raise CodecError("malformed", "empty payload")
    try:
        return _DECODER.decode(payload)
    except CodecError:
        raise
    except msgspec.DecodeError as e:
        raise CodecError("malformed", str(e)[:200]) from e
    except Exception as e:  # noqa: BLE001 - the contract is "never crash on garbage" (RecursionError, MemoryError...)
        raise CodecError("malformed", f"{type(e).__name__}: {e}"[:200]) from e


def _restore(obj: Any, depth: int) -> Any:
    """Arrays for their maps, everywhere, with the limits msgpack's reader would enforce."""
    if depth > MAX_DEPTH:
        raise CodecError("malformed", f"nested deeper than {MAX_DEPTH}")
    t = type(obj)
    if t is dict:
        if len(obj) > MAX_CONTAINER_LEN:
            raise CodecError("malformed", f"map of {len(obj)} entries > {MAX_CONTAINER_LEN}")
        if ND_TAG in obj:
            return array_from_map(obj)
        for k, v in obj.items():
            if type(k) is not str and type(k) is not bytes:
                raise CodecError("malformed", f"map key of type {type(k).__name__} (keys must be str)")
            tv = type(v)
            if tv is dict or tv is list or tv is datetime.datetime:
                obj[k] = _restore(v, depth + 1)
        return obj
    if t is list:
        if len(obj) > MAX_CONTAINER_LEN:
            raise CodecError("malformed", f"list of {len(obj)} items > {MAX_CONTAINER_LEN}")
        for i, v in enumerate(obj):
            tv = type(v)
            if tv is dict or tv is list or tv is datetime.datetime:
                obj[i] = _restore(v, depth + 1)
        return obj
    if t is datetime.datetime:  # msgspec reads the msgpack timestamp extension itself
        raise CodecError("bad_type", "msgpack extension type -1 (timestamp) not allowed")
    return obj


def decode(payload: bytes | bytearray | memoryview) -> Any:
    """Inverse of encode; raises CodecError (never anything else) on any malformed input."""
    return _restore(_decode_msgpack(payload), 0)
