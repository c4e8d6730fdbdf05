"""Console node: serves the web console (`web.ConsoleApp`) from the bus's newest state, commands and actions, publishes the operator's settings as app_config, and runs the study's trials."""
from __future__ import annotations

import dataclasses
import html
import logging
import os
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.world import OBJECTS, SceneConfig, build_scene
from teleop_app.bus import Bus, keys
from teleop_app.bus.node import ZENOH_LINKS
from teleop_app.glove.scripts import script_names
from teleop_app.glove_sources import console_sources
from teleop_app.nodes.console_settings import SettingsStore
from teleop_app.nodes.console_trials import ConsoleTrials
from teleop_app.nodes.lifecycle import lower_priority, run_until_stopped
from teleop_app.nodes.recorder import RecorderNode, RecorderNodeConfig
from teleop_app.nodes.render_pacing import RenderPacer
from teleop_app.recording import DEFAULT_RECORDINGS_ROOT
from teleop_app.recording.catalog import list_recordings
from teleop_app.tasks.catalog import TASKS
from teleop_app.topology import NODE_TABLE
from teleop_app.trials import TrialSession
from web import ConsoleApp, ConsoleAppConfig, ConsoleSettings, NodeStatusRow, PanelConfig, TrialPanel
from web.access import is_loopback, load_or_create_token, new_token
from web.camera_panel import CameraPanel
from web.control import ControlConfig
from web.panels import SessionRecordPanel
from web.settings import FREE_TASK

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
    # While the console waits for a CPU (a loaded machine) it draws fewer frames, down to this many per second, so
    # the nodes on the hand command's path keep its deadline (teleop_app/nodes/render_pacing.py)
    render_min_hz: float = 5.0
    # CPU priority this many steps below the command path's (0 = the same). Off by default: it keeps the command's
    # deadline under load too, but makes the page's E-STOP 200-300 ms slower (docs/benchmarks.md, "Holds under load").
    nice: int = 0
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
    # One tab at a time controls the settings, the others are read-only until they take control (web.control);
    # false: every tab edits, last writer wins.
    arbitrate_tabs: bool = True
    settings: ConsoleSettings = field(default_factory=ConsoleSettings)


def zenoh_refusals_of(counters: dict[str, Any]) -> dict[str, int]:
    """What a node's Zenoh refused, from its heartbeat counters: "<topic> from <role>" -> messages, "link: <reason>"
    -> links (`teleop_app.bus.zenoh_refusals`)."""
    out: dict[str, int] = {}
    for topic, c in counters.items():
        if not isinstance(c, dict):
            continue
        if topic == ZENOH_LINKS:
            out.update({f"link: {r}": int(n) for r, n in (c.get("refused") or {}).items()})
        else:
            out.update({f"{topic} from {role}": int(n) for role, n in (c.get("zenoh_refused") or {}).items()})
    return out


class HeartbeatTracker:
    """Newest heartbeat per node, its arrival time, and the accepted-message rate between the last two."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._nodes: dict[str, dict[str, Any]] = {}

    def on_heartbeat(self, msg: dict[str, Any]) -> None:
        now_mono, now_wall = time.monotonic(), time.time()
        counters = msg.get("counters") or {}
        accepted = sum(int(c.get("accepted", 0)) for c in counters.values() if isinstance(c, dict))
        rejected = sum(int(c.get("rejected_total", 0)) for c in counters.values() if isinstance(c, dict))
        refused = zenoh_refusals_of(counters)
        with self._lock:
            prev = self._nodes.get(msg["node"])
            rate = 0.0
            if prev is not None and now_mono > prev["arrival"] and accepted >= prev["accepted"]:
                rate = (accepted - prev["accepted"]) / (now_mono - prev["arrival"])
            self._nodes[msg["node"]] = dict(msg=msg, arrival=now_mono, accepted=accepted, rejected=rejected,
                                            refused=refused, in_rate=rate, delay_ms=(now_wall - float(msg["t_s"])) * 1e3)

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
                rejected=n["rejected"], refused=n["refused"], pid=int(n["msg"]["pid"])))
        return rows


class FrameRate:
    """Glove frames per second from the newest frame's seq between two looks (None: no fresh frame)."""

    def __init__(self) -> None:
        self._last: tuple[float, int] | None = None
        self.rate: float | None = None

    def update(self, frame: dict[str, Any] | None, now_s: float) -> float | None:
        if frame is None or not isinstance(frame.get("seq"), int):
            self._last, self.rate = None, None
            return None
        seq = int(frame["seq"])
        if self._last is not None and now_s > self._last[0] and seq >= self._last[1]:
            self.rate = (seq - self._last[1]) / (now_s - self._last[0])
        self._last = (now_s, seq)
        return self.rate


def _access_token(cfg: ConsoleNodeConfig) -> str | None:
    """The console's access token by cfg.access_token (auto | on | off)."""
    if cfg.access_token not in ("auto", "on", "off"):
        raise ValueError(f"access_token must be auto, on or off, got {cfg.access_token!r}")
    if cfg.access_token == "off" or (cfg.access_token == "auto" and is_loopback(cfg.host)):
        return None
    return load_or_create_token(cfg.token_file) if cfg.token_file else new_token()


def recording_warning(rows: list[NodeStatusRow]) -> str:
    """A warning for the page when a recorder that was recording has gone silent or says it cannot write ("" else)."""
    rec = next((r for r in rows if r.node == "recorder"), None)
    if rec is not None and not rec.stale and rec.status.startswith("error"):
        # Red on the page (viser renders inline HTML); the status is a peer's text, so it is escaped.
        return f'<span style="color:red">🔴 **Recording failing**: {html.escape(rec.status)}</span>'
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
        if cfg.render_hz <= 0 or cfg.config_republish_hz <= 0 or not 0 < cfg.render_min_hz <= cfg.render_hz:
            raise ValueError("render_hz and config_republish_hz must be > 0, render_min_hz in (0, render_hz]")
        if not 0 <= cfg.nice <= 19:
            raise ValueError(f"nice must be in 0..19 (steps below the command path's priority), got {cfg.nice}")
        self.cfg = cfg
        self.bus = bus
        self.origin = f"console:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        self._stop = threading.Event()
        self.publish_lock = threading.Lock()
        self._state = bus.latest(keys.ROBOT_STATE)
        self._teleop = bus.latest(keys.TELEOP_COMMAND)
        self._action = bus.latest(keys.CONTROLLER_ACTION)
        self._glove = bus.latest(keys.GLOVE_FRAME)  # a replay's position (replay_t_s) for the Seek slider
        self._camera_view = bus.latest(keys.CAMERA_VIEW)
        self.config_pub = bus.publisher(keys.APP_CONFIG)  # BLOCK: a lost e-stop is not an option
        self._heartbeats = HeartbeatTracker()
        self._live_rate = FrameRate()
        self._other_consoles: dict[str, float] = {}  # origin -> when its app_config last arrived
        self._had_clients = False
        self.published = 0
        self._last_sent_seq = -1
        self._last_sent_estop = False
        root = Path(cfg.recordings_root) if cfg.recordings_root else DEFAULT_RECORDINGS_ROOT
        gestures = _gesture_names()
        self.settings_store = SettingsStore(cfg.state_file, cfg.restore_within_s, cfg.settings)
        initial = self.settings_store.initial(bus, cfg.adopt_wait_s)
        panel = PanelConfig(gestures=tuple(gestures), objects=tuple(OBJECTS), tasks=(FREE_TASK, *TASKS),
                            input_sources=console_sources(),
                            task_objects={name: t.object_name for name, t in TASKS.items()})
        panel.live_hint = live_hint(bus)
        app_cfg = ConsoleAppConfig(host=cfg.host, port=cfg.port, panel=panel, token=_access_token(cfg),
                                   hosts=tuple(cfg.hosts), control=ControlConfig(enabled=cfg.arbitrate_tabs))
        self.app = ConsoleApp(
            app_cfg, self._model_for, self._on_settings, object_name=cfg.object_name,
            list_recordings=lambda: list_recordings(root), initial_settings=initial,
            on_clients_changed=self.on_tab_count,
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
        self.trial_controls = ConsoleTrials(self.app, bus, self._state, self.publish, self._save, self.origin,
                                            cfg.scene_wait_s, cfg.state_fresh_s)
        if cfg.study:
            self.trial_controls.open(cfg.study)
        if self.trial_panel is not None:
            self.trial_panel.may_act = self.app.control.may_edit  # trials change settings too: control needed
        self.render_pacer = RenderPacer(cfg.render_hz, cfg.render_min_hz)
        bus.start_heartbeat(cfg.heartbeat_hz, status=self._status)
        self.publish()

    # ---- settings -------------------------------------------------------------------------------
    @property
    def trials(self) -> TrialSession | None:
        """The open study's trial session (None without a study)."""
        return self.trial_controls.session

    @property
    def trial_panel(self) -> TrialPanel | None:
        return self.trial_controls.panel

    def _save(self, s: ConsoleSettings) -> None:
        self.settings_store.save(s)

    def publish(self) -> dict[str, Any] | None:
        """Send the current settings as app_config (None if it could not be sent: counted and logged by the bus)."""
        with self.publish_lock:
            # Read under the lock: a republish that read the settings before a release and sent after it would
            # engage the e-stop again.
            s = self.app.panel.settings
            msg = self.config_pub.publish(**s.app_config_fields(self.origin))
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
        origin = str((msg.get("extra") or {}).get("origin") or "")
        if origin == self.origin:
            return  # our own message coming back
        if origin.startswith("console:"):
            with self.publish_lock:
                self._other_consoles[origin] = time.monotonic()  # another console: every tab is told
        s = ConsoleSettings.from_app_config(msg, base=self.app.panel.settings)
        self.app.apply_settings(s)
        self._save(self.app.panel.settings)

    def other_consoles(self) -> list[str]:
        """Consoles other than this one heard on app/config lately (they republish every second while running)."""
        now = time.monotonic()
        with self.publish_lock:
            return sorted(o for o, t in self._other_consoles.items() if now - t <= self.cfg.heartbeat_stale_s)

    def on_tab_count(self, n: int) -> None:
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
        busy = " (fewer frames: the CPU is busy)" if self.render_pacer.throttled else ""
        return f"ok, {self.app.clients} tab(s) ({self.app.control.summary()}), {self.app.fps:.0f} fps{busy}{trial}"

    # ---- session recording ----------------------------------------------------------------------
    def _start_session_recording(self) -> str:
        # The settings in force go first, so the recording alone replays the session as it was run.
        action = self._action.get(self.cfg.controller_fresh_s)
        rec = RecorderNode(RecorderNodeConfig(root=str(self._recordings_root), heartbeat_hz=0.0), self.bus,
                           head=[(keys.APP_CONFIG, self.publish())],
                           header_meta={"guidance": None if action is None else action.get("guidance")})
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
        self.follow_robot_estop(state)
        return self.app.frame(state, self._teleop.get(self.cfg.state_fresh_s),
                              self._action.get(self.cfg.controller_fresh_s))

    def follow_robot_estop(self, state: dict[str, Any] | None) -> None:
        """The robot has taken our newest settings and still holds an e-stop (set by another publisher, or before this
        console started): show it engaged here and send it, which the robot takes as acknowledged, so one RELEASE
        from this console releases it."""
        safety = (state or {}).get("safety") or {}
        if not safety.get("estop") or self.app.panel.settings.estop:
            return
        with self.publish_lock:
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
        """Render at `render_hz` (fewer frames while the CPU is busy, `render_pacer`) and refresh the node table
        until stop() (or a signal); then close the page."""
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
                    self.app.control.set_other_consoles(self.other_consoles())
                    self.app.update_status(rows, warning=recording_warning(rows))
                    if self.session_recorder is not None:
                        self.record_panel.show(f"🔴 recording to `{self.session_recorder.stats.path.name}`: "
                                               f"{self.session_recorder.writer.records_written} records")
                    frame = self._glove.get(1.0)
                    self.app.panel.set_replay_position(None if frame is None else frame.get("replay_t_s"))
                    action = self._action.get(self.cfg.controller_fresh_s)
                    self.app.panel.set_guidance_in_force(None if action is None else action.get("guidance"))
                    self.app.panel.set_live_relay(self._live_rate.update(frame, time.monotonic())
                                                  if self.app.panel.settings.input_source == "live" else None)
                    next_status = now + 1.0 / self.cfg.status_hz
                if now >= next_trial:
                    self.trial_controls.refresh_panel()
                    next_trial = now + 1.0 / self.cfg.trial_status_hz
            except Exception:  # noqa: BLE001 - a drawing bug must not stop the e-stop and config from working
                log.exception("console: frame failed")
            if now >= next_publish:
                self.publish()
                next_publish = now + 1.0 / self.cfg.config_republish_hz
            self.render_pacer.update()
            next_frame += self.render_pacer.period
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


def _gesture_names() -> list[str]:
    try:

        return ["task", *script_names()]  # "task": operate on the robot's task (the input node's TASK_SCRIPT)
    except Exception as exc:  # noqa: BLE001 - the picker can live without the list
        log.warning("console: no gesture list (%s)", exc)
        return ["demo"]


def serve(cfg: ConsoleNodeConfig, bus: Bus) -> None:
    """Run a console node until SIGINT/SIGTERM (or duration_s)."""
    node = ConsoleNode(cfg, bus)  # checks the config (nice among it) first
    lower_priority(cfg.nice)
    run_until_stopped(node)
