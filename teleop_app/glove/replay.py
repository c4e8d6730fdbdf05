"""The replay glove source: plays recorded frames on their own timestamps at any speed, with pause, seek and loop."""
from __future__ import annotations

import bisect
import dataclasses
import logging
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from teleop_app.bus import keys, validate
from teleop_app.glove.base import GloveSource
from teleop_app.glove.frame import SCHEMA, GloveFrame
from teleop_app.recording import Recording, read_recording, resolve_recording_path

log = logging.getLogger(__name__)
# A frame due within a nanosecond counts as due: recorded stamps carry float rounding.
_DUE_EPS_S = 1e-9


@dataclasses.dataclass
class ReplayConfig:
    speed: float = 1.0  # playback rate: 2.0 plays twice as fast
    loop: bool = False
    clock: str = "source"  # "source": time frames by their t_s; "recv": by the recorder's receive times
    restamp: bool = True  # stamp frames with the consumer's clock and keep seq increasing across loops/seeks
    source: str | None = None  # `source` of emitted frames; default "replay:<recorded source>"


def load_glove_recording(path: str | Path, root: str | Path | None = None, *,
                         resync: bool = True) -> tuple[list[GloveFrame], list[float], Recording]:
    """Glove frames and their receive times from a recording inside `root`.

    Damage is logged with its byte offset and never raised: with `resync` (default) every intact record before
    and after a corrupt stretch is kept; records that decode but are not valid glove frames are skipped.
    """
    rec = read_recording(resolve_recording_path(path, root), resync=resync)
    for issue in rec.issues:
        log.warning("recording %s is damaged: %s; replaying the %d intact records", rec.path, issue, len(rec.records))
    frames, recv = [], []
    bad = 0
    for r in rec.messages(keys.GLOVE_FRAME):
        try:
            # The bus schema first: a frame that would be refused on the bus is refused here, with its offset.
            frames.append(GloveFrame.from_message(validate(SCHEMA, r.message)))
            recv.append(r.recv_s)
        except ValueError as exc:
            bad += 1
            if bad == 1:
                log.warning("skipping malformed glove frame at byte %d of %s: %s", r.offset, rec.path, exc)
    if bad:
        log.warning("skipped %d malformed glove frames in %s", bad, rec.path)
    return frames, recv, rec


class ReplaySource(GloveSource):
    """A GloveSource over recorded frames; the playback position advances with the consumer's clock × speed."""

    def __init__(self, frames: Sequence[GloveFrame], config: ReplayConfig | None = None,
                 times_s: Sequence[float] | None = None) -> None:
        self.config = cfg = config or ReplayConfig()
        if cfg.speed <= 0:
            raise ValueError("replay speed must be positive (use pause() to stop)")
        if cfg.clock not in ("source", "recv"):
            raise ValueError(f"replay clock must be 'source' or 'recv', got {cfg.clock!r}")
        if not frames:
            raise ValueError("nothing to replay: no glove frames")
        times = np.asarray([f.t_s for f in frames] if times_s is None else times_s, dtype=np.float64)
        order = np.argsort(times, kind="stable")  # a recording of a jittery source may hold a few reordered frames
        self._frames = [frames[i] for i in order]
        self._rel = list(times[order] - times[order[0]])
        self.duration_s = self._rel[-1]
        dt = float(np.median(np.diff(self._rel))) if len(self._rel) > 1 else 0.0
        self.frame_period_s = dt  # median spacing of the frames (recorded time)
        self._period = self.duration_s + dt  # a loop restarts one frame period after the last frame, not on it
        seqs = [f.seq for f in self._frames]
        self._seq0, self._seq_span = min(seqs), max(seqs) - min(seqs) + 1
        self._speed = cfg.speed
        self._paused = False
        self._anchor_now: float | None = None
        self._anchor_pos = 0.0  # unwrapped playback position (s) at _anchor_now
        self._last_now: float | None = None
        self._last_key = (0, -1)  # (loop index, frame index) of the last emitted frame
        self._last_index = -1
        self._epoch = 0  # bumps whenever playback jumps back, so restamped seq never repeats
        self._closed = False
        self.recording: Recording | None = None  # set by from_file: header, issues
        self.name = "frames"  # what plays, for describe(): the recording's path once from_file made it
        self._console_seek_seq: int | None = None  # the console's last seek counter seen (follow_transport)

    @property
    def rate_hz(self) -> float:
        """Nominal frame rate of the recording (from the median frame spacing); 0 for a single frame."""
        return 1.0 / self.frame_period_s if self.frame_period_s > 0 else 0.0

    def played_rate_hz(self) -> float:
        """Frames per second as played: the recorded rate (60 for a single frame) times the speed."""
        return (self.rate_hz or 60.0) * self.speed

    def describe(self) -> str:
        return f"replay of {self.name} (speed {self.speed:g}{', loop' if self.config.loop else ''})"

    def follow_transport(self, extra: dict[str, Any], now_s: float) -> str:
        """The console's replay controls (extra.replay_playing / _speed / _loop / _seek_seq + _seek_s); a bad value
        is ignored. The first seek counter seen is only the baseline: an old seek does not apply to a new file."""
        playing = extra.get("replay_playing")
        if isinstance(playing, bool) and playing == self.paused:
            (self.resume if playing else self.pause)(now_s)
        speed = extra.get("replay_speed")
        if isinstance(speed, (int, float)) and not isinstance(speed, bool) and speed > 0 and speed != self.speed:
            self.set_speed(float(speed), now_s)
        loop = extra.get("replay_loop")
        if isinstance(loop, bool) and loop != self.config.loop:
            # Re-anchor at the current position, since a looping position counts loops and a single pass does not.
            pos = self.position_s(now_s)
            self.config.loop = loop
            self.seek(pos, now_s)
        seek_seq = extra.get("replay_seek_seq")
        if isinstance(seek_seq, int) and not isinstance(seek_seq, bool):
            if self._console_seek_seq is not None and seek_seq != self._console_seek_seq:
                target = extra.get("replay_seek_s")
                if isinstance(target, (int, float)) and not isinstance(target, bool):
                    self.seek(float(target), now_s)
                    log.info("input: replay seek to %.2f s", float(target))
            self._console_seek_seq = seek_seq
        return "paused" if self.paused else "playing"

    @classmethod
    def from_file(cls, path: str | Path, root: str | Path | None = None, config: ReplayConfig | None = None) -> ReplaySource:
        """Replay the glove frames of a recording inside `root` (damage is logged, the intact part plays)."""
        frames, recv, rec = load_glove_recording(path, root)
        cfg = config or ReplayConfig()
        src = cls(frames, cfg, times_s=recv if cfg.clock == "recv" else None)
        src.recording = rec
        src.name = str(path)
        return src

    # -- the timeline -------------------------------------------------------------------------------------

    def _position(self, now_s: float | None) -> float:
        if self._anchor_now is None or now_s is None or self._paused:
            return self._anchor_pos
        return self._anchor_pos + (now_s - self._anchor_now) * self._speed

    def _rebase(self, now_s: float | None) -> float | None:
        now = now_s if now_s is not None else self._last_now
        self._anchor_pos = self._position(now)
        if self._anchor_now is not None and now is not None:
            self._anchor_now = now
        return now

    def position_s(self, now_s: float | None = None) -> float:
        """Playback position in the recording (s from its first frame), wrapped into one loop."""
        p = self._position(now_s if now_s is not None else self._last_now)
        return p % self._period if self.config.loop and self._period > 0 else min(p, self.duration_s)

    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def speed(self) -> float:
        return self._speed

    @property
    def finished(self) -> bool:
        return not self.config.loop and self._last_index == len(self._frames) - 1

    def pause(self, now_s: float | None = None) -> None:
        """Freeze the position (controls default to the time of the latest `next_frame` call)."""
        self._rebase(now_s)
        self._paused = True

    def resume(self, now_s: float | None = None) -> None:
        self._rebase(now_s)
        self._paused = False

    def set_speed(self, speed: float, now_s: float | None = None) -> None:
        if speed <= 0:
            raise ValueError("replay speed must be positive (use pause() to stop)")
        self._rebase(now_s)
        self._speed = speed

    def seek(self, position_s: float, now_s: float | None = None) -> None:
        """Jump to `position_s` in the recording; the frame at or before it is emitted on the next call, even paused."""
        self._rebase(now_s)
        pos = min(max(position_s, 0.0), self.duration_s)
        loop_index = int(self._anchor_pos // self._period) if self.config.loop and self._period > 0 else 0
        self._anchor_pos = loop_index * self._period + pos
        i = bisect.bisect_right(self._rel, pos + _DUE_EPS_S) - 1
        if i <= self._last_index:
            self._epoch += 1  # frames already emitted come again
        self._last_key = (loop_index, i - 1)
        self._last_index = i - 1

    # -- the GloveSource interface ------------------------------------------------------------------------

    def _advance(self, now_s: float) -> tuple[int, int, float]:
        """Anchor on the first call; (loop index, index of the newest due frame, unwrapped position) at now_s."""
        if self._anchor_now is None:
            self._anchor_now = now_s
        self._last_now = now_s
        p_abs = p = self._position(now_s)
        loop_index = 0
        if self.config.loop and self._period > 0:
            loop_index = int(p // self._period)
            p -= loop_index * self._period
        return loop_index, bisect.bisect_right(self._rel, p + _DUE_EPS_S) - 1, p_abs

    def _emit(self, loop_index: int, i: int, now_s: float, p_abs: float) -> GloveFrame:
        """Frame i of loop `loop_index`, restamped as captured (p_abs - its position) / speed before now_s."""
        if i <= self._last_index:
            self._epoch += 1  # a loop wrap: frames come again
        self._last_key, self._last_index = (loop_index, i), i
        frame = self._frames[i]
        if not self.config.restamp:
            return frame
        due_pos = loop_index * self._period + self._rel[i] if self.config.loop else self._rel[i]
        late_s = 0.0 if self._paused else max(0.0, p_abs - due_pos) / self._speed
        return dataclasses.replace(
            frame,
            t_s=now_s - late_s,
            seq=self._epoch * self._seq_span + frame.seq - self._seq0,
            source=self.config.source or f"replay:{frame.source}",
        )

    def next_frame(self, now_s: float) -> GloveFrame | None:
        if self._closed:
            return None
        loop_index, i, p_abs = self._advance(now_s)
        if i < 0 or (loop_index, i) <= self._last_key:
            return None
        return self._emit(loop_index, i, now_s, p_abs)

    def frames_due(self, now_s: float) -> list[GloveFrame]:
        """Every frame that became due since the last call, oldest first: a replay that skips none (onto the bus).

        After a stall longer than a whole loop only the newest loop's worth of frames is returned.
        """
        if self._closed:
            return []
        loop_index, i, p_abs = self._advance(now_s)
        target = (loop_index, i)
        if i < 0 or target <= self._last_key:
            return []
        # Frames numbered across loops (g = loop * n + index); after a long stall at most one loop's worth.
        n = len(self._frames)
        last_g, target_g = self._last_key[0] * n + self._last_key[1], loop_index * n + i
        return [self._emit(g // n, g % n, now_s, p_abs) for g in range(max(last_g + 1, target_g - n + 1), target_g + 1)]

    def close(self) -> None:
        self._closed = True
