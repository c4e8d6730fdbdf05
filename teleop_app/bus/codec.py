"""The bus's one codec: msgpack with numpy arrays as tagged maps {"__nd__": 1, "dtype", "shape", "data"} of little-endian bytes."""
from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

ND_TAG = "__nd__"
ND_VERSION = 1
# Largest message we send or accept; robot state is ~1 KB, so 4 MiB leaves room for point clouds without inviting abuse.
MAX_MESSAGE_BYTES = 4 * 1024 * 1024
MAX_NDIM = 8
MAX_CONTAINER_LEN = 100_000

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
        return {ND_TAG: ND_VERSION, "dtype": name, "shape": list(obj.shape), "data": obj.tobytes()}
    if isinstance(obj, np.generic):
        if isinstance(obj, (np.bool_, np.integer, np.floating)):
            return obj.item()
        raise CodecError("bad_type", f"cannot encode numpy scalar {type(obj).__name__}")
    if isinstance(obj, tuple):
        return list(obj)
    raise CodecError("bad_type", f"cannot encode {type(obj).__name__}")


def _array_hook(d: dict[str, Any]) -> Any:
    if ND_TAG not in d:
        return d
    if len(d) != 4 or d[ND_TAG] != ND_VERSION or "dtype" not in d or "shape" not in d or "data" not in d:
        raise CodecError("bad_array", f"malformed array map with keys {sorted(map(str, d))[:6]}")
    dtype, shape, data = d["dtype"], d["shape"], d["data"]
    dt = _DTYPES.get(dtype) if type(dtype) is str else None
    if dt is None:
        raise CodecError("bad_dtype", f"array dtype {str(dtype)[:20]!r} not allowed")
    if type(shape) is not list or len(shape) > MAX_NDIM:
        raise CodecError("bad_array", f"array shape {str(shape)[:40]} invalid")
    n = 1
    for s in shape:
        if type(s) is not int or s < 0:
            raise CodecError("bad_array", f"array shape {str(shape)[:40]} invalid")
        n *= s
    if type(data) is not bytes:
        raise CodecError("bad_array", "array data is not bytes")
    if n * dt.itemsize != len(data):
        raise CodecError("bad_array", f"array data is {len(data)} bytes, shape {shape} x {dtype} does not fit")
    # bytearray copy: receivers get ordinary writable arrays, not read-only views of the network buffer.
    a = np.frombuffer(bytearray(data), dtype=dt)
    return a if len(shape) == 1 else a.reshape(shape)


def encode(obj: Any) -> bytes:
    """msgpack bytes of obj (dicts with str keys, lists, scalars, str, bytes, numpy arrays and scalars)."""
    try:
        out = msgpack.packb(obj, default=_pack_default, use_bin_type=True, strict_types=False)
    except CodecError:
        raise
    except (TypeError, ValueError, OverflowError) as e:
        raise CodecError("bad_type", str(e)) from e
    if len(out) > MAX_MESSAGE_BYTES:
        raise CodecError("too_large", f"message is {len(out)} bytes > {MAX_MESSAGE_BYTES}")
    return out


def _reject_ext(code: int, data: bytes) -> Any:
    raise CodecError("bad_type", f"msgpack extension type {code} not allowed")


def decode(payload: bytes | bytearray | memoryview) -> Any:
    """Inverse of encode; raises CodecError (never anything else) on any malformed input."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise CodecError("bad_type", f"payload is {type(payload).__name__}, not bytes")
    if len(payload) > MAX_MESSAGE_BYTES:
        raise CodecError("too_large", f"payload is {len(payload)} bytes > {MAX_MESSAGE_BYTES}")
    if len(payload) == 0:
        raise CodecError("malformed", "empty payload")
    try:
        return msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,  # map keys must be str (or bytes): no int/None keys
            object_hook=_array_hook,
            ext_hook=_reject_ext,
            timestamp=0,
            max_str_len=MAX_MESSAGE_BYTES,
            max_bin_len=MAX_MESSAGE_BYTES,
            max_array_len=MAX_CONTAINER_LEN,
            max_map_len=MAX_CONTAINER_LEN,
            max_ext_len=0,
        )
    except CodecError:
        raise
    except msgpack.ExtraData as e:
        raise CodecError("malformed", "trailing bytes after message") from e
    except (ValueError, TypeError, KeyError, OverflowError, RecursionError, MemoryError, msgpack.UnpackException) as e:
        raise CodecError("malformed", f"{type(e).__name__}: {e}"[:200]) from e
    except Exception as e:  # noqa: BLE001 - the contract is "never crash on garbage"
        raise CodecError("malformed", f"{type(e).__name__}: {e}"[:200]) from e
