"""`--set key=value` overrides: nested keys, types, and a config's own checks on the values set."""
from dataclasses import dataclass, field

import pytest

from teleop_app.overrides import apply_overrides


@dataclass
class Inner:
    fraction: float = 0.5
    names: tuple[str, ...] = ("a",)

    def __post_init__(self) -> None:
        if not 0.0 < self.fraction <= 1.0:
            raise ValueError(f"fraction must be in (0, 1], got {self.fraction}")


@dataclass
class Outer:
    inner: Inner = field(default_factory=Inner)
    count: int = 1
    on: bool = False

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"count must be >= 1, got {self.count}")


def test_nested_keys_and_types_and_the_callers_config_is_left_alone():
    base = Outer()
    cfg = apply_overrides(base, ["inner.fraction=0.25", 'inner.names=["x","y"]', "count=3", "on=yes"])
    assert (cfg.inner.fraction, cfg.inner.names, cfg.count, cfg.on) == (0.25, ("x", "y"), 3, True)
    assert (base.inner.fraction, base.count, base.on) == (0.5, 1, False)


@pytest.mark.parametrize("bad, where", [(["inner.fraction=2"], "inner: fraction"), (["count=0"], "the config: count"),
                                        (["inner.fraction=0.2", "inner.fraction=0"], "inner: fraction")])
def test_a_value_the_config_refuses_is_refused_when_set_from_the_command_line(bad, where):
    with pytest.raises(ValueError, match=where):
        apply_overrides(Outer(), bad)


def test_unknown_keys_and_malformed_items_are_refused():
    for bad in (["nosuch=1"], ["inner.nosuch=1"], ["count"], ["on=maybe"]):
        with pytest.raises(ValueError):
            apply_overrides(Outer(), bad)
