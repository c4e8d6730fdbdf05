"""The one interface every glove adapter implements, so synthetic, replay, camera and live sources are interchangeable."""
from __future__ import annotations

from typing import Any

from teleop_app.glove.frame import GloveFrame


class GloveSource:
    """A source of glove frames, polled by its consumer's loop; adapters subclass it and override what they have.

    `now_s` is the consumer's clock (any monotonic clock, seconds; the source anchors its own timeline to it on
    the first call). `next_frame` returns the newest frame that became available by `now_s` and was not
    returned before, or None when there is none (not due yet, dropped, stale, finished). A slow consumer
    therefore sees the latest frame, with gaps in `seq`, never a backlog.

    What the input node calls, each with the default a live-like source keeps:
        next_frame(now_s), close()  every source
        frames_due(now_s)           every frame due by now (a replay: two recorded frames may fall between polls)
        finished                    a non-looping source has nothing more (False)
        error                       why it delivers nothing now, "" when it can (a camera that stopped)
        describe()                  one line on what plays, for the heartbeat and the log
        recording                   the Recording it plays (header, issues), or None
        position_s(now_s)           where in a recording it is (the console's Seek slider), or None
        follow_transport(extra, s)  the console's replay controls (play, speed, loop, seek); None if it has none
        seek(position_s, now_s)     play from there (a recording; the node restarts a scene recording with it)
        played_rate_hz()            frames per second as played (the node polls at a multiple of it)
        shows_view                  it sends the console a picture (camera/view)
    """

    finished: bool = False
    error: str = ""
    recording: Any = None  # teleop_app.recording.Recording
    shows_view: bool = False

    def next_frame(self, now_s: float) -> GloveFrame | None:
        raise NotImplementedError

    def frames_due(self, now_s: float) -> list[GloveFrame]:
        frame = self.next_frame(now_s)
        return [] if frame is None else [frame]

    def describe(self) -> str:
        return type(self).__name__

    def position_s(self, now_s: float | None = None) -> float | None:
        return None

    def follow_transport(self, extra: dict[str, Any], now_s: float) -> str | None:
        """Apply the console's transport settings (app_config extra.replay_*); the state now ("playing", "paused"),
        or None for a source that has no transport."""
        return None

    def seek(self, position_s: float, now_s: float | None = None) -> None:
        raise ValueError(f"{self.describe()} cannot seek")

    def played_rate_hz(self) -> float | None:
        """Frames per second as played, None when the consumer's configured rate applies."""
        return None

    def close(self) -> None:
        return None
