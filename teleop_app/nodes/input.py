"""Input node: wraps one glove source (a synthetic operator, a recording or a camera), switched by the console's app_config, and publishes its frames on glove/frame."""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from teleop_app.bus import Bus, SchemaError, keys
from teleop_app.glove.base import GloveSource
from teleop_app.glove.camera import CameraConfig
from teleop_app.glove.camera_view import view_message
from teleop_app.glove.frame import GloveFrame
from teleop_app.glove_sources import GLOVE_SOURCES, LIVE_HINT, TASK_SCRIPT, played_sources, source_kind
from teleop_app.nodes.lifecycle import run_until_stopped
from teleop_app.recording import RecordingFormatError
from teleop_app.tasks.operator import InverseRetargeter, task_demo_glove

log = logging.getLogger(__name__)

SOURCES = played_sources()
# What a source that cannot be loaded may raise: a bad name, a missing, unsafe or corrupt file.
LOAD_ERRORS = (ValueError, OSError, RecordingFormatError)
IDLE_POLL_HZ = 20.0  # with nothing to play, the loop still reads app_config this often
# Polls per frame period: a replayed frame (recorded with jitter) waits at most a quarter period to go out.
POLLS_PER_FRAME = 4


@dataclass
class InputNodeConfig:
    """What the input node plays (a named synthetic script or a recording) and how fast."""

    source: str = "synthetic"  # "synthetic" | "replay" | "camera"; a live glove publishes by itself (LIVE_HINT)
    script: str = "demo"  # synthetic: "demo", a sample's script or one gesture (glove.scripts.script_names())
    wrist_motion: str = ""  # synthetic: replaces the script's wrist motion when set
    rate_hz: float = 60.0  # synthetic: frame rate (a replay keeps its recorded rate, times speed)
    seed: int = 0  # synthetic: the operator's random streams
    recording: str = ""  # replay: recording path, relative paths inside root
    root: str = ""  # replay: the recordings folder that paths must stay in ("" = the repository's recordings/)
    speed: float = 1.0  # replay: playback rate
    start_s: float = 0.0  # replay: start this far into the recording
    loop: bool = True  # synthetic: repeat the script; replay: start over after the last frame
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)  # camera: device or video, --mirror
    duration_s: float = 0.0  # stop after this much wall time (0 = until stopped, or the end of a replay)
    wait_subscriber_s: float = 0.0  # wait up to this long for a subscriber first, so the head is not sent to nobody
    heartbeat_hz: float = 2.0
    camera_view_hz: float = 5.0  # camera: how often the console's picture (camera/view) is sent (0 = never)
    # Follow app_config: input_source, extra.gesture / extra.recording and the replay transport (extra.replay_*).
    # Once an app_config has arrived the console is in charge: the end of a replay no longer ends the node.
    follow_config: bool = True
    # Where frames go: glove/frame; glove/live for a tool that joins a rig whose input node relays it (`dexgen
    # replay --join`, a device program).
    publish_topic: str = keys.GLOVE_FRAME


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
    """The configured glove source and its frame rate as played (Hz), from the registry of glove sources; raises
    ValueError on a bad config (OSError when a file or camera cannot be used)."""
    return source_kind(cfg.source).make(cfg)


class InputNode:
    """Polls its GloveSource on the monotonic clock and publishes each new frame, stamped with wall-clock t_s.

    With `follow_config` it also switches source on app_config (synthetic gesture, replay of a recording, live =
    publish nothing) and drives the replay transport; a source that cannot be loaded is logged and shown in the
    heartbeat status, and the node keeps running with nothing to play.

    Args:
        cfg: the source to start with, the rate, `follow_config`, duration and heartbeat settings.
        bus: the bus to publish glove frames (and read app_config) on.
        source: a GloveSource to play instead of the one `cfg` names (tests, `dexgen record`).
        rate_hz: the polling rate, overriding `cfg`'s.
        lenient: a source that cannot be loaded leaves the node running with nothing to play instead of raising.
    """

    def __init__(self, cfg: InputNodeConfig, bus: Bus, source: GloveSource | None = None,
                 rate_hz: float | None = None, *, lenient: bool = False) -> None:
        self.cfg = cfg
        self.bus = bus
        self.stats = InputNodeStats()
        self.source: GloveSource | None = None
        self.kind = cfg.source  # synthetic | replay | live | none
        kind = GLOVE_SOURCES.get(cfg.source)
        self.name = kind.choice(cfg) if kind is not None else cfg.source  # the choice within the kind
        self.rate_hz = float(cfg.rate_hz)
        self.error = ""
        self._status = "starting"  # "ok" while a source plays (status then says what), else the state and why
        self._ok_note = ""  # appended to an ok status: the replay's state, a damaged recording
        self._seq_offset = 0
        self._rebase_seq = False
        self._wanted: tuple[str, str] | None = None  # the (source, name) app_config asked for last
        self._seen_config: dict[str, Any] | None = None
        self._console_seen = False
        if source is not None:
            self._use(source, rate_hz or cfg.rate_hz)
        else:
            try:
                self._use(*make_source(cfg))
            except LOAD_ERRORS as exc:
                if not lenient:
                    raise
                self._fail(cfg.source, self.name, exc)
        if self.rate_hz <= 0:
            raise ValueError("input rate must be positive")
        self._pub = bus.publisher(cfg.publish_topic)
        self._pub_lock = threading.Lock()  # the relay publishes from a Zenoh thread, the loop from its own
        self.relayed = 0
        self._live_sub = bus.subscribe(keys.GLOVE_LIVE, self._relay) if cfg.follow_config else None
        self._robot = None  # robot/state, read for the "task" script only (subscribed on first use)
        self._scene_count: int | None = None
        self._inverse = None
        # Ordered per publisher session: a restarted console (a new session) is heard at once.
        self._config = bus.latest(keys.APP_CONFIG) if cfg.follow_config else None
        self._view_pub = bus.publisher(keys.CAMERA_VIEW) if cfg.camera_view_hz > 0 else None
        self._next_view_s = 0.0
        self._stop = threading.Event()
        if cfg.heartbeat_hz > 0:
            bus.start_heartbeat(cfg.heartbeat_hz, status=lambda: self.status)

    def stop(self) -> None:
        self._stop.set()

    @property
    def status(self) -> str:
        """What the heartbeat reports: ok (what plays), live, finished, or error (why nothing plays)."""
        if self._status != "ok" or self.source is None:
            return self._status
        if self.source.error:  # a camera that stopped delivering
            return f"error: {self.source.error}"
        return f"ok: {self.describe()}{self._ok_note}"  # described now: a camera's tracking changes frame to frame

    # ---- the source -------------------------------------------------------------------------------------
    @property
    def scene_count(self) -> int | None:
        """The robot scene's reset_count the current stream was (re)started on; None before the first."""
        return self._scene_count

    def _use(self, source: GloveSource, rate_hz: float) -> None:
        if self.source is not None:
            self.source.close()
            self._rebase_seq = True  # a new source counts from 0: keep seq increasing on the bus
        self.source = source
        self.rate_hz = float(rate_hz)
        self.error = ""
        recording = source.recording
        self.stats.recording_issues = [str(i) for i in recording.issues] if recording is not None else []
        self._status, self._ok_note = "ok", ""

    def _idle(self, kind: str, status: str) -> None:
        if self.source is not None:
            self.source.close()
            self._rebase_seq = True
        self.source = None
        self.kind = kind
        self._status = status

    def _fail(self, kind: str, name: str, exc: BaseException) -> None:
        if kind == "live":
            self._idle("live", "live: waiting for a device program on glove/live (see the console)")
            return
        error = f"{kind} {name!r}: {str(exc)[:160]}"
        log.error("input: cannot play %s; publishing nothing until another input is chosen", error)
        self._idle("none", f"error: {error}")
        self.error = error

    def _switch(self, kind: str, name: str) -> None:
        """Load another source; on failure the old one stops too (the operator chose something else)."""
        try:
            source, rate_hz = make_source(source_kind(kind).with_choice(self.cfg, name))
        except LOAD_ERRORS as exc:
            self._fail(kind, name, exc)
            return
        self.kind, self.name = kind, name
        self._use(source, rate_hz)
        self._scene_count = None  # the "task" script starts on the current scene
        issues = self.stats.recording_issues
        if issues:
            self._ok_note = f" (damaged: {issues[0]})"
        log.info("input: now playing %s", self.describe())

    # ---- live: relay a device program's frames --------------------------------------------------------------
    def _relay(self, msg: dict[str, Any]) -> None:
        """A frame from a device program on glove/live: published on glove/frame while the source is live only."""
        if self.kind != "live":
            return
        try:
            frame = GloveFrame.from_message(msg)
        except ValueError as exc:
            log.warning("input: live frame refused: %s", exc)
            return
        self._publish(frame, 0.0)  # device frames carry wall-clock stamps already
        self.relayed += 1
        self._status = f"live: relaying the device program's frames ({self.relayed})"

    # ---- the "task" script ---------------------------------------------------------------------------------
    def _new_robot_scene(self) -> dict[str, Any] | None:
        """The robot's scene (robot/state `scene`) once it has reset into a new one (set up, not pending); else None."""
        if self._robot is None:
            self._robot = self.bus.latest(keys.ROBOT_STATE)
        scene = ((self._robot.get(1.0) or {}).get("scene")) or {}
        count = scene.get("reset_count")
        if not isinstance(count, int) or count == self._scene_count or scene.get("pending"):
            return None
        return scene

    def follow_scene(self, now_s: float) -> bool:
        """With the "task" script: at each robot reset into a task, operate on it (start grasp -> target grasp and
        back); in a free scene (or with no robot) the demo script plays. True when the source changed."""
        scene = self._new_robot_scene()
        if scene is None:
            return False
        count = self._scene_count = scene["reset_count"]
        start, goal = scene.get("start_hand_q_target"), scene.get("target_hand_q_target")
        if scene.get("task", "free") == "free" or start is None or goal is None:
            source, _ = make_source(dataclasses.replace(self.cfg, source="synthetic", script=TASK_SCRIPT))
            self._use(source, self.cfg.rate_hz)
            return True

        self._inverse = self._inverse or InverseRetargeter()
        glove = task_demo_glove(np.asarray(start, float), np.asarray(goal, float), seed=self.cfg.seed + count,
                                rate_hz=self.cfg.rate_hz, inverse=self._inverse)
        self._use(glove, self.cfg.rate_hz)
        log.info("input: operating on task %s (start grasp %s -> target grasp %s and back)", scene.get("task"),
                 scene.get("start_index"), scene.get("target_index"))
        return True

    def follow_recorded_scene(self, now_s: float) -> bool:
        """Replaying a scene recording (its header carries a task start): each time the robot resets into that
        start, play the recording from its beginning, so the recorded hand meets the object where it is. True when
        it restarted the replay."""
        src = self.source
        if src is None or src.recording is None:
            return False
        meta = src.recording.header.meta
        start = meta.get("task_start") if isinstance(meta, dict) else None
        if not isinstance(start, dict):
            return False
        scene = self._new_robot_scene()
        if scene is None or not _same_start(scene, start):
            return False  # no new reset, or the robot runs another scene: the replay plays on as it is
        self._scene_count = scene["reset_count"]
        src.seek(0.0, now_s)
        log.info("input: the robot started the recorded scene (task %s, grasp %s): replaying %s from its start",
                 start.get("task"), start.get("start_index"), self.name)
        return True

    # ---- following app_config ---------------------------------------------------------------------------
    def follow_config(self, msg: dict[str, Any] | None, now_s: float) -> None:
        """Act on one app_config (once per message): the source it names, then the replay transport."""
        if msg is None or msg is self._seen_config:
            return
        self._seen_config = msg
        self._console_seen = True
        extra = msg.get("extra") or {}
        src = str(msg.get("input_source", ""))
        kind = GLOVE_SOURCES.get(src)
        wanted = (src, kind.choice_from_extra(extra, self.cfg)) if kind is not None else ("unknown", src)
        if wanted != self._wanted:
            # Act on a change of choice only, so a file that failed to load is not retried 20 times a second.
            self._wanted = wanted
            kind, name = wanted
            if kind in GLOVE_SOURCES and not GLOVE_SOURCES[kind].played:
                log.info("input: source %s: stopping (%s)", kind, LIVE_HINT)
                self._idle(kind, "live: waiting for a device program on glove/live (see the console)")
            elif kind == "unknown":
                self._fail("source", name, ValueError(f"unknown input source; choose one of {tuple(GLOVE_SOURCES)}"))
            elif kind == "replay" and not name:
                self._idle("none", "replay: no recording chosen")
            elif (kind, name) != (self.kind, self.name) or self.source is None:
                self._switch(kind, name)
        state = self.source.follow_transport(extra, now_s) if self.source is not None else None
        if state is not None:  # a replay: the console drives its transport
            self.rate_hz = self.source.played_rate_hz() or self.rate_hz
            issues = self.stats.recording_issues
            self._ok_note = f", {state}" + (f" (damaged: {issues[0]})" if issues else "")

    # ---- publishing -------------------------------------------------------------------------------------
    def _finished(self) -> bool:
        return self.source is not None and bool(self.source.finished)

    def _poll(self, now_s: float) -> list[GloveFrame]:
        # A replay hands over every due frame (two recorded frames may fall between polls); a live-like source
        # only its newest one, by the GloveSource contract.
        return [] if self.source is None else self.source.frames_due(now_s)

    def _publish(self, frame: GloveFrame, wall_offset_s: float, replay_t_s: float | None = None) -> None:
        with self._pub_lock:
            self._publish_locked(frame, wall_offset_s, replay_t_s)

    def _publish_locked(self, frame: GloveFrame, wall_offset_s: float, replay_t_s: float | None) -> None:
        msg = frame.to_message()
        msg["t_s"] = frame.t_s + wall_offset_s
        if replay_t_s is not None:  # the console's Seek slider follows the playback with it
            msg["replay_t_s"] = max(float(replay_t_s), 0.0)
        if self._rebase_seq:
            self._seq_offset = 0 if self.stats.last_seq is None else self.stats.last_seq + 1 - frame.seq
            self._rebase_seq = False
        msg["seq"] = frame.seq + self._seq_offset
        if self._pub.put(msg) is None:  # a source bug or an odd recorded frame: the bus counted and logged why
            self.stats.invalid += 1
            if self.stats.invalid in (1, 10, 100) or self.stats.invalid % 1000 == 0:
                log.warning("input: frame seq=%d could not be published (%d so far; reasons: %s)",
                            frame.seq, self.stats.invalid, self._pub.counts()["publish_failed"])
            return
        self.stats.published += 1
        if self.stats.first_seq is None:
            self.stats.first_seq = msg["seq"]
        self.stats.last_seq = msg["seq"]

    def _publish_view(self, now_s: float) -> None:
        self._next_view_s = now_s + 1.0 / self.cfg.camera_view_hz
        try:
            self._view_pub.publish(**view_message(self.source, now_s))
        except (SchemaError, ValueError) as exc:  # the picture is a nicety: never let it stop the glove stream
            log.warning("input: camera view not sent: %s", exc)

    def _poll_period_s(self) -> float:
        if self.source is None or self.rate_hz <= 0:
            return 1.0 / IDLE_POLL_HZ
        return 1.0 / (POLLS_PER_FRAME * self.rate_hz)

    def run(self, clock: Callable[[], float] = time.monotonic) -> InputNodeStats:
        """Publish until stop(), duration_s, or the end of a non-looping replay no console is driving.

        Args:
            clock: the monotonic clock the frames are polled on (a test can pass its own).
        Returns:
            the node's counters (frames published, dropped, sources).
        """
        cfg = self.cfg
        if cfg.wait_subscriber_s > 0 and not self._pub.wait_matched(cfg.wait_subscriber_s):
            log.warning("input: no subscriber on %s after %.1f s; publishing anyway", keys.GLOVE_FRAME,
                        cfg.wait_subscriber_s)
        # Sources run on the monotonic clock (it never jumps); bus stamps are wall-clock, like Publisher.publish.
        wall_offset_s = time.time() - clock()
        start = next_poll = clock()
        log.info("input: publishing %s on %s (%.1f Hz)", self.describe(), keys.GLOVE_FRAME, self.rate_hz)
        while not self._stop.is_set():
            now = clock()
            if cfg.duration_s and now - start >= cfg.duration_s:
                break
            if self._config is not None:
                try:
                    self.follow_config(self._config.get(), now)
                except Exception:  # noqa: BLE001 - a bad setting must not stop the glove stream
                    log.exception("input: applying app_config failed")
            if self.kind == "synthetic" and self.name == TASK_SCRIPT:
                try:
                    self.follow_scene(now)
                except Exception:  # noqa: BLE001 - the demo keeps playing
                    log.exception("input: following the robot's task scene failed")
            elif self.source is not None and self.source.recording is not None:
                try:
                    self.follow_recorded_scene(now)
                except Exception:  # noqa: BLE001 - the replay keeps playing
                    log.exception("input: following the robot's task scene failed")
            frames = self._poll(now)
            position = self.source.position_s(now) if self.source is not None else None
            for frame in frames:
                self._publish(frame, wall_offset_s, position)
            if (self._view_pub is not None and self.source is not None and self.source.shows_view
                    and now >= self._next_view_s):
                self._publish_view(now)
            if not frames and self.source is not None and self._finished():
                if not self._console_seen:
                    self._status = "finished"
                    break
                if not self._status.startswith("finished"):
                    log.info("input: end of %s; waiting for a seek or another input", self.describe())
                    self._status = f"finished: {self.describe()}"
            next_poll += self._poll_period_s()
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

    def describe(self) -> str:
        """What plays, in one line (the heartbeat's ok status and the log)."""
        if self.source is None:
            return f"nothing ({self.kind})"
        if self.kind == "synthetic" and self.name == TASK_SCRIPT:
            return f"synthetic operator on the robot's task ({self.source.describe()})"
        return self.source.describe()

    def close(self) -> None:
        if self._live_sub is not None:
            self._live_sub.close()
        if self._config is not None:
            self._config.close()
        if self._robot is not None:
            self._robot.close()
        if self.source is not None:
            self.source.close()


def _same_start(scene: dict[str, Any], start: dict[str, Any]) -> bool:
    """Whether the robot's scene (robot/state `scene`) is the recorded task start (its task, grasps and targets)."""
    try:
        return (scene.get("task") == start.get("task") and scene.get("start_index") == start.get("start_index")
                and scene.get("target_index") == start.get("target_index")
                and np.allclose(scene.get("start_hand_q_target"), start.get("hand_q_target"), atol=1e-6))
    except (TypeError, ValueError):  # a malformed field: not the same start
        return False


def serve(cfg: InputNodeConfig, bus: Bus) -> InputNodeStats:
    """Run an input node until SIGINT/SIGTERM, duration_s or the end of a replay."""
    # As a rig node, a bad initial choice is reported (heartbeat) rather than fatal: the console can fix it.
    return run_until_stopped(InputNode(cfg, bus, lenient=cfg.follow_config))
