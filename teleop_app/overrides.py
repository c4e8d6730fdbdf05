"""The one config system: dataclasses, overridden from the command line as `key=value` (nested with dots)."""
from __future__ import annotations

import dataclasses
import json
import typing
from typing import Any, Sequence


def _coerce(text: str, annotation: Any, current: Any) -> Any:
    """Parse `text` into the type of the field (falls back to the type of its current value)."""
    kind = current if current is not None else None
    origin = typing.get_origin(annotation)
    if isinstance(kind, bool) or annotation is bool or annotation == "bool":
        low = text.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"expected a boolean, got {text!r}")
    if isinstance(kind, int) and not isinstance(kind, bool):
        return int(text)
    if isinstance(kind, float):
        return float(text)
    if isinstance(kind, str):
        return text
    if isinstance(kind, (list, tuple)) or origin in (list, tuple):
        value = json.loads(text)
        if not isinstance(value, list):
            raise ValueError(f"expected a JSON list, got {text!r}")
        return type(kind)(value) if kind is not None else value
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def apply_overrides(cfg: Any, overrides: Sequence[str]) -> Any:
    """Return a copy of dataclass `cfg` with `a.b=value` overrides applied; unknown keys raise ValueError.

    Every config the overrides changed runs its own checks (`__post_init__`) again, innermost first, so a value set
    from the command line is held to the same rules as one passed in code.
    """
    cfg = dataclasses.replace(cfg)
    touched: dict[tuple[str, ...], Any] = {}
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} is not key=value")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        target = cfg
        touched.setdefault((), cfg)
        for depth, name in enumerate(parts[:-1], start=1):
            if not dataclasses.is_dataclass(target) or not hasattr(target, name):
                raise ValueError(f"unknown config key {key!r}")
            path = tuple(parts[:depth])
            if path not in touched:  # copy each nested config once, so the caller's is never changed
                setattr(target, name, dataclasses.replace(getattr(target, name)))
                touched[path] = getattr(target, name)
            target = touched[path]
        name = parts[-1]
        fields = {f.name: f for f in dataclasses.fields(target)} if dataclasses.is_dataclass(target) else {}
        if name not in fields:
            raise ValueError(f"unknown config key {key!r}; known: {', '.join(sorted(fields))}")
        hints = typing.get_type_hints(type(target))
        setattr(target, name, _coerce(text, hints.get(name), getattr(target, name)))
    for path in sorted(touched, key=len, reverse=True):
        check = getattr(touched[path], "__post_init__", None)
        if check is not None:
            try:
                check()
            except (TypeError, ValueError) as exc:
                where = ".".join(path) or "the config"
                raise ValueError(f"{where}: {exc}") from None
    return cfg


def config_to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)
