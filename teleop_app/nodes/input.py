"""Input node: wraps one glove source (a synthetic operator or a recording) and publishes its frames on glove/frame."""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from teleop_app.bus import Bus, SchemaError, keys
from teleop_app.glove.base import GloveSource
from teleop_app.glove.frame import GloveFrame
from teleop_app.glove.replay import ReplayConfig, ReplaySource
from teleop_app.glove.scripts import named_script
from teleop_app.glove.synthetic import SyntheticGloveConfig, SyntheticSource
from teleop_app.nodes.lifecycle import stop_on_signals

log = logging.getLogger(__name__)

SOURCES = ("synthetic", "replay")
# Polls per frame period: a replayed frame (recorded with jitter) waits at most a quarter period to go out.
POLLS_PER_FRAME = 4
LIVE_HINT = (
    "a live glove needs no input node: the device program publishes glove/frame itself in the rig's `input` "
    "slot (see teleop_app/glove/example_client.py and recordings/FORMAT.md, 'Plugging in a real glove')"
)


@dataclass
class InputNodeConfig:
    """What the input node plays (a named synthetic script or a recording) and how fast."""

    source: str = "synthetic"  # "synthetic" | "replay"; a live glove publishes by itself (LIVE_HINT)
    script: str = "demo"  # synthetic: "demo", a sample's script or one gesture (glove.scripts.script_names())
    wrist_motion: str = ""  # synthetic: replaces the script's wrist motion when set
    rate_hz: float = 60.0  # synthetic: frame rate (a replay keeps its recorded rate, times speed)
    seed: int = 0  # synthetic: the operator's random streams
    recording: str = ""  # replay: recording path, relative paths inside root
    root: str = ""  # replay: the recordings folder that paths must stay in ("" = the repository's recordings/)
    speed: float = 1.0  # replay: playback rate
    start_s: float = 0.0  # replay: start this far into the recording
    loop: bool = True  # synthetic: repeat the script; replay: start over after the last frame
    duration_s: float = 0.0  # stop after this much wall time (0 = until stopped, or the end of a replay)
    wait_subscriber_s: float = 0.0  # wait up to this long for a subscriber first, so the head is not sent to nobody
    heartbeat_hz: float = 2.0


@dataclass
class InputNodeStats:
    """What a run did: frames published, frames the bus schema refused, wall time, and recording damage."""

    published: int = 0
    invalid: int = 0
    duration_s: float = 0.0
    first_seq: int | None = None
    last_seq: int | None = None
    recording_issues: list[str] = dataclasses.field(default_factory=list)

    @property
    def rate_hz(self) -> float:
        return self.published / self.duration_s if self.duration_s > 0 else 0.0


def make_source(cfg: InputNodeConfig) -> tuple[GloveSource, float]:
    """The configured glove source and its frame rate as played (Hz); raises ValueError on a bad config."""
    if cfg.source == "synthetic":
        script = named_script(cfg.script, loop=cfg.loop, wrist_motion=cfg.wrist_motion or None)
        synth = SyntheticGloveConfig(seed=cfg.seed, rate_hz=cfg.rate_hz, source=f"synthetic:{cfg.script}")
        return SyntheticSource(script, synth), cfg.rate_hz
    if cfg.source == "replay":
        if not cfg.recording:
            raise ValueError("input source 'replay' needs a recording path (recording=...)")
        replay = ReplaySource.from_file(cfg.recording, cfg.root or None, ReplayConfig(speed=cfg.speed, loop=cfg.loop))
        if cfg.start_s:
            replay.seek(cfg.start_s)
        return replay, (replay.rate_hz or 60.0) * cfg.speed
    if cfg.source == "live":
        raise ValueError(LIVE_HINT)
    raise ValueError(f"unknown input source {cfg.source!r}; choose one of {SOURCES}")


class InputNode:
    """Polls its GloveSource on the monotonic clock and publishes each new frame, stamped with wall-clock t_s."""

    def __init__(self, cfg: InputNodeConfig, bus: Bus, source: GloveSource | None = None,
                 rate_hz: float | None = None) -> None:
        self.cfg = cfg
        self.bus = bus
        if source is None:
            source, rate_hz = make_source(cfg)
        self.source = source
        self.rate_hz = float(rate_hz or cfg.rate_hz)
        if self.rate_hz <= 0:
            raise ValueError("input rate must be positive")
        self.stats = InputNodeStats()
        recording = getattr(source, "recording", None)
        if recording is not None:
            self.stats.recording_issues = [str(i) for i in recording.issues]
        self._pub = bus.publisher(keys.GLOVE_FRAME)
        self._stop = threading.Event()
        self._status = "starting"
        if cfg.heartbeat_hz > 0:
            bus.start_heartbeat(cfg.heartbeat_hz, status=lambda: self._status)

    def stop(self) -> None:
        self._stop.set()

    def _finished(self) -> bool:
        return bool(getattr(self.source, "finished", False))

    def _poll(self, now_s: float) -> list[GloveFrame]:
        # A replay hands over every due frame (two recorded frames may fall between polls); a live-like source
        # only its newest one, by the GloveSource contract.
        frames_due = getattr(self.source, "frames_due", None)
        if frames_due is not None:
            return frames_due(now_s)
        frame = self.source.next_frame(now_s)
        return [] if frame is None else [frame]

    def _publish(self, frame: GloveFrame, wall_offset_s: float) -> None:
        msg = frame.to_message()
        msg["t_s"] = frame.t_s + wall_offset_s
        try:
            self._pub.put(msg)
        except SchemaError as exc:  # a source bug or an odd recorded frame: count it, keep streaming
            self.stats.invalid += 1
            if self.stats.invalid in (1, 10, 100) or self.stats.invalid % 1000 == 0:
                log.warning("input: frame seq=%d refused by the glove_frame schema (%d so far): %s",
                            frame.seq, self.stats.invalid, exc)
            return
        self.stats.published += 1
        if self.stats.first_seq is None:
            self.stats.first_seq = frame.seq
        self.stats.last_seq = frame.seq

    def run(self, clock: Callable[[], float] = time.monotonic) -> InputNodeStats:
        """Publish until stop(), duration_s, or the end of a non-looping replay; returns the stats."""
        cfg = self.cfg
        if cfg.wait_subscriber_s > 0 and not self._pub.wait_matched(cfg.wait_subscriber_s):
            log.warning("input: no subscriber on %s after %.1f s; publishing anyway", keys.GLOVE_FRAME,
                        cfg.wait_subscriber_s)
        # Sources run on the monotonic clock (it never jumps); bus stamps are wall-clock, like Publisher.publish.
        wall_offset_s = time.time() - clock()
        poll_s = 1.0 / (POLLS_PER_FRAME * self.rate_hz)
        start = next_poll = clock()
        self._status = "ok"
        log.info("input: publishing %s on %s (%.1f Hz)", self._describe(), keys.GLOVE_FRAME, self.rate_hz)
        while not self._stop.is_set():
            now = clock()
            if cfg.duration_s and now - start >= cfg.duration_s:
                break
            frames = self._poll(now)
            for frame in frames:
                self._publish(frame, wall_offset_s)
            if not frames and self._finished():
                self._status = "finished"
                break
            next_poll += poll_s
            delay = next_poll - clock()
            if delay < -1.0:  # far behind (a stalled machine): skip the missed polls instead of racing
                next_poll = clock()
            elif delay > 0:
                self._stop.wait(delay)
        self.stats.duration_s = clock() - start
        self._status = "stopped"
        log.info("input: published %d glove frames in %.2f s (%.1f Hz)%s", self.stats.published,
                 self.stats.duration_s, self.stats.rate_hz,
                 f", {self.stats.invalid} refused by the schema" if self.stats.invalid else "")
        return self.stats

    def _describe(self) -> str:
        cfg = self.cfg
        if isinstance(self.source, ReplaySource):
            return f"replay of {cfg.recording} (speed {cfg.speed}{', loop' if cfg.loop else ''})"
        if isinstance(self.source, SyntheticSource):
            return f"synthetic script {cfg.script!r}{' (loop)' if cfg.loop else ''}"
        return type(self.source).__name__

    def close(self) -> None:
        self.source.close()


def serve(cfg: InputNodeConfig, bus: Bus) -> InputNodeStats:
    """Run an input node until SIGINT/SIGTERM, duration_s or the end of a replay."""
    node = InputNode(cfg, bus)
    stop_on_signals(node.stop)
    try:
        return node.run()
    finally:
        node.close()
