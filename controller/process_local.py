"""State a worker process keeps between its jobs (a loaded policy, built worlds, a Ray task wrapper): one holder.

A pool worker (multiprocessing or Ray) is set up once and then runs many jobs; what it builds for them lives in a
module-level `ProcessLocal`, never in a bare global or a class attribute, so every such state reads, rebuilds and
fails the same way."""
from __future__ import annotations

from typing import Callable, Generic, TypeVar

T = TypeVar("T")
_UNSET = object()


class ProcessLocal(Generic[T]):
    """One value per process, keyed: `get(key, build)` builds it on first use and again whenever the key changes
    (a Ray worker reused for a run with another config); `set` / `value` / `clear` for state an initializer makes.

    Args:
        what: what the value is, for the error when it is read before it was set ("the eval noisy worker")."""

    def __init__(self, what: str) -> None:
        self.what = what
        self._key: object = _UNSET
        self._value: T | None = None

    def get(self, key: object, build: Callable[[], T]) -> T:
        """The value built for `key` in this process; `build()` runs when there is none or it was built for another
        key (compared with ==)."""
        if self._key is _UNSET or self._key != key:
            self._value = build()
            self._key = key
        return self._value  # type: ignore[return-value]

    def set(self, value: T, key: object = None) -> T:
        self._value, self._key = value, key
        return value

    @property
    def is_set(self) -> bool:
        return self._key is not _UNSET

    @property
    def value(self) -> T:
        """The value set in this process; RuntimeError naming it when there is none (its initializer did not run)."""
        if self._key is _UNSET:
            raise RuntimeError(f"{self.what}: not set up in this process (run its init_worker first)")
        return self._value  # type: ignore[return-value]

    def clear(self) -> None:
        self._key, self._value = _UNSET, None
