"""The operator's GUI panels: DexGen assist and guidance, input source and replay transport, task/object, e-stop, node status."""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import viser

from web.settings import COMMAND_MOTIONS, FREE_TASK, INPUT_SOURCES, MODES, ConsoleSettings

log = logging.getLogger(__name__)

NO_RECORDING = "(none)"

# Keyboard shortcuts, installed in the page once by an <img onerror> in an HTML element (Viser runs no <script>):
# Space engages the e-stop (never releases it: that takes the button), R resets the scene. Keys typed into a field
# are the field's.
SHORTCUTS: tuple[tuple[str, str], ...] = (("Space", "E-STOP (engage; release with its button)"),
                                          ("R", "Reset the scene (a new start of the task)"))
_KEYS_JS = (
    "if(!window.__dexgenKeys){window.__dexgenKeys=1;"
    "function typing(t){var n=t&&t.tagName;return n==='INPUT'||n==='TEXTAREA'||n==='SELECT'||(t&&t.isContentEditable);}"
    "function b(p,exact){return Array.prototype.find.call(document.querySelectorAll('button'),"
    "function(x){var t=x.textContent.trim();return exact?t===p:t.indexOf(p)===0;});}"
    # A focused button would also be clicked by Space (on key-up): that could release the e-stop, so Space
    # outside a field is ours on both key events.
    "document.addEventListener('keyup',function(e){if((e.key===' '||e.key==='Spacebar')&&!typing(e.target))"
    "{e.preventDefault();e.stopPropagation();}},true);"
    "document.addEventListener('keydown',function(e){if(typing(e.target)||e.ctrlKey||e.metaKey||e.altKey)return;"
    "var k=e.key;if(k===' '||k==='Spacebar'){e.preventDefault();e.stopPropagation();var s=b('E-STOP');if(s)s.click();}"
    "else if(k==='r'||k==='R'){var r=b('Reset',true);if(r)r.click();}},true);}"
)
SHORTCUTS_HTML = (
    '<div id="dexgen-shortcuts" style="font-size:0.8em;color:#555">⌨ '
    + " · ".join(f"<b>{k}</b>: {v}" for k, v in SHORTCUTS)
    + f'<img src="data:," alt="" style="display:none" onerror="{_KEYS_JS}"></div>'
)

@dataclass
class PanelConfig:
    """Choices and ranges of the controls; a value outside a range is clamped and the clamp is shown."""

    guidance_range: tuple[float, float] = (0.0, 10.0)
    ddim_steps_range: tuple[int, int] = (1, 50)
    command_filter_range: tuple[float, float] = (0.0, 0.95)  # the guidance node refuses 1 (the command never moves)
    replay_speed_range: tuple[float, float] = (0.1, 4.0)
    modes: tuple[str, ...] = MODES
    input_sources: tuple[str, ...] = INPUT_SOURCES
    gestures: tuple[str, ...] = ("demo",)
    objects: tuple[str, ...] = ("cube_large",)
    tasks: tuple[str, ...] = (FREE_TASK,)
    # Shown in the Input folder while the source is live: what to run (the application's text).
    live_hint: str = "Live input: run the glove's device program (it publishes the glove frames)."
    # A field counts as being typed into until this long after its last keystroke reached the server: nothing is
    # written into it meanwhile. At 0.4 s the browser test still lost keystrokes 1 run in 3 on a loaded machine.
    settle_s: float = 3.0
    # Each task's object: choosing a task sets it (and picking another object leaves the task: "free").
    task_objects: Mapping[str, str] = dataclasses.field(default_factory=dict)


@dataclass
class RecordingEntry:
    """One file of the recordings folder as the picker shows it; `ok` False for a corrupt or unreadable one."""

    name: str
    ok: bool = True
    status: str = "ok"
    duration_s: float = 0.0
    frames: int = 0
    # A scene recording's task start (`TaskStart.to_dict()`, from its header): picking it starts that task there.
    task_start: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def label(self) -> str:
        if self.ok:
            task = f", task {self.task_start.get('task')}" if self.task_start else ""
            return f"{self.name} ({self.duration_s:.0f} s{task})" if self.duration_s else self.name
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
    clamp("command_filter", *cfg.command_filter_range, float)
    clamp("replay_speed", *cfg.replay_speed_range, float)
    if out.camera_device < 0:
        notes.append(f"camera_device {out.camera_device} < 0: set to 0")
        out.camera_device = 0
    if out.replay_seek_s < 0:
        notes.append(f"replay_seek_s {out.replay_seek_s:g} < 0: clamped to 0")
        out.replay_seek_s = 0.0
    for name, choices in (("mode", cfg.modes), ("input_source", cfg.input_sources),
                          ("command_motion", COMMAND_MOTIONS)):
        if getattr(out, name) not in choices:
            notes.append(f"{name} {getattr(out, name)!r} is not one of {list(choices)}: set to {choices[0]!r}")
            setattr(out, name, choices[0])
    if out.task_start and out.task_start.get("task") != out.task:  # a start belongs to one task
        notes.append(f"the recorded start of task {out.task_start.get('task')!r} does not apply to task "
                     f"{out.task!r}: dropped")
        out.task_start = {}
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
    refused: dict[str, int] = field(default_factory=dict)  # what its Zenoh refused: "<topic> from <role>" -> n
    pid: int = 0


def status_markdown(rows: Sequence[NodeStatusRow]) -> str:
    """The node status table as markdown: short columns that fit the panel's default width, each node's own status
    line under the table (a status is often longer than the whole panel is wide)."""
    lines = ["| node | state | msg/s | beat | age | delay | rej |", "|---|---|---|---|---|---|---|"]
    notes = []
    for r in rows:
        age = "—" if r.age_s is None else f"{r.age_s:.1f}s"
        delay = "—" if r.delay_ms is None else f"{r.delay_ms:.0f}ms"
        state = "**STALE**" if r.stale else "ok"
        lines.append(f"| {r.node} | {state} | {r.in_rate_hz:.0f} | {r.rate_hz:.1f}Hz | {age} | {delay} | {r.rejected} |")
        notes.append(f"- **{r.node}**: {r.status}")
        if r.refused:  # someone without the right role tried: say who, and how often
            notes.append(f"  - <span style='color:#c62828'>Zenoh refused: "
                         f"{', '.join(f'{what} ×{n}' for what, n in sorted(r.refused.items()))}</span>")
    return "\n".join(lines) + "\n\n" + "\n".join(notes)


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
        may_edit: Callable[[int | None], bool] | None = None,
        on_refused: Callable[[int | None], None] | None = None,
        on_estop: Callable[[int | None], None] | None = None,
    ) -> None:
        self.server = server
        self.cfg = cfg
        self._on_change = on_change
        # Console arbitration (web.control): may this tab (Viser client id; None = not a tab) change settings?
        self._may_edit = may_edit or (lambda _client_id: True)
        self._on_refused = on_refused or (lambda _client_id: None)
        self._on_estop = on_estop or (lambda _client_id: None)  # which tab pressed E-STOP (the others are told)
        self._list_recordings = list_recordings
        self._lock = threading.RLock()
        self._syncing = 0
        self._typing: dict[str, threading.Timer] = {}  # fields being typed into: no write-back until they settle
        self._typed: dict[str, dict[str, Any]] = {}  # what the operator last typed into each field (unclamped)
        # The α box's text when the server last wrote it or the operator last committed it, and the α in force it
        # stood for: the box is written only while it still holds that text (no uncommitted typing in it).
        self._alpha_box: tuple[str, float] = ("", math.nan)
        self.replay_position_s: float | None = None  # the replay's position, when one is playing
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
        # The red button only engages (a double click, or Space pressed while the page lags, must never release
        # it); releasing is a separate button, shown while the e-stop is on.
        self.release_button = gui.add_button("Release e-stop", color="orange", visible=False,
                                             hint="Let the hand and arm follow commands again")
        self.estop_banner = gui.add_markdown("")
        self.shortcuts = gui.add_html(SHORTCUTS_HTML)
        self.notice = gui.add_markdown("", visible=False)
        with gui.add_folder("DexGen"):
            self.assist_banner = gui.add_html("")
            self.hold_warning = gui.add_markdown("")
            self.assist = gui.add_checkbox("DexGen assist", s.assist,
                                           hint="On: the hand executes the DexGen-guided action; off: raw teleop")
            # α is committed on Enter or when the box loses focus, never per keystroke: a loaded browser works its
            # keystrokes off late, and committing (or writing back) between them put values in force that the
            # operator never typed (50 then 0.05 ended as α = 10). The form submits on Enter; the page script
            # (ALPHA_COMMIT_JS) submits it on blur.
            with gui.add_form(None) as self.guidance_form:
                self.guidance = gui.add_text("Guidance strength α", _alpha_text(s.guidance_strength),
                                             hint="Type α, then Enter (or leave the box) to apply it")
                self.guidance_in_force = gui.add_html(alpha_in_force_html(s.guidance_strength, c.guidance_range))
            lo, hi = c.ddim_steps_range
            self.ddim_steps = gui.add_number("DDIM steps", s.ddim_steps, min=lo, max=hi, step=1)
            self.mode = gui.add_dropdown("Mode", c.modes, initial_value=s.mode)
            # The guidance target, live: what the command guides DexGen by, and how much it is low-passed.
            self.command_motion = gui.add_dropdown("Command target", COMMAND_MOTIONS, initial_value=s.command_motion,
                                                   hint="inverse_dynamics: the motion the command's targets would "
                                                        "cause (the README's chosen target); fk: the paper's FK offset")
            lo, hi = c.command_filter_range
            self.command_filter = gui.add_number("Command filter", s.command_filter, min=lo, max=hi, step=0.05,
                                                 hint="Low-pass of the command each 0.1 s step (0 = off)")
            self.guidance_settings = gui.add_markdown(guidance_in_force_markdown(None))
        with gui.add_folder("Legend"):
            self.legend = gui.add_html(legend_html)
            self.ghost_sources = gui.add_markdown("")
        with gui.add_folder("Input"):
            self.input_source = gui.add_dropdown("Source", c.input_sources, initial_value=s.input_source)
            gestures = c.gestures if s.gesture in c.gestures else (s.gesture, *c.gestures)
            self.gesture = gui.add_dropdown("Gesture", gestures, initial_value=s.gesture)
            self.recording = gui.add_dropdown("Recording", (NO_RECORDING,), initial_value=NO_RECORDING)
            # Picking the recording already picked changes nothing, so the dropdown fires nothing: this replays it.
            self.replay_again = gui.add_button("Replay again", disabled=True,
                                               hint="Play the picked recording again from its start, as picking it "
                                                    "does (a scene recording restarts its task where it was made)")
            self.refresh = gui.add_button("Rescan recordings/")
            self.recording_status = gui.add_markdown("")
            self.live_status = gui.add_markdown(c.live_hint, visible=s.input_source == "live")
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

        # The E-STOP engages from any tab (safety); every other change needs this tab to hold control (web.control).
        self.estop_button.on_click(lambda e: (self._edit(estop=True), self._on_estop(e.client_id)))
        gated = self._gated
        self.release_button.on_click(gated(lambda _e: self._edit(estop=False)))
        self.assist.on_update(gated(lambda _e: self._edit(assist=bool(self.assist.value))))
        self.guidance.on_update(gated(lambda _e: None))  # a draft: nothing applies, but a read-only tab's is undone
        self.guidance_form.on_submit(gated(lambda _e: self._commit_guidance()))
        self.ddim_steps.on_update(gated(lambda _e: self._edit(ddim_steps=int(round(float(self.ddim_steps.value))))))
        self.mode.on_update(gated(lambda _e: self._edit(mode=str(self.mode.value))))
        self.command_motion.on_update(gated(lambda _e: self._edit(command_motion=str(self.command_motion.value))))
        self.command_filter.on_update(gated(lambda _e: self._edit(command_filter=float(self.command_filter.value))))
        self.input_source.on_update(gated(lambda _e: self._edit(input_source=str(self.input_source.value))))
        self.gesture.on_update(gated(lambda _e: self._edit(gesture=str(self.gesture.value))))
        self.recording.on_update(gated(lambda _e: self._pick_recording(str(self.recording.value))))
        self.replay_again.on_click(gated(lambda _e: self._replay_again()))
        self.refresh.on_click(lambda _e: self.refresh_recordings())
        self.play.on_click(gated(lambda _e: self._edit(replay_playing=True)))
        self.pause.on_click(gated(lambda _e: self._edit(replay_playing=False)))
        self.seek.on_update(gated(lambda _e: self._edit_typed("seek", replay_seek_s=float(self.seek.value),
                                                              replay_seek_seq=self.settings.replay_seek_seq + 1)))
        self.speed.on_update(gated(lambda _e: self._edit(replay_speed=float(self.speed.value))))
        self.loop.on_update(gated(lambda _e: self._edit(replay_loop=bool(self.loop.value))))
        self.task.on_update(gated(lambda _e: self._pick_task(str(self.task.value))))
        self.object.on_update(gated(lambda _e: self._pick_object(str(self.object.value))))
        self.reset.on_click(gated(lambda _e: self._edit(reset_seq=self.settings.reset_seq + 1)))
        self._show(self.settings)

    # ---- changes from the GUI -------------------------------------------------------------------
    def _gated(self, fn: Callable[[Any], None]) -> Callable[[Any], None]:
        """A widget callback that runs only for the tab holding control (or for no tab: the server's own writes);
        a read-only tab's change is undone in the widgets (they are every tab's) and that tab is told."""
        def callback(event: Any) -> None:
            client_id = getattr(event, "client_id", None)
            if self._may_edit(client_id):
                fn(event)
                return
            log.info("console: a change from read-only tab %s refused", client_id)
            with self._lock:
                self._syncing += 1
                try:
                    if self.guidance.value != self._alpha_box[0]:
                        self.guidance.value = self._alpha_box[0]
                finally:
                    self._syncing -= 1
                self._show(self.settings)
            self._on_refused(client_id)
        return callback

    def _edit_typed(self, widget: str, **changes: Any) -> None:
        """A change from a field the operator types into: applied (clamped) at once; the field gets the value in
        force written back only once typing has paused settle_s, and only if it differs from what was typed (a
        clamp, or a change from elsewhere meanwhile), so every tab ends showing the value in force.

        Why the pause: a loaded browser works its keystrokes off late, and a write-back landing between them mixed
        with the typing (typing 50 then 0.05 left "10" in the box, or made "100.05"); at 0.4 s it still did."""
        with self._lock:
            timer = self._typing.pop(widget, None)
            if timer is not None:
                timer.cancel()
            timer = threading.Timer(self.cfg.settle_s, self._settle, args=(widget,))
            timer.daemon = True
            self._typing[widget] = timer
        timer.start()
        with self._lock:
            self._typed[widget] = dict(changes)
        self._edit(**changes)

    def _settle(self, widget: str) -> None:
        with self._lock:
            self._typing.pop(widget, None)
            typed = self._typed.pop(widget, {})
            if any(getattr(self.settings, k) != v for k, v in typed.items()):
                self._show(self.settings)  # clamped, or changed elsewhere meanwhile: show the value in force

    def _commit_guidance(self) -> None:
        """Enter or blur in the α box: the box's text is the operator's α (clamped, with a note, if out of range).
        The box is not written back: it keeps what was typed, and "in force" beside it says what applies."""
        with self._lock:
            text = str(self.guidance.value).strip()
            try:
                value = float(text)
                if not math.isfinite(value):
                    raise ValueError(text)
            except ValueError:
                self.notes = [f"α {text!r} is not a number: α stays {self.settings.guidance_strength:g}"]
                self._show_notes()
                return
            lo, hi = self.cfg.guidance_range
            self._alpha_box = (str(self.guidance.value), min(max(value, lo), hi))
        self._edit(guidance_strength=value)

    def edit(self, client_id: int | None = None, **changes: Any) -> None:
        """Change settings as the operator would (clamped, shown, sent): for panels outside this one. `client_id`:
        the tab the change came from (refused, and that tab told, unless it holds control)."""
        if not self._may_edit(client_id):
            self._on_refused(client_id)
            with self._lock:
                self._show(self.settings)
            return
        self._edit(**changes)

    def _edit(self, **changes: Any) -> None:
        with self._lock:
            if self._syncing:  # a widget moved because apply() moved it: not the operator's doing
                return
            if "task_start" not in changes and (changes.get("task", self.settings.task) != self.settings.task or
                                                changes.get("object_name", self.settings.object_name)
                                                != self.settings.object_name):
                changes["task_start"] = {}  # another task or object by hand: a new start, not the recorded one
            wanted = dataclasses.replace(self.settings, **changes)
            new, notes = clamp_settings(wanted, self.cfg)
            if new == self.settings and not notes:
                return
            self.settings = new
            self.notes = notes
            self._show(new)  # writes clamped values back into the widgets, for every tab
            self._show_notes()
        self._on_change(new)

    def _pick_task(self, task: str) -> None:
        """A task brings its object (the robot then starts it: the object in the hand in a start grasp)."""
        self._edit(task=task, object_name=self.cfg.task_objects.get(task, self.settings.object_name))

    def _pick_object(self, name: str) -> None:
        """Another object than the task's ends the task: the page never shows a task the robot is not running."""
        task = self.settings.task
        if task != FREE_TASK and self.cfg.task_objects.get(task) not in (None, name):
            task = FREE_TASK
        self._edit(object_name=name, task=task)

    def _pick_recording(self, label: str, **again: Any) -> None:
        """Play a recording (a scene recording in its task's recorded start); `again`: the changes that make the
        input and robot nodes start over when nothing else changes (`_replay_again`)."""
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
        if entry.task_start:  # a scene recording: its task, started where the recording's hand meets the object
            start = dict(entry.task_start)
            self._edit(recording=entry.name, input_source="replay", task=str(start.get("task")),
                       object_name=str(start.get("object_name")), task_start=start, **again)
        else:
            self._edit(recording=entry.name, input_source="replay", task_start={}, **again)

    def _replay_again(self) -> None:
        """The picked recording once more, as a fresh pick plays it: from its start (a seek to 0) and, for a scene
        recording, with the robot reset into its recorded start (the input node then replays it from the start)."""
        with self._lock:
            s = self.settings
            entry = self.recordings.get(s.recording)
            if entry is None:  # the button is disabled then; a click that raced that is told why nothing plays
                self.notes = [f"recording {s.recording!r} is not in recordings/: not replayed" if s.recording
                              else "no recording picked: nothing to replay"]
                self._show_notes()
                return
            again = {"replay_seek_s": 0.0, "replay_seek_seq": s.replay_seek_seq + 1}
            if entry.task_start:
                again["reset_seq"] = s.reset_seq + 1
        self._pick_recording(entry.label, **again)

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
                self._show_guidance(s.guidance_strength)
                self.ddim_steps.value = s.ddim_steps
                self.mode.value = s.mode
                self.command_motion.value = s.command_motion
                self.command_filter.value = s.command_filter
                self.input_source.value = s.input_source
                self.live_status.visible = s.input_source == "live"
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
                self.estop_button.label = "E-STOP ON (hand and arm held)" if s.estop else "E-STOP (hold hand and arm)"
                self.release_button.visible = s.estop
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

    def _show_guidance(self, alpha: float) -> None:
        """The in-force line always; the box only when it holds no uncommitted typing and α changed elsewhere."""
        html = alpha_in_force_html(alpha, self.cfg.guidance_range)
        if self.guidance_in_force.content != html:
            self.guidance_in_force.content = html
        text, stood_for = self._alpha_box
        if alpha == stood_for:
            return
        if text and self.guidance.value != text:
            return  # the operator is typing (or left an uncommitted draft): never write into it
        self.guidance.value = _alpha_text(alpha)
        self._alpha_box = (self.guidance.value, alpha)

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
        self.replay_again.disabled = e is None or not e.ok
        bad = [x for x in entries.values() if not x.ok]
        lines = []
        if e is not None:
            lines.append(f"selected: `{e.name}` — {e.status}" + (f", {e.frames} frames" if e.frames else ""))
        if bad:
            lines.append("damaged: " + ", ".join(f"`{x.name}` ({x.status})" for x in bad))
        self.recording_status.content = "\n\n".join(lines) or f"{len(entries)} recordings"
        # The track ends at the duration rounded up to 0.1 s: its end label reads "32", not "31.983333".
        top = math.ceil(e.duration_s * 10.0) / 10.0 if e is not None and e.duration_s > 0 else None
        if top is not None and self.seek.max != top:
            self.seek.max = top
        if "seek" not in self._typing and self.replay_position_s is None:
            self.seek.value = min(max(s.replay_seek_s, self.seek.min), self.seek.max)

    def set_replay_position(self, position_s: float | None) -> None:
        """Where the replay is (from its glove frames): the Seek slider follows it, except while being dragged."""
        with self._lock:
            self.replay_position_s = position_s
            if position_s is None or "seek" in self._typing:
                return
            self._syncing += 1
            try:
                pos = round(min(max(float(position_s), self.seek.min), self.seek.max), 1)
                if self.seek.value != pos:
                    self.seek.value = pos
            finally:
                self._syncing -= 1
            s = self.settings
            play = "playing" if s.replay_playing else "paused"
            text = (f"{play} at {position_s:.1f} s / {self.seek.max:g} s, ×{s.replay_speed:g}, "
                    f"{'loop' if s.replay_loop else 'once'}")
            if self.replay_status.content != text:
                self.replay_status.content = text

    def set_stale_holds(self, total: int, last_minute: int, minute_by_cause: Mapping[str, int] | None = None,
                        causes: Mapping[str, Mapping[str, Any]] | None = None, warn_at: int = 3) -> None:
        """The robot's "no fresh hand command: holding" count; a warning when it keeps happening (warn_at a minute),
        with the count per reason and the late node in the robot's own words (robot/state `safety.stale_causes`)."""
        causes = causes or {}

        def why(code: str) -> str:
            return str((causes.get(code) or {}).get("why") or code)

        if total <= 0:
            text = ""
        elif last_minute >= warn_at:
            lines = [f"- **{n}×** `{c}`: {why(c)}" for c, n in sorted((minute_by_cause or {}).items(),
                                                                       key=lambda x: -x[1])]
            text = (f"⚠️ **The robot held {last_minute}× in the last minute: no fresh hand command** "
                    f"({total} holds in all)" + ("; per reason:\n" + "\n".join(lines) if lines else
                                                 "; the robot reports no reasons (an older robot node)"))
        else:
            per = ", ".join(f"{c} {int((v or {}).get('holds', 0))} (late: {(v or {}).get('late', '?')})"
                            for c, v in sorted(causes.items()))
            text = (f"robot holds for want of a fresh hand command: {total} in all, {last_minute} in the last minute"
                    + (f"; {per}" if per else ""))
        if self.hold_warning.content != text:
            self.hold_warning.content = text

    def set_live_relay(self, frames_per_s: float | None) -> None:
        """The live input's status: what to run while no frames come, that they are relayed (and how fast) while
        they do, instead of "run the device program" beside a working stream (issue 25.7)."""
        if frames_per_s:
            text = (f"🟢 **Live input: relaying the device program's frames** ({frames_per_s:.0f} frames/s); "
                    "the robot follows them")
        else:
            text = self.cfg.live_hint
        if self.live_status.content != text:
            self.live_status.content = text

    def set_guidance_in_force(self, settings: Mapping[str, Any] | None) -> None:
        """The guidance settings the controller's newest action was made with (None: no action lately)."""
        text = guidance_in_force_markdown(settings)
        if self.guidance_settings.content != text:
            self.guidance_settings.content = text

    def set_estop_banner(self, markdown: str) -> None:
        """The e-stop banner (`estop_banner_text`): what the robot reports, not what this console sent."""
        if self.estop_banner.content != markdown:
            self.estop_banner.content = markdown

    def set_ghost_sources(self, markdown: str) -> None:
        """The legend's live line saying where each ghost's data comes from."""
        if self.ghost_sources.content != markdown:
            self.ghost_sources.content = markdown


# Installed once by the in-force line's <img onerror>: the α box commits when it loses focus (Enter submits the form).
ALPHA_COMMIT_JS = (
    "if(!window.__dexgenAlphaCommit){window.__dexgenAlphaCommit=1;"
    "document.addEventListener('focusout',function(e){var t=e.target,f=t&&t.form;"
    "if(f&&t.tagName==='INPUT'&&f.querySelector('#dexgen-alpha-in-force')){f.requestSubmit();}},true);}"
)


def guidance_in_force_markdown(settings: Mapping[str, Any] | None) -> str:
    """One line of the guidance settings in force (controller.model.GuidanceSettings as a map), as the controller
    reports them in its actions."""
    if not settings:
        return "*Guidance in force: no controller action yet*"
    s = settings
    target = (f"inverse-dynamics motion + {s.get('command_squeeze', 0):g} squeeze"
              if s.get("command_motion") == "inverse_dynamics" else f"FK offset from the {s.get('command_reference')}")
    clips = ", ".join(f"{k.removeprefix('command_')} {s[k]:g}" for k in
                      ("command_step_limit_rad", "command_max_offset_m", "command_max_intent_m") if s.get(k))
    return (f"**Guidance in force**: {target}, filter {s.get('command_filter', 0):g}, α {s.get('guidance_strength', 0):g}"
            f", {s.get('ddim_steps')} DDIM steps, {s.get('mode')}, {s.get('precision')}, schedule "
            f"{s.get('guidance_schedule')}/{s.get('guidance_norm')}, horizon {s.get('command_horizon') or 'all'}"
            + (f", {clips}" if clips else "") + f" · checkpoint {s.get('checkpoint') or 'shipped'}")


def _alpha_text(alpha: float) -> str:
    # Enough digits that focusing and leaving the box (a commit of its text) never changes α.
    return f"{alpha:.12g}"


def alpha_in_force_html(alpha: float, alpha_range: tuple[float, float]) -> str:
    """The line beside the α box: the α in force (what the controller is told), whatever the box holds."""
    lo, hi = alpha_range
    return (f'<div style="font-size:0.85em;padding:0 0.6em 0.4em"><span id="dexgen-alpha-in-force" '
            f'data-alpha="{alpha:g}">in force: α = <b>{alpha:g}</b></span> · range {lo:g}–{hi:g}; Enter or leave '
            f'the box to apply<img src="data:," alt="" style="display:none" onerror="{ALPHA_COMMIT_JS}"></div>')


def estop_banner_text(sent_estop: bool, state: Mapping[str, Any] | None) -> str:
    """The e-stop banner from the robot's own report (robot/state `safety`), so a refused or lost e-stop shows."""
    if state is None:
        return "### 🛑 E-STOP sent; the robot is not reporting, so it is not confirmed" if sent_estop else ""
    safety = state.get("safety") or {}
    held = bool(safety.get("estop")) if "estop" in safety else state.get("command_source") == "estop"
    if held:
        if sent_estop:
            return "### 🛑 E-STOP: hand and arm held (robot reports)"
        by = safety.get("estop_origin") or "another publisher"
        return (f"### 🛑 E-STOP: hand and arm held (robot reports; set by {by}). "
                "Press E-STOP, then RELEASE, to release it from here")
    if sent_estop:
        return "### ⚠️ E-STOP sent; the robot does not report it (yet)"
    if safety.get("config") == "none":
        return "### ⏸ Robot holds hand and arm: it has no settings from a console yet"
    return ""


class SessionRecordPanel:
    """A button that records the whole session (every bus topic) and says where; the caller does the recording:
    `on_start()` returns a description of the file, `on_stop()` a summary (either may raise: shown, not fatal)."""

    def __init__(self, server: viser.ViserServer, on_start: Callable[[], str], on_stop: Callable[[], str]) -> None:
        self._on_start, self._on_stop = on_start, on_stop
        self._lock = threading.Lock()
        self.recording = False
        with server.gui.add_folder("Session recording"):
            self.button = server.gui.add_button("Record session", color="red",
                                                hint="Record every bus topic to recordings/ until stopped")
            self.status = server.gui.add_markdown("not recording")
        self.button.on_click(lambda _e: self.toggle())

    def toggle(self) -> None:
        with self._lock:
            try:
                text = self._on_stop() if self.recording else self._on_start()
            except Exception as exc:  # noqa: BLE001 - a full disk or a bad folder is shown, the console goes on
                log.warning("console: session recording: %s", exc)
                self.status.content = f"⚠️ session recording failed: {exc}"
                return
            self.recording = not self.recording
            self.button.label = "Stop recording" if self.recording else "Record session"
            self.status.content = text

    def show(self, text: str) -> None:
        if self.status.content != text:
            self.status.content = text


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
    "ControlPanel", "NO_RECORDING", "NodeStatusRow", "PanelConfig", "RecordingEntry", "SessionRecordPanel",
    "StatusPanel", "clamp_settings", "status_markdown",
]
