"""Console node: serves the web console (`web.ConsoleApp`) from the bus's newest state, commands and actions, publishes the operator's settings as app_config, and runs the study's trials."""
from __future__ import annotations

import dataclasses
import fcntl
import json
import logging
import os
import re
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.world import OBJECTS, SceneConfig, build_scene
from teleop_app.bus import Bus, keys
from teleop_app.eval_tasks.tasks import TASKS
from teleop_app.nodes.lifecycle import stop_on_signals
from teleop_app.recording import (
    DEFAULT_RECORDINGS_ROOT, RecordingFormatError, UnsafePathError, read_recording, resolve_recording_path,
)
from teleop_app.recording.format import SUFFIX
from teleop_app.trials import Study, StudyConfig, StudyError, TrialError, TrialSession, resolve_study_dir
from teleop_app.trials.session import LOCK_FILE
from teleop_app.trials.study import STUDY_FILE, current_task_name
from web import (
    ConsoleApp, ConsoleAppConfig, ConsoleSettings, NodeStatusRow, PanelConfig, RecordingEntry, TrialCallbacks,
    TrialChoices, TrialPanel,
)
from web.access import is_loopback, load_or_create_token, new_token
from web.panels import SessionRecordPanel
from web.settings import FREE_TASK
from web.camera_panel import CameraPanel

log = logging.getLogger(__name__)

ON_DISCONNECT = ("continue", "hold")
# Nodes listed in the status table even before their first heartbeat, so a missing one shows as "not seen".
CORE_NODES: tuple[str, ...] = ("robot", "input", "retargeter", "guidance")


@dataclass
class ConsoleNodeConfig:
    """Where the console is served, how often it draws and republishes, and what a browser disconnect does."""

    host: str = "127.0.0.1"
    port: int = 8080
    # Access token (web/access.py): "auto" = one when host is beyond loopback, "on" = always, "off" = none (refused
    # beyond loopback). The token is kept in token_file, so a restarted console keeps the operator's tab working.
    access_token: str = "auto"
    token_file: str = "runs/console_token"
    hosts: list[str] = field(default_factory=list)  # further names/addresses the console is reached by
    with_arm: bool = True  # must match the robot node's world (the console builds the same model to draw it)
    object_name: str = "cube_large"
    render_hz: float = 40.0  # scene frames per second pushed to the page (robot state arrives at 100 Hz)
    # app_config goes out on every change and again at this rate, so a node that starts late still gets it.
    config_republish_hz: float = 1.0
    # "continue": a closed tab changes nothing (the glove, not the browser, drives the robot);
    # "hold": when the last tab closes the console publishes estop, and the hand and arm hold.
    on_disconnect: str = "continue"
    state_fresh_s: float = 0.5  # robot state / teleop command older than this (by arrival) is not drawn
    camera_view_fresh_s: float = 1.0  # a camera picture older than this: the camera input is silent
    controller_fresh_s: float = 1.0  # no controller/action for this long: the page says "no controller"
    heartbeat_stale_s: float = 2.5  # a node silent this long is marked stale
    status_hz: float = 2.0
    heartbeat_hz: float = 2.0
    recordings_root: str = ""  # "" = the repository's recordings/
    # Settings are saved here on every change and restored if the file is younger than restore_within_s, so a
    # console restarted by the launcher does not flip assist or release an e-stop behind the operator's back.
    state_file: str = "runs/console_settings.json"
    restore_within_s: float = 120.0
    adopt_wait_s: float = 1.0  # at start, first listen this long for an app_config already on the bus
    duration_s: float = 0.0  # stop after this much wall time (0 = until stopped)
    # The user study the trial panel runs: a name under studies/ or a folder path; created with the operator
    # tasks if it does not exist yet; "" = no trial panel.
    study: str = "default"
    trial_status_hz: float = 4.0
    # A trial starts once the robot reports the trial's task set up (object in the hand, new start grasp); it is
    # refused, saying why, when that takes longer than this (a grasp cache still being generated).
    scene_wait_s: float = 5.0
    settings: ConsoleSettings = field(default_factory=ConsoleSettings)


_SCAN_CACHE: dict[tuple[str, float, int, str], RecordingEntry] = {}


def list_recordings(root: Path) -> list[RecordingEntry]:
    """Every recording under root that replay would open, readable or not; damage is described, never raised
    (cached by mtime and size). A path that resolves outside root (a symlink pointing out) is not listed:
    replay refuses it (`resolve_recording_path`), so the picker must not offer it."""
    out: list[RecordingEntry] = []
    if not root.is_dir():
        return out
    for path in sorted(root.rglob(f"*{SUFFIX}")):
        name = str(path.relative_to(root))
        try:
            path = resolve_recording_path(name, root, must_exist=False)
        except UnsafePathError as exc:
            log.debug("console: not listing %s: %s", name, exc)
            continue
        try:
            st = path.stat()
        except OSError as exc:
            out.append(RecordingEntry(name, ok=False, status=f"unreadable: {exc}"))
            continue
        key = (str(path), st.st_mtime, st.st_size, name)
        if key not in _SCAN_CACHE:
            # Whole-session recordings can be large; reading each one once per change is enough.
            _SCAN_CACHE[key] = _scan(path, name)
        out.append(_SCAN_CACHE[key])
    return out


def _scan(path: Path, name: str) -> RecordingEntry:
    """One recording's picker entry."""
    try:
        rec = read_recording(path, resync=True)
    except (RecordingFormatError, OSError, ValueError) as exc:
        return RecordingEntry(name, ok=False, status=f"unreadable: {str(exc)[:80]}")
    frames = rec.messages(keys.GLOVE_FRAME)
    ts = [float(r.message.get("t_s", 0.0)) for r in frames]
    duration = max(ts) - min(ts) if len(ts) > 1 else 0.0
    if not frames:
        return RecordingEntry(name, ok=False, status="no glove frames")
    if rec.issues:
        # The replay source skips damaged stretches, so the file still plays; the operator is told.
        return RecordingEntry(name, ok=True, status=f"damaged ({rec.issues[0]}); plays {len(frames)} intact frames",
                              duration_s=duration, frames=len(frames))
    return RecordingEntry(name, ok=True, status="ok", duration_s=duration, frames=len(frames))


class _HeartbeatTracker:
    """Newest heartbeat per node, its arrival time, and the accepted-message rate between the last two."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._nodes: dict[str, dict[str, Any]] = {}

    def on_heartbeat(self, msg: dict[str, Any]) -> None:
        now_mono, now_wall = time.monotonic(), time.time()
        counters = msg.get("counters") or {}
        accepted = sum(int(c.get("accepted", 0)) for c in counters.values() if isinstance(c, dict))
        rejected = sum(int(c.get("rejected_total", 0)) for c in counters.values() if isinstance(c, dict))
        with self._lock:
            prev = self._nodes.get(msg["node"])
            rate = 0.0
            if prev is not None and now_mono > prev["arrival"] and accepted >= prev["accepted"]:
                rate = (accepted - prev["accepted"]) / (now_mono - prev["arrival"])
            self._nodes[msg["node"]] = dict(msg=msg, arrival=now_mono, accepted=accepted, rejected=rejected,
                                            in_rate=rate, delay_ms=(now_wall - float(msg["t_s"])) * 1e3)

    def rows(self, stale_s: float, always: tuple[str, ...] = CORE_NODES,
             forget_after_s: float = 30.0) -> list[NodeStatusRow]:
        """A row per core node (seen or not) and per other node heard from; a non-core node silent for
        forget_after_s (a one-off `dexgen record` or `dexgen replay` that finished) leaves the table."""
        now = time.monotonic()
        with self._lock:
            for name in [n for n, v in self._nodes.items() if n not in always and now - v["arrival"] > forget_after_s]:
                del self._nodes[name]
            nodes = dict(self._nodes)
        rows = []
        for name in [*always, *sorted(n for n in nodes if n not in always)]:
            n = nodes.get(name)
            if n is None:
                rows.append(NodeStatusRow(name))
                continue
            age = now - n["arrival"]
            rows.append(NodeStatusRow(
                node=name, status=str(n["msg"]["status"]), rate_hz=float(n["msg"]["rate_hz"]),
                in_rate_hz=n["in_rate"], age_s=age, delay_ms=n["delay_ms"], stale=age > stale_s,
                rejected=n["rejected"], pid=int(n["msg"]["pid"])))
        return rows


def _access_token(cfg: ConsoleNodeConfig) -> str | None:
    """The console's access token by cfg.access_token (auto | on | off)."""
    if cfg.access_token not in ("auto", "on", "off"):
        raise ValueError(f"access_token must be auto, on or off, got {cfg.access_token!r}")
    if cfg.access_token == "off" or (cfg.access_token == "auto" and is_loopback(cfg.host)):
        return None
    return load_or_create_token(cfg.token_file) if cfg.token_file else new_token()


def recording_warning(rows: list[NodeStatusRow]) -> str:
    """A warning for the page when a recorder that was recording has gone silent ("" otherwise)."""
    rec = next((r for r in rows if r.node == "recorder"), None)
    if rec is None or not rec.stale or rec.age_s is None:
        return ""
    return (f"⚠️ **Recording stopped**: no heartbeat from the recorder for {rec.age_s:.0f} s "
            f"(last: {rec.status}); this part of the session is not being recorded.")


class ConsoleNode:
    """Owns the Bus readers, the app_config publisher and one ConsoleApp; `run()` is the render loop.

    Args:
        cfg: the page (host, port, access), the render rate, freshness limits, the settings file and defaults.
        bus: the bus to read robot state, commands, actions and health from and publish app_config on.
    Raises:
        ValueError: an unknown `on_disconnect`.
    """

    def __init__(self, cfg: ConsoleNodeConfig, bus: Bus) -> None:
        if cfg.on_disconnect not in ON_DISCONNECT:
            raise ValueError(f"on_disconnect must be one of {ON_DISCONNECT}, got {cfg.on_disconnect!r}")
        if cfg.render_hz <= 0 or cfg.config_republish_hz <= 0:
            raise ValueError("render_hz and config_republish_hz must be > 0")
        self.cfg = cfg
        self.bus = bus
        self.origin = f"console:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        self._stop = threading.Event()
        self._pub_lock = threading.Lock()
        self._state = bus.latest(keys.ROBOT_STATE)
        self._teleop = bus.latest(keys.TELEOP_COMMAND)
        self._action = bus.latest(keys.CONTROLLER_ACTION)
        self._glove = bus.latest(keys.GLOVE_FRAME)  # a replay's position (replay_t_s) for the Seek slider
        self._camera_view = bus.latest(keys.CAMERA_VIEW)
        self._config_pub = bus.publisher(keys.APP_CONFIG)  # BLOCK: a lost e-stop is not an option
        self._heartbeats = _HeartbeatTracker()
        self._had_clients = False
        self.published = 0
        self._last_sent_seq = -1
        self._last_sent_estop = False
        root = Path(cfg.recordings_root) if cfg.recordings_root else DEFAULT_RECORDINGS_ROOT
        gestures = _gesture_names()
        initial = self._initial_settings()
        panel = PanelConfig(gestures=tuple(gestures), objects=tuple(OBJECTS), tasks=(FREE_TASK, *TASKS),
                            task_objects={name: t.object_name for name, t in TASKS.items()})
        panel.live_hint = live_hint(bus)
        app_cfg = ConsoleAppConfig(host=cfg.host, port=cfg.port, panel=panel, token=_access_token(cfg),
                                   hosts=tuple(cfg.hosts))
        self.app = ConsoleApp(
            app_cfg, self._model_for, self._on_settings, object_name=cfg.object_name,
            list_recordings=lambda: list_recordings(root), initial_settings=initial,
            on_clients_changed=self._on_clients,
        )
        # Subscribe to app_config only now: what arrives from here on is shown in the page.
        self._subs = [bus.subscribe(keys.APP_CONFIG, self._on_app_config),
                      bus.subscribe(keys.HEALTH_ALL, self._heartbeats.on_heartbeat),
                      self._state, self._teleop, self._action, self._glove, self._camera_view]
        self._recordings_root = root
        self.session_recorder = None  # a RecorderNode while the page's "Record session" runs
        self.record_panel = SessionRecordPanel(self.app.server, self._start_session_recording,
                                               self._stop_session_recording)
        self.camera_panel = CameraPanel(self.app.server, lambda: self.app.panel.settings, self.app.panel.edit)
        self.trials: TrialSession | None = None
        self.trial_panel: TrialPanel | None = None
        if cfg.study:
            self._open_trials(cfg.study)
        bus.start_heartbeat(cfg.heartbeat_hz, status=self._status)
        self.publish()

    # ---- settings -------------------------------------------------------------------------------
    def _initial_settings(self) -> ConsoleSettings:
        """An app_config already on the bus wins, then a recent saved state, then the configured defaults."""
        seen = self.bus.latest(keys.APP_CONFIG, restart_after_s=float("inf"))
        deadline = time.monotonic() + self.cfg.adopt_wait_s
        while time.monotonic() < deadline and seen.get() is None:
            time.sleep(0.02)
        msg = seen.get()
        seen.close()
        if msg is not None:
            log.info("console: adopting the app_config already on the bus")
            return ConsoleSettings.from_app_config(msg, base=self.cfg.settings)
        restored = self._restore()
        return restored if restored is not None else dataclasses.replace(self.cfg.settings)

    def _restore(self) -> ConsoleSettings | None:
        path = Path(self.cfg.state_file) if self.cfg.state_file else None
        if path is None or not path.is_file():
            return None
        try:
            if time.time() - path.stat().st_mtime > self.cfg.restore_within_s:
                return None
            data = json.loads(path.read_text())
            s = ConsoleSettings.from_app_config(data, base=self.cfg.settings)
            s.task = current_task_name(s.task)  # saved under the old task names
        except (OSError, ValueError, TypeError, AttributeError) as exc:
            log.warning("console: ignoring unreadable saved settings %s: %s", path, exc)
            return None
        log.info("console: restored the settings saved %.0f s ago in %s", time.time() - path.stat().st_mtime, path)
        return s

    def _save(self, s: ConsoleSettings) -> None:
        if not self.cfg.state_file:
            return
        path = Path(self.cfg.state_file)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(s.app_config_fields()))
            tmp.replace(path)  # atomic: a crash mid-write never leaves half a file to restore
        except OSError as exc:
            log.warning("console: cannot save settings to %s: %s", path, exc)

    def publish(self) -> dict[str, Any] | None:
        """Send the current settings as app_config (None if it could not be sent: counted and logged by the bus)."""
        with self._pub_lock:
            # Read under the lock: a republish that read the settings before a release and sent after it would
            # engage the e-stop again.
            s = self.app.panel.settings
            msg = self._config_pub.publish(**s.app_config_fields(self.origin))
            self.published += 1
            if msg is not None:
                self._last_sent_seq, self._last_sent_estop = int(msg["seq"]), bool(s.estop)
        return msg

    def _on_settings(self, s: ConsoleSettings) -> None:
        log.info("console: settings changed: assist=%s α=%g steps=%d mode=%s source=%s estop=%s", s.assist,
                 s.guidance_strength, s.ddim_steps, s.mode, s.input_source, s.estop)
        self._save(s)
        self.publish()

    def _on_app_config(self, msg: dict[str, Any]) -> None:
        if (msg.get("extra") or {}).get("origin") == self.origin:
            return  # our own message coming back
        s = ConsoleSettings.from_app_config(msg, base=self.app.panel.settings)
        self.app.apply_settings(s)
        self._save(self.app.panel.settings)

    def _on_clients(self, n: int) -> None:
        if n > 0:
            self._had_clients = True
            return
        if not self._had_clients:
            return
        if self.cfg.on_disconnect == "hold" and not self.app.panel.settings.estop:
            log.warning("console: last browser tab closed; on_disconnect=hold: e-stop (hand and arm held)")
            s = dataclasses.replace(self.app.panel.settings, estop=True)
            self.app.apply_settings(s)
            self._save(s)
            self.publish()
        else:
            log.info("console: last browser tab closed; on_disconnect=%s: settings unchanged", self.cfg.on_disconnect)

    def _model_for(self, object_name: str):
        if object_name and object_name not in OBJECTS:
            raise KeyError(f"unknown object {object_name!r}")
        return build_scene(SceneConfig(with_arm=self.cfg.with_arm, object_name=object_name or None))

    def _status(self) -> str:
        trial = ""
        if self.trials is not None and self.trials.running:
            trial = f", trial {self.trials.status().trial_id} running"
        return f"ok, {self.app.clients} tab(s), {self.app.fps:.0f} fps{trial}"

    # ---- session recording ----------------------------------------------------------------------
    def _start_session_recording(self) -> str:
        from teleop_app.nodes.recorder import RecorderNode, RecorderNodeConfig

        # The settings in force go first, so the recording alone replays the session as it was run.
        rec = RecorderNode(RecorderNodeConfig(root=str(self._recordings_root), heartbeat_hz=0.0), self.bus,
                           head=[(keys.APP_CONFIG, self.publish())])
        self.session_recorder = rec
        log.info("console: recording the session to %s", rec.stats.path)
        return f"🔴 recording to `{rec.stats.path.name}` (in {self._recordings_root})"

    def _stop_session_recording(self) -> str:
        rec, self.session_recorder = self.session_recorder, None
        if rec is None:
            return "not recording"
        rec.close()
        n = rec.writer.records_written
        log.info("console: session recording %s closed (%d records)", rec.stats.path, n)
        self.app.panel.refresh_recordings()
        return f"saved `{rec.stats.path.name}`: {n} records (listed under Input → Recording)"

    # ---- trials ---------------------------------------------------------------------------------
    def _open_trials(self, spec: str) -> None:
        """One TrialSession on this console's bus and the panel for it; a broken study leaves the rest working."""
        try:
            study = open_study(spec)
        except (StudyError, OSError, ValueError) as exc:
            log.error("console: no trial panel: cannot open study %r: %s", spec, exc)
            self.app.server.gui.add_markdown(f"⚠️ Trials unavailable: study `{spec}`: {exc}")
            return
        self.trials = TrialSession(study, self.bus)
        c = study.config
        choices = TrialChoices(study=f"{c.name} ({study.dir})", participants=tuple(c.participants),
                               labels=tuple(study.labels), tasks=tuple(c.tasks), blinded=c.blinded,
                               familiarization_s=c.familiarization_s)
        self.trial_panel = TrialPanel(self.app.server, choices, TrialCallbacks(
            start=self._start_trial, stop=lambda: self._session().stop(),
            mark=self._mark_trial, note=lambda text: self._session().add_note(text),
            familiarize=lambda p, label: self._session().start_familiarization(p, label),
            stop_familiarization=lambda: self._session().stop_familiarization(),
            add_participant=self._add_participant, next_slot=self._next_slot))
        self.trials.add_listener(self._on_trial_event)
        if c.participants:
            slot = self._next_slot(c.participants[0])
            if slot is not None:
                self.trial_panel.suggest(*slot)
        log.info("console: trials of study %r (%s)", c.name, study.dir)

    def _session(self) -> TrialSession:
        if self.trials is None:
            raise TrialError("no study is open")
        return self.trials

    def _start_trial(self, participant: str, task: str, label: str) -> str:
        """Set assist for the condition (app_config, as the operator would), then start; refusals raise."""
        session = self._session()
        if session.running or _study_locked(session.study):
            # Refuse before touching assist: flipping it would change the trial that is running.
            return session.start(participant, task, label)  # raises TrialError naming the running trial
        session.study.condition_of(label)  # an unknown label is refused before the settings change too
        # The task sets the scene: its object in the hand in a new start grasp (reset_seq up), its palm orientation.
        cur = self.app.panel.settings
        s = dataclasses.replace(cur, assist=session.assist_for(label), task=task, reset_seq=cur.reset_seq + 1,
                                object_name=TASKS[task].object_name if task in TASKS else cur.object_name)
        before = self._scene_reset_count()
        self.app.apply_settings(s)
        self._save(self.app.panel.settings)
        # The trial logs the settings in force: hand it the message now rather than wait for the bus echo.
        sent = self.publish()
        if sent is not None:
            session.feed_config(sent)
        if task in TASKS:
            state = self._wait_for_scene(task, before)
            if state is not None:  # the session's own robot/state reader may lag this one: it records this scene
                session.feed_state(state)
        slot = session.next_slot(participant)
        index = slot.index if slot is not None and (slot.task, slot.label) == (task, label) else None
        return session.start(participant, task, label, slot_index=index, settings={"console": self.origin})

    def _scene_reset_count(self) -> int | None:
        state = self._state.get(self.cfg.state_fresh_s)
        count = ((state or {}).get("scene") or {}).get("reset_count")
        return count if isinstance(count, int) else None

    def _wait_for_scene(self, task: str, before: int | None) -> dict[str, Any] | None:
        """Wait until the robot reports `task` started anew (its reset counter moved on) and return that state;
        TrialError if it does not; None for a robot that reports no scene."""
        state = self._state.get(self.cfg.state_fresh_s)
        if state is None or "scene" not in state:
            # No robot, or one that does not report its scene (a real hand): nothing to wait for; the trial records
            # what the robot state says it simulates, if anything.
            log.warning("console: the robot does not report its scene; task %s starts without waiting for it", task)
            return None
        deadline = time.monotonic() + self.cfg.scene_wait_s
        why = "no robot state"
        while time.monotonic() < deadline:
            state = self._state.get(self.cfg.state_fresh_s)
            scene = (state or {}).get("scene") or {}
            count = scene.get("reset_count")
            if scene.get("task") == task and isinstance(count, int) and (before is None or count > before) \
                    and not scene.get("pending"):
                return state
            if state is not None:
                why = f"the robot reports task {scene.get('task', '?')!r}" + \
                      (" (its grasps are still loading)" if scene.get("pending") else "")
            time.sleep(0.02)
        raise TrialError(f"the robot did not set up task {task!r} within {self.cfg.scene_wait_s:g} s ({why}): "
                         f"not started; try again in a moment")

    def _mark_trial(self, outcome: str) -> Any:
        session = self._session()
        return session.mark_success() if outcome == "success" else session.mark_failure()

    def _add_participant(self, participant: str) -> list[str]:
        study = self._session().study
        study.add_participant(participant)
        return list(study.config.participants)

    def _next_slot(self, participant: str) -> tuple[str, str] | None:
        slot = self._session().next_slot(participant)
        return None if slot is None else (slot.task, slot.label)

    def _on_trial_event(self, event: dict[str, Any]) -> None:
        self._refresh_trial_panel()
        if event.get("event") == "stop" and self.trial_panel is not None:
            data = event.get("data") or {}
            self.trial_panel.show_message(f"trial {event.get('trial_id')} ended: {data.get('outcome')} "
                                          f"({data.get('end_reason')})")
            slot = self._next_slot(str(event.get("participant")))
            if slot is not None:
                self.trial_panel.suggest(*slot)

    def _refresh_trial_panel(self) -> None:
        if self.trials is None or self.trial_panel is None:
            return
        status = dataclasses.asdict(self.trials.status())
        if status.get("last_result"):
            # The panel shows labels only: with a blinded study the condition stays out of the page.
            status["last_result"] = {k: v for k, v in status["last_result"].items() if k != "condition"}
        self.trial_panel.update(status)

    # ---- loop -----------------------------------------------------------------------------------
    @property
    def url(self) -> str:
        return self.app.url

    def stop(self) -> None:
        self._stop.set()

    def tick(self) -> bool:
        """Draw one frame from the newest fresh messages.

        Returns:
            False (nothing drawn) until there is fresh robot state, else True.
        """
        self.camera_panel.update(self._camera_view.get(self.cfg.camera_view_fresh_s), self.app.panel.settings)
        state = self._state.get(self.cfg.state_fresh_s)
        self._follow_robot_estop(state)
        return self.app.frame(state, self._teleop.get(self.cfg.state_fresh_s),
                              self._action.get(self.cfg.controller_fresh_s))

    def _follow_robot_estop(self, state: dict[str, Any] | None) -> None:
        """The robot has taken our newest settings and still holds an e-stop (set by another publisher, or before this
        console started): show it engaged here and send it, which the robot takes as acknowledged, so one RELEASE
        from this console releases it."""
        safety = (state or {}).get("safety") or {}
        if not safety.get("estop") or self.app.panel.settings.estop:
            return
        with self._pub_lock:
            if self._last_sent_estop:
                return  # a release set on the page and not yet sent
            if safety.get("config_origin") != self.origin or int(safety.get("config_seq", -1)) < self._last_sent_seq:
                return  # the robot has not seen our newest message yet (e.g. a release on its way)
        log.warning("console: the robot holds an e-stop set by %s; showing it engaged here",
                    safety.get("estop_origin") or "another publisher")
        s = dataclasses.replace(self.app.panel.settings, estop=True)
        self.app.apply_settings(s)
        self._save(s)
        self.publish()

    def run(self) -> None:
        """Render at `render_hz` and refresh the node table until stop() (or a signal); then close the page."""
        period = 1.0 / self.cfg.render_hz
        start = time.monotonic()
        next_frame = start
        next_status = start
        next_trial = start
        next_publish = start + 1.0 / self.cfg.config_republish_hz
        log.info("console: open %s in a browser (render %.0f Hz, on_disconnect=%s)", self.url, self.cfg.render_hz,
                 self.cfg.on_disconnect)
        while not self._stop.is_set():
            now = time.monotonic()
            if self.cfg.duration_s and now - start >= self.cfg.duration_s:
                break
            try:
                self.tick()
                if now >= next_status:
                    rows = self._heartbeats.rows(self.cfg.heartbeat_stale_s)
                    self.app.update_status(rows, warning=recording_warning(rows))
                    if self.session_recorder is not None:
                        self.record_panel.show(f"🔴 recording to `{self.session_recorder.stats.path.name}`: "
                                               f"{self.session_recorder.writer.records_written} records")
                    frame = self._glove.get(1.0)
                    self.app.panel.set_replay_position(None if frame is None else frame.get("replay_t_s"))
                    next_status = now + 1.0 / self.cfg.status_hz
                if now >= next_trial:
                    self._refresh_trial_panel()
                    next_trial = now + 1.0 / self.cfg.trial_status_hz
            except Exception:  # noqa: BLE001 - a drawing bug must not stop the e-stop and config from working
                log.exception("console: frame failed")
            if now >= next_publish:
                self.publish()
                next_publish = now + 1.0 / self.cfg.config_republish_hz
            next_frame += period
            delay = next_frame - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_frame = time.monotonic()  # behind: drop frames rather than burst

    def close(self) -> None:
        if self.session_recorder is not None:
            self._stop_session_recording()
        if self.trials is not None:
            self.trials.close()  # before the bus: a running trial is logged as aborted, its recording closed
        for sub in self._subs:  # first, so no bus callback writes to a stopped page
            sub.close()
        self.app.close()


def live_hint(bus: Bus) -> str:
    """What the page says to run for the live input: the device program, joining this rig."""
    from teleop_app.topology import NODE_TABLE

    args = [] if bus.rig == "default" else [f"--rig {bus.rig}"]
    try:
        port = int(str(bus.cfg.listen[0]).rsplit(":", 1)[1])
        if port:
            args.append(f"--base-port {port - NODE_TABLE.index('console')}")
    except (IndexError, ValueError):
        pass
    cmd = " ".join(["python -m teleop_app.glove.example_client --seconds 0", *args])
    return (f"**Live input**: run the device program on this machine: `{cmd}` (or your own, as it does: "
            f"recordings/FORMAT.md). It joins the rig and publishes on glove/live; the input node passes its frames "
            f"to the robot while the source is live.")


def open_study(spec: str) -> Study:
    """The study named (under studies/) or at a path; a missing one is created with the paper's operator tasks."""
    directory = resolve_study_dir(spec)
    if not (directory / STUDY_FILE).is_file():
        name = re.sub(r"[^A-Za-z0-9_\-.+]", "_", directory.name) or "study"
        cfg = StudyConfig(name=name, tasks=list(TASKS), participants=["P01"])
        try:
            Study.create(directory, cfg)
            log.info("console: created study %r at %s (add participants in the trial panel)", name, directory)
        except FileExistsError:
            pass  # another console created it a moment ago
    return Study.load(directory)


def _study_locked(study: Study) -> bool:
    """Whether another process holds the study's trial lock (a trial running elsewhere); does not take it."""
    path = study.dir / LOCK_FILE
    if not path.exists():
        return False
    fd = os.open(path, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)


def _gesture_names() -> list[str]:
    try:
        from teleop_app.glove.scripts import script_names

        return ["task", *script_names()]  # "task": operate on the robot's task (the input node's TASK_SCRIPT)
    except Exception as exc:  # noqa: BLE001 - the picker can live without the list
        log.warning("console: no gesture list (%s)", exc)
        return ["demo"]


def serve(cfg: ConsoleNodeConfig, bus: Bus) -> None:
    """Run a console node until SIGINT/SIGTERM (or duration_s)."""
    node = ConsoleNode(cfg, bus)
    stop_on_signals(node.stop)
    try:
        node.run()
    finally:
        node.close()
