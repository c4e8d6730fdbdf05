"""Valid example messages for every schema, built from the field specs: fixtures for tests, benches and fake nodes."""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from .schemas import ANY, SCHEMAS, Field, make

_STR_EXAMPLES = {
    "source": "synthetic", "object_name": "cube", "command_source": "controller", "mode": "default",
    "input_source": "synthetic", "trial_id": "t0001", "participant": "p01", "condition": "teleop+dexgen",
    "task": "reorient_cube", "event": "start", "node": "robot", "status": "ok",
}
_FLOAT_EXAMPLES = {"confidence": 0.9}  # fields whose valid range is narrower than the schema's `min`


def _value(f: Field, rng: np.random.Generator, dtype: type, t_len: int) -> Any:
    if f.kind == "float":
        if f.name in _FLOAT_EXAMPLES:
            return _FLOAT_EXAMPLES[f.name]
        x = float(abs(rng.normal())) if f.min is not None else float(rng.normal())
        return x if f.max is None else min(x, f.max)
    if f.kind == "int":
        lo = 0 if f.min is None else int(f.min)
        return int(rng.integers(lo, 1000 if f.max is None else int(f.max) + 1))
    if f.kind == "bool":
        return bool(rng.integers(0, 2))
    if f.kind == "str":
        v = _STR_EXAMPLES.get(f.name, f.name)
        return v if f.choices is None or v in f.choices else f.choices[0]
    if f.kind == "map":
        if f.numeric_values:
            return {"glove_rx_ns": 123456789, "command_ns": 123456790}
        return {"thumb": 0.5, "index": [0.1, 0.2], "ok": True}
    assert f.shape is not None
    shape = tuple(t_len if s == ANY else s for s in f.shape)
    a = rng.normal(size=shape).astype(dtype)
    if f.name.endswith("quat"):
        a = (a / np.linalg.norm(a)).astype(dtype)
    return a


def example(
    schema_name: str,
    *,
    seed: int = 0,
    dtype: type = np.float32,
    optional: bool = True,
    t_len: int = 2,
    **overrides: Any,
) -> dict[str, Any]:
    """A valid `schema_name` message with random contents; `optional=False` leaves optional fields out."""
    rng = np.random.default_rng(seed)
    fields: dict[str, Any] = {}
    for f in SCHEMAS[schema_name].fields:
        if f.required or optional:
            fields[f.name] = _value(f, rng, dtype, t_len)
    if "t_s" in fields:
        fields["t_s"] = time.time()
    fields.update(overrides)
    return make(schema_name, **fields)
