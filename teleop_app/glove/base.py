"""The one interface every glove adapter implements, so synthetic, replay and live sources are interchangeable."""
from __future__ import annotations

from typing import Protocol, runtime_checkable

from teleop_app.glove.frame import GloveFrame


@runtime_checkable
class GloveSource(Protocol):
    """A source of glove frames, polled by its consumer's loop.

    `now_s` is the consumer's clock (any monotonic clock, seconds; the source anchors its own timeline to it on
    the first call). `next_frame` returns the newest frame that became available by `now_s` and was not
    returned before, or None when there is none (not due yet, dropped, stale, finished). A slow consumer
    therefore sees the latest frame, with gaps in `seq`, never a backlog.
    """

    def next_frame(self, now_s: float) -> GloveFrame | None: ...

    def close(self) -> None: ...
