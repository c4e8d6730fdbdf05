"""The console's trial controls: the study's TrialSession on the console's bus, its panel, and what the panel's
buttons do (start a trial in its task's scene with the condition's assist, stop, mark, note, familiarize, add a
participant, suggest the next slot)."""
from __future__ import annotations

import dataclasses
import logging
import time
from typing import Any, Callable

from teleop_app.tasks.catalog import TASKS
from teleop_app.trials import StudyError, TrialError, TrialSession
from teleop_app.trials.session import study_locked
from teleop_app.trials.study import open_study
from web import ConsoleApp, ConsoleSettings, TrialCallbacks, TrialChoices, TrialPanel

log = logging.getLogger(__name__)


class ConsoleTrials:
    """None of it exists until `open(spec)` succeeds; a broken study leaves the rest of the console working."""

    def __init__(self, app: ConsoleApp, bus, state, publish: Callable[[], dict[str, Any] | None],
                 save: Callable[[ConsoleSettings], None], origin: str, scene_wait_s: float,
                 state_fresh_s: float) -> None:
        self.app, self.bus, self._state = app, bus, state
        self._publish, self._save, self.origin = publish, save, origin
        self.scene_wait_s, self.state_fresh_s = scene_wait_s, state_fresh_s
        self.session: TrialSession | None = None
        self.panel: TrialPanel | None = None

    def open(self, spec: str) -> None:
        """One TrialSession on this console's bus and the panel for it; a broken study leaves the rest working."""
        try:
            study = open_study(spec, tasks=list(TASKS))
        except (StudyError, OSError, ValueError) as exc:
            log.error("console: no trial panel: cannot open study %r: %s", spec, exc)
            self.app.server.gui.add_markdown(f"⚠️ Trials unavailable: study `{spec}`: {exc}")
            return
        self.session = TrialSession(study, self.bus)
        c = study.config
        choices = TrialChoices(study=f"{c.name} ({study.dir})", participants=tuple(c.participants),
                               labels=tuple(study.labels), tasks=tuple(c.tasks), blinded=c.blinded,
                               familiarization_s=c.familiarization_s)
        self.panel = TrialPanel(self.app.server, choices, TrialCallbacks(
            start=self._start_trial, stop=lambda: self._open_session().stop(),
            mark=self._mark_trial, note=lambda text: self._open_session().add_note(text),
            familiarize=lambda p, label: self._open_session().start_familiarization(p, label),
            stop_familiarization=lambda: self._open_session().stop_familiarization(),
            add_participant=self._add_participant, next_slot=self._next_slot))
        self.session.add_listener(self._on_trial_event)
        if c.participants:
            slot = self._next_slot(c.participants[0])
            if slot is not None:
                self.panel.suggest(*slot)
        log.info("console: trials of study %r (%s)", c.name, study.dir)

    def _open_session(self) -> TrialSession:
        if self.session is None:
            raise TrialError("no study is open")
        return self.session

    def _start_trial(self, participant: str, task: str, label: str) -> str:
        """Set assist for the condition (app_config, as the operator would), then start; refusals raise."""
        session = self._open_session()
        if session.running or study_locked(session.study):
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
        sent = self._publish()
        if sent is not None:
            session.feed_config(sent)
        if task in TASKS:
            state = self._wait_for_scene(task, before)
            if state is not None:  # the session's own robot/state reader may lag this one: it records this scene
                session.feed_state(state)
        # The slot this trial fills, whether it was picked through "Next in order" or by hand (issue 25.7).
        slot = session.slot_for(participant, task, label)
        index = slot.index if slot is not None else None
        return session.start(participant, task, label, slot_index=index, settings={"console": self.origin})

    def _scene_reset_count(self) -> int | None:
        state = self._state.get(self.state_fresh_s)
        count = ((state or {}).get("scene") or {}).get("reset_count")
        return count if isinstance(count, int) else None

    def _wait_for_scene(self, task: str, before: int | None) -> dict[str, Any] | None:
        """Wait until the robot reports `task` started anew (its reset counter moved on) and return that state;
        TrialError if it does not; None for a robot that reports no scene."""
        state = self._state.get(self.state_fresh_s)
        if state is None or "scene" not in state:
            # No robot, or one that does not report its scene (a real hand): nothing to wait for; the trial records
            # what the robot state says it simulates, if anything.
            log.warning("console: the robot does not report its scene; task %s starts without waiting for it", task)
            return None
        deadline = time.monotonic() + self.scene_wait_s
        why = "no robot state"
        while time.monotonic() < deadline:
            state = self._state.get(self.state_fresh_s)
            scene = (state or {}).get("scene") or {}
            count = scene.get("reset_count")
            if scene.get("task") == task and isinstance(count, int) and (before is None or count > before) \
                    and not scene.get("pending"):
                return state
            if state is not None:
                why = f"the robot reports task {scene.get('task', '?')!r}" + \
                      (" (its grasps are still loading)" if scene.get("pending") else "")
            time.sleep(0.02)
        raise TrialError(f"the robot did not set up task {task!r} within {self.scene_wait_s:g} s ({why}): "
                         f"not started; try again in a moment")

    def _mark_trial(self, outcome: str) -> Any:
        session = self._open_session()
        return session.mark_success() if outcome == "success" else session.mark_failure()

    def _add_participant(self, participant: str) -> list[str]:
        study = self._open_session().study
        study.add_participant(participant)
        return list(study.config.participants)

    def _next_slot(self, participant: str) -> tuple[str, str] | None:
        slot = self._open_session().next_slot(participant)
        return None if slot is None else (slot.task, slot.label)

    def _on_trial_event(self, event: dict[str, Any]) -> None:
        self.refresh_panel()
        if event.get("event") == "stop" and self.panel is not None:
            data = event.get("data") or {}
            self.panel.show_message(f"trial {event.get('trial_id')} ended: {data.get('outcome')} "
                                          f"({data.get('end_reason')})")
            slot = self._next_slot(str(event.get("participant")))
            if slot is not None:
                self.panel.suggest(*slot)

    def refresh_panel(self) -> None:
        if self.session is None or self.panel is None:
            return
        status = dataclasses.asdict(self.session.status())
        if status.get("last_result"):
            # The panel shows labels only: with a blinded study the condition stays out of the page.
            status["last_result"] = {k: v for k, v in status["last_result"].items() if k != "condition"}
        self.panel.update(status)
