"""The operator's GUI panels: DexGen assist and guidance, input source and replay transport, task/object, e-stop, node status."""
from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import viser

log = logging.getLogger(__name__)

MODES: tuple[str, ...] = ("default", "precision_rotation")
INPUT_SOURCES: tuple[str, ...] = ("synthetic", "replay", "camera", "live")
# The paper's operator tasks (docs: DESIGN.md, "Operator tasks").
TASKS: tuple[str, ...] = (
    "free", "reorient_large_palm_up", "reorient_large_palm_down", "reorient_small_palm_up",
    "reorient_small_palm_down", "functional_grasp_normal", "functional_grasp_horizontal", "regrasp_ball",
    "regrasp_cylinder", "screwdriver_reorient", "screwdriver_regrasp", "screwdriver_align", "screwdriver_use",
    "syringe_reorient", "syringe_regrasp", "syringe_use",
)
NO_RECORDING = "(none)"

# app_config's own fields; everything else of ConsoleSettings travels in its `extra` map.
_CORE_FIELDS = ("assist", "guidance_strength", "ddim_steps", "mode", "input_source", "object_name", "estop")


@dataclass
class ConsoleSettings:
    """Everything the operator sets; `app_config_fields()` is the app_config message (core fields + `extra`)."""

    assist: bool = False
    guidance_strength: float = 0.05  # the best α of `dexgen eval noisy` (MODEL_CARD.md)
    ddim_steps: int = 10
    mode: str = "default"
    input_source: str = "synthetic"
    object_name: str = "cube_large"
    estop: bool = False
    gesture: str = "demo"
    recording: str = ""
    replay_playing: bool = True
    replay_speed: float = 1.0
    replay_loop: bool = True
    replay_seek_s: float = 0.0
    # Counters, not flags: a consumer acts when the number changes, so a repeated seek or reset is not lost.
    replay_seek_seq: int = 0
    task: str = "free"
    reset_seq: int = 0
    camera_device: int = 0  # input_source "camera": this camera index, unless camera_video names a file
    camera_video: str = ""
    camera_mirror: bool = False  # a left hand drives the right robot hand
    # Clutch: the operator's wrist moves the arm only while engaged; re-engaging re-anchors (no jump).
    clutch_engaged: bool = True
    fingers_paused: bool = False  # the hand holds its last targets while the wrist (if engaged) still drives

    def app_config_fields(self, origin: str = "") -> dict[str, Any]:
        """Fields for bus.publisher(APP_CONFIG).publish(**fields); `origin` lets a console skip its own echo."""
        d = dataclasses.asdict(self)
        extra = {k: v for k, v in d.items() if k not in _CORE_FIELDS}
        if origin:
            extra["origin"] = origin
        return {**{k: d[k] for k in _CORE_FIELDS}, "extra": extra}

    @classmethod
    def from_app_config(cls, msg: Mapping[str, Any], base: ConsoleSettings | None = None) -> ConsoleSettings:
        """Settings from a received app_config; extra fields it lacks (or of the wrong type) keep `base`'s values."""
        out = dataclasses.replace(base or cls())
        merged = {**{k: msg[k] for k in _CORE_FIELDS if k in msg}, **dict(msg.get("extra") or {})}
        for f in dataclasses.fields(cls):
            if f.name not in merged:
                continue
            v, cur = merged[f.name], getattr(out, f.name)
            if isinstance(cur, bool):
                ok = isinstance(v, bool)
            elif isinstance(cur, (int, float)):
                ok = isinstance(v, (int, float)) and not isinstance(v, bool)
                v = type(cur)(v) if ok else v
            else:
                ok = isinstance(v, str)
            if ok:
                setattr(out, f.name, v)
        return out


@dataclass
class PanelConfig:
    """Choices and ranges of the controls; a value outside a range is clamped and the clamp is shown."""

    guidance_range: tuple[float, float] = (0.0, 10.0)
    ddim_steps_range: tuple[int, int] = (1, 50)
    replay_speed_range: tuple[float, float] = (0.1, 4.0)
    modes: tuple[str, ...] = MODES
    input_sources: tuple[str, ...] = INPUT_SOURCES
    gestures: tuple[str, ...] = ("demo",)
    objects: tuple[str, ...] = ("cube_large",)
    tasks: tuple[str, ...] = TASKS


@dataclass
class RecordingEntry:
    """One file of the recordings folder as the picker shows it; `ok` False for a corrupt or unreadable one."""

    name: str
    ok: bool = True
    status: str = "ok"
    duration_s: float = 0.0
    frames: int = 0

    @property
    def label(self) -> str:
        if self.ok:
            return f"{self.name} ({self.duration_s:.0f} s)" if self.duration_s else self.name
        return f"{self.name} [{self.status}]"


def clamp_settings(s: ConsoleSettings, cfg: PanelConfig) -> tuple[ConsoleSettings, list[str]]:
    """Clamp numbers into their ranges and replace unknown choices; returns the result and one note per change."""
    out = dataclasses.replace(s)
    notes: list[str] = []

    def clamp(name: str, lo: float, hi: float, cast: type) -> None:
        v = getattr(out, name)
        c = cast(min(max(v, lo), hi))
        if c != v:
            notes.append(f"{name} {v:g} is out of range [{lo:g}, {hi:g}]: clamped to {c:g}")
            setattr(out, name, c)

    clamp("guidance_strength", *cfg.guidance_range, float)
    clamp("ddim_steps", *cfg.ddim_steps_range, int)
    clamp("replay_speed", *cfg.replay_speed_range, float)
    if out.camera_device < 0:
        notes.append(f"camera_device {out.camera_device} < 0: set to 0")
        out.camera_device = 0
    if out.replay_seek_s < 0:
        notes.append(f"replay_seek_s {out.replay_seek_s:g} < 0: clamped to 0")
        out.replay_seek_s = 0.0
    for name, choices in (("mode", cfg.modes), ("input_source", cfg.input_sources)):
        if getattr(out, name) not in choices:
            notes.append(f"{name} {getattr(out, name)!r} is not one of {list(choices)}: set to {choices[0]!r}")
            setattr(out, name, choices[0])
    return out, notes


@dataclass
class NodeStatusRow:
    """One node's line of the status table, from its heartbeats."""

    node: str
    status: str = "not seen"
    rate_hz: float = 0.0  # heartbeat rate the node announces
    in_rate_hz: float = 0.0  # messages/s it accepted, from its counters between two heartbeats
    age_s: float | None = None  # since its last heartbeat arrived
    delay_ms: float | None = None  # arrival minus the heartbeat's t_s (clock offset + transport)
    stale: bool = True
    rejected: int = 0
    pid: int = 0


def status_markdown(rows: Sequence[NodeStatusRow]) -> str:
    """The node status table as markdown."""
    lines = ["| node | status | in msg/s | heartbeat | age | delay | rejected |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        age = "—" if r.age_s is None else f"{r.age_s:.1f} s"
        delay = "—" if r.delay_ms is None else f"{r.delay_ms:.0f} ms"
        state = f"**STALE** ({r.status})" if r.stale else r.status
        lines.append(f"| {r.node} | {state} | {r.in_rate_hz:.0f} | {r.rate_hz:.1f} Hz | {age} | {delay} | {r.rejected} |")
    return "\n".join(lines)


class ControlPanel:
    """Builds the operator controls on a Viser server; every change calls `on_change(settings)` once, clamped.

    `apply(settings)` shows settings received from the bus (another tab, another console) without calling
    `on_change`, so a console never re-publishes what it was just told.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        cfg: PanelConfig,
        on_change: Callable[[ConsoleSettings], None],
        list_recordings: Callable[[], list[RecordingEntry]] = lambda: [],
        initial: ConsoleSettings | None = None,
        legend_html: str = "",
    ) -> None:
        self.server = server
        self.cfg = cfg
        self._on_change = on_change
        self._list_recordings = list_recordings
        self._lock = threading.RLock()
        self._syncing = 0
        self.settings, notes = clamp_settings(initial or ConsoleSettings(), cfg)
        self.notes: list[str] = list(notes)
        self.recordings: dict[str, RecordingEntry] = {}
        self._build(legend_html)
        self.refresh_recordings()
        self._show_notes()

    # ---- layout ---------------------------------------------------------------------------------
    def _build(self, legend_html: str) -> None:
        gui, s, c = self.server.gui, self.settings, self.cfg
        # The e-stop sits above everything, red, so it is the first thing the operator's eye finds.
        self.estop_button = gui.add_button("E-STOP (hold hand and arm)", color="red", icon=None,
                                           hint="Hold the hand and arm where they are")
        self.estop_banner = gui.add_markdown("")
        self.notice = gui.add_markdown("", visible=False)
        with gui.add_folder("DexGen"):
            self.assist_banner = gui.add_html("")
            self.assist = gui.add_checkbox("DexGen assist", s.assist,
                                           hint="On: the hand executes the DexGen-guided action; off: raw teleop")
            lo, hi = c.guidance_range
            self.guidance = gui.add_number("Guidance strength α", s.guidance_strength, min=lo, max=hi, step=0.01)
            lo, hi = c.ddim_steps_range
            self.ddim_steps = gui.add_number("DDIM steps", s.ddim_steps, min=lo, max=hi, step=1)
            self.mode = gui.add_dropdown("Mode", c.modes, initial_value=s.mode)
        with gui.add_folder("Legend"):
            self.legend = gui.add_html(legend_html)
            self.ghost_sources = gui.add_markdown("")
        with gui.add_folder("Input"):
            self.input_source = gui.add_dropdown("Source", c.input_sources, initial_value=s.input_source)
            gestures = c.gestures if s.gesture in c.gestures else (s.gesture, *c.gestures)
            self.gesture = gui.add_dropdown("Gesture", gestures, initial_value=s.gesture)
            self.recording = gui.add_dropdown("Recording", (NO_RECORDING,), initial_value=NO_RECORDING)
            self.refresh = gui.add_button("Rescan recordings/")
            self.recording_status = gui.add_markdown("")
        with gui.add_folder("Replay"):
            self.play = gui.add_button("Play")
            self.pause = gui.add_button("Pause")
            self.seek = gui.add_slider("Seek (s)", min=0.0, max=60.0, step=0.1, initial_value=s.replay_seek_s)
            lo, hi = c.replay_speed_range
            self.speed = gui.add_number("Speed", s.replay_speed, min=lo, max=hi, step=0.1)
            self.loop = gui.add_checkbox("Loop", s.replay_loop)
            self.replay_status = gui.add_markdown("")
        with gui.add_folder("Task"):
            self.task = gui.add_dropdown("Task", c.tasks, initial_value=s.task if s.task in c.tasks else c.tasks[0])
            objects = c.objects if s.object_name in c.objects else (s.object_name, *c.objects)
            self.object = gui.add_dropdown("Object", objects, initial_value=s.object_name)
            self.reset = gui.add_button("Reset")

        self.estop_button.on_click(lambda _e: self._edit(estop=not self.settings.estop))
        self.assist.on_update(lambda _e: self._edit(assist=bool(self.assist.value)))
        self.guidance.on_update(lambda _e: self._edit(guidance_strength=float(self.guidance.value)))
        self.ddim_steps.on_update(lambda _e: self._edit(ddim_steps=int(round(float(self.ddim_steps.value)))))
        self.mode.on_update(lambda _e: self._edit(mode=str(self.mode.value)))
        self.input_source.on_update(lambda _e: self._edit(input_source=str(self.input_source.value)))
        self.gesture.on_update(lambda _e: self._edit(gesture=str(self.gesture.value)))
        self.recording.on_update(lambda _e: self._pick_recording(str(self.recording.value)))
        self.refresh.on_click(lambda _e: self.refresh_recordings())
        self.play.on_click(lambda _e: self._edit(replay_playing=True))
        self.pause.on_click(lambda _e: self._edit(replay_playing=False))
        self.seek.on_update(lambda _e: self._edit(replay_seek_s=float(self.seek.value),
                                                  replay_seek_seq=self.settings.replay_seek_seq + 1))
        self.speed.on_update(lambda _e: self._edit(replay_speed=float(self.speed.value)))
        self.loop.on_update(lambda _e: self._edit(replay_loop=bool(self.loop.value)))
        self.task.on_update(lambda _e: self._edit(task=str(self.task.value)))
        self.object.on_update(lambda _e: self._edit(object_name=str(self.object.value)))
        self.reset.on_click(lambda _e: self._edit(reset_seq=self.settings.reset_seq + 1))
        self._show(self.settings)

    # ---- changes from the GUI -------------------------------------------------------------------
    def edit(self, **changes: Any) -> None:
        """Change settings as the operator would (clamped, shown, sent): for panels outside this one."""
        self._edit(**changes)

    def _edit(self, **changes: Any) -> None:
        with self._lock:
            if self._syncing:  # a widget moved because apply() moved it: not the operator's doing
                return
            wanted = dataclasses.replace(self.settings, **changes)
            new, notes = clamp_settings(wanted, self.cfg)
            if new == self.settings and not notes:
                return
            self.settings = new
            self.notes = notes
            self._show(new)  # writes clamped values back into the widgets, for every tab
            self._show_notes()
        self._on_change(new)

    def _pick_recording(self, label: str) -> None:
        with self._lock:
            if self._syncing:
                return
            if label == NO_RECORDING:
                self._edit(recording="")
                return
            entry = self._entry_by_label(label)
            if entry is None or not entry.ok:
                # A damaged file is listed (so the operator sees it) but never sent to the input node.
                why = "is not in recordings/" if entry is None else entry.status
                self.notes = [f"recording {label!r} {why}: not selected"]
                self._show_notes()
                self._show(self.settings)
                return
        self._edit(recording=entry.name, input_source="replay")

    def _entry_by_label(self, label: str) -> RecordingEntry | None:
        return next((e for e in self.recordings.values() if e.label == label), None)

    # ---- changes from outside -------------------------------------------------------------------
    def apply(self, settings: ConsoleSettings) -> None:
        """Show settings received from the bus; no on_change call."""
        with self._lock:
            new, notes = clamp_settings(settings, self.cfg)
            if notes:
                self.notes = [f"received: {n}" for n in notes]
                self._show_notes()
            if new == self.settings:
                return
            self.settings = new
            self._show(new)

    def refresh_recordings(self) -> None:
        """Rescan the recordings folder (the picker lists damaged files too, marked)."""
        try:
            entries = self._list_recordings()
        except Exception as exc:  # noqa: BLE001 - a broken folder must not take the console down
            log.warning("console: listing recordings failed: %s", exc)
            entries = []
            self.notes = [f"listing recordings failed: {exc}"]
            self._show_notes()
        with self._lock:
            self.recordings = {e.name: e for e in entries}
            self._show(self.settings)

    def _show_notes(self) -> None:
        self.notice.content = "\n".join(f"⚠️ {n}" for n in self.notes)
        self.notice.visible = bool(self.notes)

    def _show(self, s: ConsoleSettings) -> None:
        """Put settings into the widgets; value writes fire update callbacks, which `_syncing` turns into no-ops."""
        with self._lock:
            self._syncing += 1
            try:
                self.assist.value = s.assist
                self.guidance.value = s.guidance_strength
                self.ddim_steps.value = s.ddim_steps
                self.mode.value = s.mode
                self.input_source.value = s.input_source
                if s.gesture not in self.gesture.options:
                    self.gesture.options = (s.gesture, *self.gesture.options)
                self.gesture.value = s.gesture
                self._show_recordings(s)
                self.speed.value = s.replay_speed
                self.loop.value = s.replay_loop
                if s.task in self.task.options:
                    self.task.value = s.task
                if s.object_name not in self.object.options:
                    self.object.options = (s.object_name, *self.object.options)
                self.object.value = s.object_name
                self.estop_button.label = "RELEASE E-STOP" if s.estop else "E-STOP (hold hand and arm)"
                self.estop_button.color = "orange" if s.estop else "red"
                self.estop_banner.content = "### 🛑 E-STOP: hand and arm held" if s.estop else ""
                on = s.assist
                self.assist_banner.content = (
                    '<div id="dexgen-assist-banner" style="font-size:1.3em;font-weight:bold;padding:4px 8px;'
                    f'border-radius:4px;color:white;background:{"#1e6eff" if on else "#777"}">'
                    f'DexGen assist {"ON" if on else "OFF"}</div>')
                play = "playing" if s.replay_playing else "paused"
                self.replay_status.content = (f"{play}, ×{s.replay_speed:g}, {'loop' if s.replay_loop else 'once'}"
                                              if s.input_source == "replay" else "(replay only)")
            finally:
                self._syncing -= 1

    def _show_recordings(self, s: ConsoleSettings) -> None:
        entries = dict(self.recordings)
        if s.recording and s.recording not in entries:
            entries[s.recording] = RecordingEntry(s.recording, ok=False, status="missing")
        options = (NO_RECORDING, *(e.label for e in entries.values()))
        if tuple(self.recording.options) != options:
            self.recording.options = options
        current = entries[s.recording].label if s.recording else NO_RECORDING
        self.recording.value = current
        e = entries.get(s.recording)
        bad = [x for x in entries.values() if not x.ok]
        lines = []
        if e is not None:
            lines.append(f"selected: `{e.name}` — {e.status}" + (f", {e.frames} frames" if e.frames else ""))
        if bad:
            lines.append("damaged: " + ", ".join(f"`{x.name}` ({x.status})" for x in bad))
        self.recording_status.content = "\n\n".join(lines) or f"{len(entries)} recordings"
        if e is not None and e.duration_s > 0 and self.seek.max != e.duration_s:
            self.seek.max = float(e.duration_s)
        self.seek.value = min(max(s.replay_seek_s, self.seek.min), self.seek.max)

    def set_ghost_sources(self, markdown: str) -> None:
        """The legend's live line saying where each ghost's data comes from."""
        if self.ghost_sources.content != markdown:
            self.ghost_sources.content = markdown


class StatusPanel:
    """A markdown table of every node's heartbeat: rate, age, delay, stale, rejected-message count."""

    def __init__(self, server: viser.ViserServer, label: str = "Nodes") -> None:
        with server.gui.add_folder(label):
            self.table = server.gui.add_markdown("waiting for heartbeats…")
            self.line = server.gui.add_markdown("")

    def update(self, rows: Sequence[NodeStatusRow], line: str = "") -> None:
        md = status_markdown(rows)
        if self.table.content != md:
            self.table.content = md
        if self.line.content != line:
            self.line.content = line


__all__ = [
    "ConsoleSettings", "ControlPanel", "INPUT_SOURCES", "MODES", "NO_RECORDING", "NodeStatusRow", "PanelConfig",
    "RecordingEntry", "StatusPanel", "TASKS", "clamp_settings", "status_markdown",
]
