"""The user-study trial panel: participant, condition label, task, familiarization timer, start/stop, marks, notes and status, calling back into a trial runner it does not know."""
from __future__ import annotations

import html
import logging
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import viser

log = logging.getLogger(__name__)

STATUS_ID = "dexgen-trial-status"
MESSAGE_ID = "dexgen-trial-message"


@dataclass
class TrialChoices:
    """What the panel offers: the study's participants, condition labels (A/B when blinded) and tasks."""

    study: str
    participants: tuple[str, ...]
    labels: tuple[str, ...]
    tasks: tuple[str, ...]
    blinded: bool = False
    familiarization_s: float = 1800.0


@dataclass
class TrialCallbacks:
    """The trial runner behind the panel; a callback that refuses raises, and the panel shows its message."""

    start: Callable[[str, str, str], str]  # (participant, task, label) -> trial id
    stop: Callable[[], Any]
    mark: Callable[[str], Any]  # "success" | "failure"
    note: Callable[[str], Any]
    familiarize: Callable[[str, str], float]  # (participant, label) -> its length in s
    stop_familiarization: Callable[[], Any]
    add_participant: Callable[[str], Sequence[str]] | None = None  # -> the new participant list
    next_slot: Callable[[str], tuple[str, str] | None] | None = None  # participant -> (task, label) due next


def _clock(s: float) -> str:
    s = max(float(s), 0.0)
    return f"{int(s // 60)}:{int(s % 60):02d}" if s >= 60 else f"{s:.1f} s"


def status_html(status: Mapping[str, Any]) -> str:
    """One status box from a trial status map (state, elapsed_s, remaining_s, time_to_fall_s, last_result, ...)."""
    state = str(status.get("state", "idle"))
    esc = html.escape
    if state == "running":
        fall = status.get("time_to_fall_s")
        lines = [
            f"<b>RUNNING</b> {esc(str(status.get('trial_id', '')))}",
            f"{esc(str(status.get('participant', '')))} · {esc(str(status.get('task', '')))} · condition "
            f"{esc(str(status.get('label', '')))}",
            f"elapsed {_clock(status.get('elapsed_s', 0.0))} of {_clock(status.get('episode_length_s', 0.0))} "
            f"({_clock(status.get('remaining_s', 0.0))} left)",
            "object fell at " + _clock(fall) if fall is not None else "no fall detected",
        ]
        colour = "#1e8e3e"
    elif state == "familiarizing":
        lines = [f"<b>FAMILIARIZATION</b> {esc(str(status.get('participant', '')))} on condition "
                 f"{esc(str(status.get('label', '')))}: {_clock(status.get('familiarization_remaining_s', 0.0))} left"]
        colour = "#b06000"
    else:
        lines = ["<b>idle</b>: no trial running"]
        colour = "#555"
    last = status.get("last_result")
    if last:
        ttf = last.get("time_to_fall_s")
        held = ("not started / no grasp (the object was never held)" if last.get("grasped") is False
                else f"time to fall {'—' if ttf is None else _clock(ttf)}")
        lines.append(f"last: {esc(str(last.get('trial_id', '')))} {esc(str(last.get('outcome', '')))} "
                     f"({esc(str(last.get('end_reason', '')))}), {held}")
    return (f'<div id="{STATUS_ID}" data-state="{esc(state)}" style="border-left:4px solid {colour};'
            f'padding:2px 6px">' + "<br>".join(lines) + "</div>")


def _read_only() -> None:
    raise PermissionError("this tab is read-only: another tab has control (press Take control)")


class TrialPanel:
    """Trial widgets on a Viser server (shared by every tab); `update(status)` refreshes the status box."""

    def __init__(self, server: viser.ViserServer, choices: TrialChoices, callbacks: TrialCallbacks,
                 label: str = "Trial") -> None:
        self.server = server
        self.choices = choices
        self.cb = callbacks
        # Two tabs clicking at once are served one after the other; re-entrant because setting a dropdown value
        # inside an action fires its on_update (which takes the lock again) on the same thread.
        self._lock = threading.RLock()
        self.message = ""
        # Console arbitration (web.control): may this tab (Viser client id) act? The console sets it.
        self.may_act: Callable[[int | None], bool] = lambda _client_id: True
        gui = server.gui
        c = choices
        with gui.add_folder(label):
            gui.add_markdown(f"Study **{c.study}**" + (" (blinded: conditions shown as labels)" if c.blinded else ""))
            participants = c.participants or ("(add a participant)",)
            self.participant = gui.add_dropdown("Participant", participants, initial_value=participants[0])
            self.new_participant = gui.add_text("New participant id", "")
            self.add_button = gui.add_button("Add participant")
            self.condition = gui.add_dropdown("Condition", c.labels, initial_value=c.labels[0])
            self.task = gui.add_dropdown("Trial task", c.tasks, initial_value=c.tasks[0])
            self.next_button = gui.add_button("Next in order", hint="Task and condition of the participant's next slot")
            self.fam_button = gui.add_button(f"Start familiarization ({_clock(c.familiarization_s)})")
            self.fam_stop_button = gui.add_button("Stop familiarization")
            self.start_button = gui.add_button("Start trial", color="green")
            self.stop_button = gui.add_button("Stop trial")
            self.success_button = gui.add_button("Mark success", color="teal")
            self.failure_button = gui.add_button("Mark failure", color="orange")
            self.note_text = gui.add_text("Note", "", multiline=False)
            self.note_button = gui.add_button("Add note")
            self.status_box = gui.add_html(status_html({"state": "idle"}))
            self.message_box = gui.add_html("")
        self.start_button.on_click(lambda e: self._do(e, "start", self._start))
        self.stop_button.on_click(lambda e: self._do(e, "stop", self.cb.stop))
        self.success_button.on_click(lambda e: self._do(e, "mark success", lambda: self.cb.mark("success")))
        self.failure_button.on_click(lambda e: self._do(e, "mark failure", lambda: self.cb.mark("failure")))
        self.note_button.on_click(lambda e: self._do(e, "note", self._note))
        self.fam_button.on_click(lambda e: self._do(e, "familiarization", self._familiarize))
        self.fam_stop_button.on_click(lambda e: self._do(e, "familiarization", self.cb.stop_familiarization))
        self.add_button.on_click(lambda e: self._do(e, "add participant", self._add_participant))
        self.next_button.on_click(lambda e: self._do(e, "next slot", self._suggest))
        self.participant.on_update(lambda e: self._do(e, "next slot", self._suggest, quiet=True))

    # ---- actions ------------------------------------------------------------------------------------
    def _do(self, event: Any, what: str, action: Callable[[], Any], quiet: bool = False) -> None:
        if not self.may_act(getattr(event, "client_id", None)):
            action = _read_only  # refused and shown like any other refusal
        with self._lock:
            try:
                result = action()
            except Exception as exc:  # noqa: BLE001 - every refusal (a running trial, a bad id) is shown, never raised
                log.info("trial panel: %s refused: %s", what, exc)
                self.show_message(f"{what} refused: {exc}", error=True)
                client = getattr(event, "client", None)
                if client is not None:
                    client.add_notification(f"Trial: {what} refused", str(exc), color="red", auto_close_seconds=10.0)
                return
        if not quiet and isinstance(result, str) and result:
            self.show_message(result)

    def _start(self) -> str:
        tid = self.cb.start(str(self.participant.value), str(self.task.value), str(self.condition.value))
        return f"started {tid}"

    def _note(self) -> str:
        text = str(self.note_text.value).strip()
        if not text:
            raise ValueError("the note is empty")
        tid = self.cb.note(text)
        self.note_text.value = ""
        return f"note added to {tid}"

    def _familiarize(self) -> str:
        dur = self.cb.familiarize(str(self.participant.value), str(self.condition.value))
        return f"familiarization started ({_clock(dur)})"

    def _add_participant(self) -> str:
        if self.cb.add_participant is None:
            raise ValueError("this study's participant list is fixed")
        pid = str(self.new_participant.value).strip()
        participants = tuple(self.cb.add_participant(pid))
        self.participant.options = participants
        self.participant.value = pid
        self.new_participant.value = ""
        return f"participant {pid} added"

    def _suggest(self) -> str:
        if self.cb.next_slot is None:
            return ""
        slot = self.cb.next_slot(str(self.participant.value))
        if slot is None:
            return f"{self.participant.value}: every planned trial is done"
        self.suggest(*slot)
        return f"next for {self.participant.value}: {slot[0]} on condition {slot[1]}"

    # ---- from the runner ----------------------------------------------------------------------------
    def suggest(self, task: str, label: str) -> None:
        """Preselect a slot (the participant's next one in the counterbalanced order)."""
        if task in self.task.options:
            self.task.value = task
        if label in self.condition.options:
            self.condition.value = label

    def show_message(self, text: str, error: bool = False) -> None:
        self.message = text
        colour = "#c5221f" if error else "#333"
        self.message_box.content = (f'<div id="{MESSAGE_ID}" data-error="{str(error).lower()}" '
                                    f'style="color:{colour}">{html.escape(text)}</div>') if text else ""

    def update(self, status: Mapping[str, Any]) -> None:
        """Refresh the status box from a trial status map (labels only: the panel never sees a blinded condition)."""
        content = status_html(status)
        if self.status_box.content != content:
            self.status_box.content = content
