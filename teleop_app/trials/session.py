"""The trial lifecycle without a GUI: familiarization, start/stop, automatic fall detection, marks and notes, logged and recorded."""
from __future__ import annotations

import collections
import dataclasses
import fcntl
import json
import logging
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from teleop_app.bus import keys
from teleop_app.nodes.recorder import RecorderNode, RecorderNodeConfig
from teleop_app.trials.fall import FallDetector, FallDetectorConfig, FallEvent
from teleop_app.trials.log import KIND_EVENT, KIND_TRIAL, LOG_FORMAT, LOG_VERSION, TrialLogWriter, read_log, to_jsonable
from teleop_app.trials.provenance import software_info
from teleop_app.trials.study import Study, StudyError, TrialSlot, assist_for_condition, check_id

if TYPE_CHECKING:
    from teleop_app.bus import Bus
    from teleop_app.nodes.recorder import RecorderNode

log = logging.getLogger(__name__)

LOCK_FILE = "trials.lock"
FAMILIARIZATION_ID = "familiarization"
OUTCOMES = ("success", "failure", "aborted")
CLOCKS = ("auto", "sim", "wall")
# A robot state older than this at trial start does not count as "the sim is running" (clock=auto).
FRESH_STATE_S = 0.5

Listener = Callable[[dict[str, Any]], None]


class TrialError(RuntimeError):
    """A request the trial state does not allow: a second start over a running trial, a mark with no trial running."""


@dataclass
class TrialSessionConfig:
    """How trials run: recording, what ends a trial, which clock times it."""

    record: bool = True  # start a RecorderNode (every bus topic) for each trial; needs a bus
    end_on_fall: bool = True  # the paper's protocol: a drop ends the episode
    end_on_mark: bool = True  # marking success / failure ends the trial
    # auto: robot sim time if robot states are arriving at start, else wall time. Sim time is what the hand
    # lived through (it pauses with the sim and ignores a lagging robot node); wall time needs no robot.
    clock: str = "auto"
    fall: FallDetectorConfig | None = None  # None = the study's fall settings
    poll_interval_s: float = 0.02  # the monitor thread's period (fall confirmation, episode timeout)
    # After the last event, wait this long before closing the trial's recording so the event is in it.
    recording_tail_s: float = 0.1
    recording_flush_interval_s: float = 0.1

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ValueError(f"clock {self.clock!r} not in {CLOCKS}")
        if isinstance(self.fall, Mapping):
            self.fall = FallDetectorConfig.from_dict(self.fall)


@dataclass(frozen=True)
class TrialStatus:
    """A snapshot for a GUI: what is running, for how long, and how the last trial ended. Shows labels, never conditions."""

    state: str  # idle | familiarizing | running
    trial_id: str = ""
    participant: str = ""
    label: str = ""
    task: str = ""
    elapsed_s: float = 0.0
    remaining_s: float = 0.0
    episode_length_s: float = 0.0
    fell: bool = False
    time_to_fall_s: float | None = None
    familiarization_remaining_s: float = 0.0
    last_result: dict[str, Any] | None = None  # the last finished trial: id, outcome, end_reason, time_to_fall_s


@dataclass
class _Trial:
    trial_id: str
    participant: str
    task: str
    condition: str
    label: str
    slot_index: int | None
    started_t_s: float
    started_mono: float
    clock: str
    settings: dict[str, Any]
    simulated: dict[str, Any] | None
    detector: FallDetector
    recorder: RecorderNode | None
    lock_fd: int | None
    sim_last: float | None = None
    sim_elapsed_s: float = 0.0
    states_seen: int = 0  # robot states the fall detector saw (0: no robot, nothing to judge a grasp by)
    fall: FallEvent | None = None
    mark: str | None = None
    marks: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    recording_fault: str | None = None  # the first write fault of the trial's recording (logged once as an event)
    rig_recording_fault: str | None = None  # the first the rig recorder reported during the trial (likewise)


@dataclass
class _Familiarization:
    participant: str
    condition: str
    label: str
    started_mono: float
    duration_s: float


class TrialSession:
    """One study's trial runner: at most one trial at a time (also across processes, via a lock file in the study folder).

    With a bus it subscribes to robot/state and app/config, publishes every event on trial/event and records
    each trial; without one, feed it with `feed_state` / `feed_config` and call `poll()` (tests, notebooks).
    Every public method is thread-safe: a GUI callback, the monitor thread and Zenoh threads may call at once.

    Args:
        study: the study whose tasks, conditions, order and log the trials follow.
        bus: the rig's bus (robot state, app_config in; trial events out; per-trial recordings), or None.
        cfg: recording, what ends a trial, which clock times it (default TrialSessionConfig()).
        clock: the monotonic clock trials are timed on when they run on wall time.
        wall: the wall clock the records are stamped with.
    """

    def __init__(self, study: Study, bus: Bus | None = None, cfg: TrialSessionConfig | None = None, *,
                 clock: Callable[[], float] = time.monotonic, wall: Callable[[], float] = time.time) -> None:
        self.study = study
        self.bus = bus
        self.cfg = cfg or TrialSessionConfig()
        self.fall_cfg = self.cfg.fall or study.config.fall
        self._clock = clock
        self._wall = wall
        self._lock = threading.RLock()
        self._trial: _Trial | None = None
        self._fam: _Familiarization | None = None
        self._last_result: dict[str, Any] | None = None
        self._listeners: list[Listener] = []
        self._pending: list[dict[str, Any]] = []
        # Zenoh threads only append here and never wait on the session's lock, so a slow end of trial
        # (closing its recording) cannot stall bus delivery, the recorder's included.
        self._states: collections.deque[tuple[dict[str, Any], float]] = collections.deque(maxlen=10_000)
        self._latest_state: tuple[dict[str, Any], float] | None = None
        self._app_config: tuple[dict[str, Any], float] | None = None
        self._recorder_status = ""  # the rig recorder's last heartbeat status
        self._guidance: dict[str, Any] | None = None  # the guidance settings of the controller's newest action
        self._log = TrialLogWriter(study.log_path)
        self._pub = None
        self._subs: list[Any] = []
        self._stop = threading.Event()
        self._monitor: threading.Thread | None = None
        self._closed = False
        if bus is not None:
            self._pub = bus.publisher(keys.TRIAL_EVENT)
            self._subs = [bus.subscribe(keys.ROBOT_STATE, self.feed_state),
                          bus.subscribe(keys.APP_CONFIG, self.feed_config),
                          bus.subscribe(keys.CONTROLLER_ACTION, self.feed_action),
                          bus.subscribe(keys.health("recorder"), self.feed_recorder_health)]
            self._monitor = threading.Thread(target=self._run_monitor, name="trial-monitor", daemon=True)
            self._monitor.start()

    # --- inputs ---------------------------------------------------------------------------------------------

    def feed_state(self, msg: dict[str, Any]) -> None:
        """A robot_state message (from the bus or a test); processed by the next poll()."""
        item = (msg, self._clock())
        self._latest_state = item
        self._states.append(item)

    def feed_config(self, msg: dict[str, Any]) -> None:
        """An app_config message: the settings in force, logged with the next trial."""
        self._app_config = (msg, self._clock())

    def feed_action(self, msg: dict[str, Any]) -> None:
        """A controller_action message: the guidance settings it was made with are logged with the next trial."""
        guidance = msg.get("guidance")
        if guidance is not None:
            self._guidance = guidance

    def feed_recorder_health(self, msg: dict[str, Any]) -> None:
        """The rig recorder's heartbeat (`dexgen run --record`): a write fault it reports goes into the trial log."""
        self._recorder_status = str(msg.get("status", ""))

    def add_listener(self, callback: Listener) -> None:
        """Call callback(event) after each trial event (the logged event map); for a GUI to refresh. Not on the lock."""
        with self._lock:
            self._listeners.append(callback)

    # --- queries --------------------------------------------------------------------------------------------

    @property
    def has_robot_and_settings(self) -> bool:
        """A robot_state and an app_config have come in: a trial started now logs both."""
        return self._latest_state is not None and self._app_config is not None

    @property
    def running(self) -> bool:
        return self._trial is not None

    def assist_for(self, label_or_condition: str) -> bool:
        """Whether DexGen assist must be on for this label or condition (so a console can set it without showing it)."""
        return assist_for_condition(self.study.condition_of(label_or_condition))

    def next_slot(self, participant: str) -> TrialSlot | None:
        """The participant's first planned trial not yet done (aborted trials do not count as done); None when all are."""
        open_slots = self._open_slots(participant)
        return open_slots[0] if open_slots else None

    def slot_for(self, participant: str, task: str, label: str) -> TrialSlot | None:
        """The slot a trial of (task, condition label) fills: the participant's first open one of that pair, whether
        or not it is the next in order (picked by hand, not through "Next in order"); None outside the plan."""
        return next((s for s in self._open_slots(participant) if (s.task, s.label) == (task, label)), None)

    def _open_slots(self, participant: str) -> list[TrialSlot]:
        done: collections.Counter[tuple[str, str]] = collections.Counter(
            (t["task"], t["condition"]) for t in read_log(self.study.log_path).trials
            if t.get("participant") == participant and t.get("outcome") != "aborted"
        )
        left = []
        for slot in self.study.order(participant):
            if done[(slot.task, slot.condition)] > 0:
                done[(slot.task, slot.condition)] -= 1
            else:
                left.append(slot)
        return left

    def status(self) -> TrialStatus:
        with self._lock:
            self._process_states()
            ep = self.study.config.episode_length_s
            fam_left = self._fam_remaining()
            t = self._trial
            if t is None:
                fam = self._fam
                return TrialStatus(
                    state="familiarizing" if fam else "idle",
                    participant=fam.participant if fam else "", label=fam.label if fam else "",
                    episode_length_s=ep, familiarization_remaining_s=fam_left, last_result=self._last_result,
                )
            elapsed = self._elapsed(t)
            return TrialStatus(
                state="running", trial_id=t.trial_id, participant=t.participant, label=t.label, task=t.task,
                elapsed_s=elapsed, remaining_s=max(ep - elapsed, 0.0), episode_length_s=ep, fell=t.fall is not None,
                time_to_fall_s=t.fall.t_s if t.fall else None, last_result=self._last_result,
            )

    # --- familiarization ------------------------------------------------------------------------------------

    def start_familiarization(self, participant: str, condition: str, duration_s: float | None = None) -> float:
        """Start the familiarization timer for a participant on a condition (or label); returns its length in s."""
        with self._lock:
            if self._trial is not None:
                raise TrialError(self._busy_message(self._trial))
            cond = self.study.condition_of(condition)
            self._check_participant(participant)
            dur = self.study.config.familiarization_s if duration_s is None else float(duration_s)
            if self._fam is not None:
                self._end_familiarization("replaced")
            self._fam = _Familiarization(participant, cond, self.study.label_of(cond), self._clock(), dur)
            self._emit(FAMILIARIZATION_ID, participant, cond, "", "note",
                       {"phase": "familiarization", "action": "start", "duration_s": dur})
        self._notify()
        return dur

    def stop_familiarization(self) -> None:
        with self._lock:
            if self._fam is not None:
                self._end_familiarization("stopped")
        self._notify()

    def _fam_remaining(self) -> float:
        fam = self._fam
        return 0.0 if fam is None else max(fam.duration_s - (self._clock() - fam.started_mono), 0.0)

    def _end_familiarization(self, reason: str) -> None:
        fam = self._fam
        assert fam is not None
        self._fam = None
        self._emit(FAMILIARIZATION_ID, fam.participant, fam.condition, "", "note",
                   {"phase": "familiarization", "action": "end", "reason": reason,
                    "elapsed_s": self._clock() - fam.started_mono})

    # --- the trial ------------------------------------------------------------------------------------------

    def start(self, participant: str, task: str, condition: str, *, slot_index: int | None = None,
              settings: Mapping[str, Any] | None = None) -> str:
        """Start a trial of `participant` on `task` under `condition`.

        Args:
            participant, task: ids of this study.
            condition: a condition or its blinded label.
            slot_index: the position in the participant's order this trial runs (None: outside the order).
            settings: extra settings to log with the trial (the app_config in force is logged anyway).
        Returns:
            the trial's id.
        Raises:
            TrialError: a trial is already running (here or in another process).
            StudyError: an id this study does not have.
        """
        with self._lock:
            if self._closed:
                raise TrialError("the trial session is closed")
            if self._trial is not None:
                raise TrialError(self._busy_message(self._trial))
            self._check_participant(participant)
            self.study.check_task(task)
            cond = self.study.condition_of(condition)
            lock_fd = self._acquire_study_lock()
            try:
                trial = self._new_trial(participant, task, cond, slot_index, settings, lock_fd)
            except BaseException:
                self._release_study_lock(lock_fd)
                raise
            if self._fam is not None:
                self._end_familiarization("trial_started")
            self._trial = trial
            self._write_lock_info(trial)
            if trial.simulated is not None and trial.simulated.get("task_matches") is False:
                log.warning("trial %s: task %s, but the robot simulates task %s (object %s)", trial.trial_id, task,
                            trial.simulated.get("task"), trial.simulated.get("object_name"))
            if trial.settings["assist_mismatch"]:
                log.warning("trial %s: condition %s wants assist %s but app/config has assist %s",
                            trial.trial_id, trial.label, trial.settings["assist_expected"],
                            not trial.settings["assist_expected"])
            self._emit(trial.trial_id, participant, cond, task, "start",
                       {"episode_length_s": self.study.config.episode_length_s, "clock": trial.clock,
                        "slot_index": slot_index, "blinded": self.study.config.blinded})
            log.info("trial %s started: participant %s, task %s, condition %s", trial.trial_id, participant, task,
                     trial.label)
        self._notify()
        return trial.trial_id

    def mark_success(self, end: bool | None = None) -> dict[str, Any] | None:
        """Mark the running trial a success; ends it (returning its record) unless end=False / end_on_mark=False."""
        return self._mark("success", end)

    def mark_failure(self, end: bool | None = None) -> dict[str, Any] | None:
        """Mark the running trial a failure; ends it (returning its record) unless end=False / end_on_mark=False."""
        return self._mark("failure", end)

    def stop(self, outcome: str | None = None) -> dict[str, Any]:
        """End the running trial.

        Args:
            outcome: success / failure / aborted; default its mark, else failure if it fell, else aborted.
        Returns:
            the trial's record, as written to the log.
        """
        if outcome is not None and outcome not in OUTCOMES:
            raise ValueError(f"outcome {outcome!r} not in {OUTCOMES}")
        with self._lock:
            self._process_states()
            t = self._require_trial("stop")
            record = self._end(t, outcome or t.mark or ("failure" if t.fall else "aborted"), "stopped")
        self._notify()
        return record

    def add_note(self, text: str) -> str:
        """A note on the running trial, or else on the last finished one; returns the trial id it went to."""
        text = str(text).strip()
        if not text:
            raise ValueError("empty note")
        with self._lock:
            t = self._trial
            if t is not None:
                t.notes.append(text)
                self._emit(t.trial_id, t.participant, t.condition, t.task, "note", {"text": text})
                tid = t.trial_id
            elif self._last_result is not None:
                r = self._last_result
                self._emit(r["trial_id"], r["participant"], r["condition"], r["task"], "note", {"text": text})
                tid = r["trial_id"]
            else:
                raise TrialError("no trial to attach the note to: start one first")
        self._notify()
        return tid

    def poll(self) -> dict[str, Any] | None:
        """Process queued robot states, confirm falls, end a trial whose episode ran out; returns a trial record it ended."""
        with self._lock:
            record = self._process_states()
            t = self._trial
            if t is not None:
                self._check_recording(t)
            if record is None and t is not None and self._elapsed(t) >= self.study.config.episode_length_s:
                record = self._end(t, t.mark or "failure", "timeout")
            if self._fam is not None and self._fam_remaining() <= 0.0:
                self._end_familiarization("expired")
        self._notify()
        return record

    def close(self) -> None:
        """Abort a running trial (logged as aborted), stop the monitor, unsubscribe, close the log."""
        with self._lock:
            if self._closed:
                return
            if self._trial is not None:
                self._end(self._trial, "aborted", "session_closed")
            self._closed = True
        self._stop.set()
        if self._monitor is not None and self._monitor is not threading.current_thread():
            self._monitor.join(timeout=2.0)
        for s in self._subs:
            s.close()
        if self._pub is not None:
            self._pub.close()
        self._log.close()
        self._notify()

    def __enter__(self) -> TrialSession:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --- internals ------------------------------------------------------------------------------------------

    def _check_participant(self, participant: str) -> None:
        check_id("participant", participant)
        if participant not in self.study.config.participants:
            raise StudyError(f"participant {participant!r} is not in study {self.study.config.name!r} "
                             f"({self.study.config.participants}); add them first (Study.add_participant)")

    def _require_trial(self, action: str) -> _Trial:
        if self._trial is None:
            raise TrialError(f"cannot {action}: no trial is running")
        return self._trial

    def _busy_message(self, t: _Trial) -> str:
        return (f"trial {t.trial_id} (participant {t.participant}, task {t.task}, condition {t.label}) has been "
                f"running for {self._elapsed(t):.0f} s: stop it before starting another")

    def _acquire_study_lock(self) -> int:
        # flock, not a marker file: the kernel drops it when a crashed process dies, so no stale lock survives.
        path = self.study.dir / LOCK_FILE
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                info = json.loads(os.pread(fd, 4096, 0).decode("utf-8") or "{}")
            except (ValueError, OSError):
                info = {}
            os.close(fd)
            who = f"trial {info.get('trial_id', '?')} (participant {info.get('participant', '?')}, task " \
                  f"{info.get('task', '?')}, pid {info.get('pid', '?')})"
            raise TrialError(f"{who} is running in another session of study {self.study.config.name!r}: "
                             f"stop it before starting another") from None
        return fd

    def _write_lock_info(self, t: _Trial) -> None:
        if t.lock_fd is None:
            return
        info = json.dumps({"trial_id": t.trial_id, "participant": t.participant, "task": t.task,
                           "pid": os.getpid()}).encode("utf-8")
        os.ftruncate(t.lock_fd, 0)
        os.pwrite(t.lock_fd, info, 0)

    @staticmethod
    def _release_study_lock(fd: int | None) -> None:
        if fd is None:
            return
        try:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def _new_trial(self, participant: str, task: str, cond: str, slot_index: int | None,
                   settings: Mapping[str, Any] | None, lock_fd: int) -> _Trial:
        now_wall, now_mono = self._wall(), self._clock()
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(now_wall)) + f"-{int(now_wall * 1000) % 1000:03d}"
        trial_id = f"t{stamp}-{participant}"
        latest = self._latest_state
        fresh = latest is not None and now_mono - latest[1] <= FRESH_STATE_S
        clock = self.cfg.clock if self.cfg.clock != "auto" else ("sim" if fresh else "wall")
        app = self._app_config
        assist_expected = assist_for_condition(cond)
        study_cfg = self.study.config.to_dict()
        study_cfg.pop("blind_key", None)  # the key stays in study.json; the record has this trial's condition
        trial_settings = {
            "app_config": to_jsonable(app[0]) if app else None,
            "app_config_age_s": (now_mono - app[1]) if app else None,
            # The controller's full settings (controller.model.GuidanceSettings) of its newest action; None: no
            # action seen yet (the raw condition with no guidance node, or one that never acted).
            "guidance": to_jsonable(self._guidance),
            "assist_expected": assist_expected,
            "assist_mismatch": bool(app and app[0].get("assist") is not None and app[0]["assist"] != assist_expected),
            "study": study_cfg,
            "fall_detector": self.fall_cfg.to_dict(),
            "session": {k: v for k, v in asdict(self.cfg).items() if k != "fall"},
            "rig": self.bus.rig if self.bus is not None else None,
            "extra": to_jsonable(dict(settings or {})),
        }
        recorder = None
        if self.bus is not None and self.cfg.record:

            self.study.recordings_dir.mkdir(parents=True, exist_ok=True)
            # The settings in force were published before the recording began: put them at its head (before
            # the recorder subscribes, so no other message can come first), so the recording alone replays
            # the trial as it was run.
            recorder = RecorderNode(RecorderNodeConfig(
                out=f"{trial_id}.dgrec", root=str(self.study.recordings_dir), heartbeat_hz=0.0,
                flush_interval_s=self.cfg.recording_flush_interval_s), self.bus,
                head=[(keys.APP_CONFIG, app[0])] if app is not None else (),
                header_meta={"guidance": trial_settings["guidance"]})
        trial = _Trial(trial_id, participant, task, cond, self.study.label_of(cond), slot_index, now_wall, now_mono,
                       clock, trial_settings, _simulated(latest[0] if fresh else None, task),  # type: ignore[index]
                       FallDetector(self.fall_cfg), recorder, lock_fd)
        if clock == "sim" and fresh:
            trial.sim_last = float(latest[0]["sim_time_s"])  # type: ignore[index]
        return trial

    def _elapsed(self, t: _Trial) -> float:
        if t.clock == "sim":
            return t.sim_elapsed_s
        return self._clock() - t.started_mono

    def _process_states(self) -> dict[str, Any] | None:
        """Drain the state queue into the running trial's clock and fall detector; may end the trial on a fall."""
        record = None
        while self._states:
            msg, arrival = self._states.popleft()
            t = self._trial
            if t is None or arrival < t.started_mono:
                continue
            if t.clock == "sim":
                sim = float(msg["sim_time_s"])
                # A sim reset (time going back) neither rewinds nor jumps the trial clock.
                if t.sim_last is not None and sim > t.sim_last:
                    t.sim_elapsed_s += sim - t.sim_last
                t.sim_last = sim
                now = t.sim_elapsed_s
            else:
                now = arrival - t.started_mono
            t.states_seen += 1
            fall = t.detector.update(msg, now) if t.fall is None else None
            if fall is not None:
                t.fall = fall
                self._emit(t.trial_id, t.participant, t.condition, t.task, "fall",
                           {"time_to_fall_s": fall.t_s, "detected_after_s": fall.detected_t_s - fall.t_s,
                            "reason": fall.reason, "object_pos": list(fall.object_pos)})
                log.info("trial %s: object fell at %.2f s (%s)", t.trial_id, fall.t_s, fall.reason)
                if self.cfg.end_on_fall:
                    # A success marked before the drop stays a success (the task was done, then the object fell).
                    record = self._end(t, "success" if t.mark == "success" else "failure", "fall")
        return record

    def _check_recording(self, t: _Trial) -> None:
        """A write fault of the trial's recording, or one the rig recorder reports, goes into the trial log as it
        happens (once each), not only at the end."""
        if t.recorder is not None and t.recording_fault is None and t.recorder.writer.error is not None:
            t.recording_fault = t.recorder.writer.error
            log.error("trial %s: its recording cannot be written: %s", t.trial_id, t.recording_fault)
            self._emit(t.trial_id, t.participant, t.condition, t.task, "recording_error",
                       {"recorder": "trial", "error": t.recording_fault, "elapsed_s": self._elapsed(t)})
        rig_status = self._recorder_status
        if t.rig_recording_fault is None and rig_status.startswith("error"):
            t.rig_recording_fault = rig_status
            log.error("trial %s: the rig recorder cannot write: %s", t.trial_id, rig_status)
            self._emit(t.trial_id, t.participant, t.condition, t.task, "recording_error",
                       {"recorder": "rig", "error": rig_status, "elapsed_s": self._elapsed(t)})

    def _mark(self, outcome: str, end: bool | None) -> dict[str, Any] | None:
        with self._lock:
            self._process_states()
            t = self._require_trial(f"mark {outcome}")
            elapsed = self._elapsed(t)
            t.mark = outcome
            t.marks.append({"outcome": outcome, "elapsed_s": elapsed})
            self._emit(t.trial_id, t.participant, t.condition, t.task, outcome, {"elapsed_s": elapsed})
            record = self._end(t, outcome, f"marked_{outcome}") if (self.cfg.end_on_mark if end is None else end) \
                else None
        self._notify()
        return record

    def _end(self, t: _Trial, outcome: str, reason: str) -> dict[str, Any]:
        ep = self.study.config.episode_length_s
        duration = min(self._elapsed(t), ep) if reason == "timeout" else self._elapsed(t)
        ttf = t.fall.t_s if t.fall is not None else None
        # Never held (the grasp test): the task never started, so there is no time-to-fall to report ("no grasp"),
        # not a hold to the end. Summaries leave such trials out and count them. Without robot states there is
        # nothing to judge by: None, and the trial counts as before (held to the end unless marked otherwise).
        held = t.detector.ever_held if t.states_seen else None
        ttf_norm = None if held is False else (min(max(ttf / ep, 0.0), 1.0) if ttf is not None else 1.0)
        self._emit(t.trial_id, t.participant, t.condition, t.task, "stop",
                   {"outcome": outcome, "end_reason": reason, "time_to_fall_s": ttf, "ttf_norm": ttf_norm,
                    "duration_s": duration, "grasped": held})
        self._trial = None
        recording, n_records, rec_error, rec_lost = None, None, None, None
        self._check_recording(t)
        try:
            if t.recorder is not None:
                time.sleep(self.cfg.recording_tail_s)
                self._check_recording(t)
                t.recorder.close()
                recording = str(t.recorder.stats.path.relative_to(self.study.dir))
                n_records = t.recorder.writer.records_written
                rec_error, rec_lost = t.recorder.writer.first_error, t.recorder.writer.dropped
        except Exception:  # noqa: BLE001 - a recording problem must not lose the trial's log row
            log.exception("trial %s: closing its recording failed", t.trial_id)
        record = {
            "kind": KIND_TRIAL, "format": LOG_FORMAT, "v": LOG_VERSION, "trial_id": t.trial_id,
            "study": self.study.config.name, "participant": t.participant, "task": t.task,
            "condition": t.condition, "label": t.label, "blinded": self.study.config.blinded,
            "slot_index": t.slot_index, "started_t_s": t.started_t_s, "ended_t_s": self._wall(),
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t.started_t_s)),
            "clock": t.clock, "duration_s": duration, "episode_length_s": ep, "outcome": outcome,
            "end_reason": reason, "grasped": held, "fell": t.fall is not None, "time_to_fall_s": ttf,
            "ttf_norm": ttf_norm,
            "fall": dataclasses.asdict(t.fall) if t.fall else None, "marks": t.marks, "notes": t.notes,
            "object_name": (t.simulated or {}).get("object_name"), "simulated": t.simulated,
            "recording": recording, "recording_records": n_records, "settings": t.settings,
            # A write fault of the trial's recording (None: none) and the records it lost.
            "recording_error": rec_error, "recording_lost": rec_lost, "rig_recording_error": t.rig_recording_fault,
            "software": software_info(),
        }
        try:
            self._log.append(record, sync=True)  # fsync: a finished trial survives a power cut
        finally:
            self._release_study_lock(t.lock_fd)
        self._last_result = {k: record[k] for k in ("trial_id", "participant", "task", "condition", "label",
                                                     "outcome", "end_reason", "grasped", "time_to_fall_s",
                                                     "ttf_norm")}
        log.info("trial %s ended: %s (%s), %s", t.trial_id, outcome, reason,
                 "no grasp (the object was never held)" if held is False else
                 f"time to fall {'none' if ttf is None else f'{ttf:.2f} s'}")
        return record

    def _emit(self, trial_id: str, participant: str, condition: str, task: str, event: str,
              data: dict[str, Any]) -> None:
        """Log the event (flushed, not synced), publish it on trial/event (BLOCK), and queue it for the listeners."""
        label = self.study.label_of(condition)
        t_s = self._wall()
        data = to_jsonable(data)
        entry = {"kind": KIND_EVENT, "format": LOG_FORMAT, "v": LOG_VERSION, "t_s": t_s, "trial_id": trial_id,
                 "participant": participant, "condition": condition, "label": label, "task": task,
                 "event": event, "data": data}
        self._log.append(entry)
        if self._pub is not None:
            # The bus shows what the GUI may show: the label. The key stays in study.json.
            bus_data = {k: v for k, v in data.items() if v is not None}
            try:
                self._pub.publish(t_s=t_s, trial_id=trial_id, participant=participant, condition=label, task=task,
                                  event=event, data=bus_data)
            except Exception:  # noqa: BLE001 - the log row is written; a bus fault must not break the trial
                log.exception("trial %s: could not publish the %s event", trial_id, event)
        self._pending.append({k: v for k, v in entry.items() if k != "condition"} | {"condition": label})

    def _notify(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
            listeners = list(self._listeners)
        for event in pending:
            for cb in listeners:
                try:
                    cb(event)
                except Exception:  # noqa: BLE001 - a GUI bug must not break the trial
                    log.exception("trial listener failed on %s", event.get("event"))

    def _run_monitor(self) -> None:
        while not self._stop.wait(self.cfg.poll_interval_s):
            try:
                self.poll()
            except Exception:  # noqa: BLE001 - keep monitoring; the next poll may succeed
                log.exception("trial monitor: poll failed")


def _simulated(state: Mapping[str, Any] | None, task: str) -> dict[str, Any] | None:
    """What the robot simulated when the trial began (its robot/state: object, and the task scene when it reports
    one); None without fresh robot state. `task_matches` False flags a trial whose scene is not its task's."""
    if state is None:
        return None
    scene = {k: v for k, v in dict(state.get("scene") or {}).items()
             if k in ("task", "wrist", "start_index", "target_index", "reset_count")}
    out = {"object_name": str(state.get("object_name") or ""), **to_jsonable(scene)}
    if "task" in scene:
        out["task_matches"] = scene["task"] == task
    return out


def study_locked(study: Study) -> bool:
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
