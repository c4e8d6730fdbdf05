"""The trial lifecycle without a bus: one trial at a time, fall → time-to-fall, marks, timeout, the append-only log."""
import json
import logging

import numpy as np
import pytest

from teleop_app.trials import (
    Study,
    StudyConfig,
    StudyError,
    TrialError,
    TrialSession,
    TrialSessionConfig,
    read_log,
)
from teleop_app.trials.log import TrialLogWriter


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def study(tmp_path):
    cfg = StudyConfig(name="s", tasks=["reorient", "regrasp"], participants=["P1", "P2"], blinded=True,
                      episode_length_s=10.0, familiarization_s=5.0)
    return Study.create(tmp_path / "s", cfg)


def _session(study, clock, **kw):
    return TrialSession(study, cfg=TrialSessionConfig(**kw), clock=clock, wall=lambda: 1.7e9 + clock.t)


def _state(sim_t, in_hand, z=0.5, on_table=False):
    return {"sim_time_s": sim_t, "object_pos": np.array([0.45, 0.0, z]),
            "contacts": {"hand_object_contact": in_hand, "object_on_table": on_table}}


def test_second_start_is_refused_with_a_clear_message(study):
    clock = FakeClock()
    with _session(study, clock) as s1, _session(study, clock) as s2:
        tid = s1.start("P1", "reorient", "A")
        clock.t += 3.0
        with pytest.raises(TrialError, match=rf"trial {tid} \(participant P1, task reorient, condition A\) has been "
                                             r"running for 3 s: stop it"):
            s1.start("P2", "reorient", "B")
        # Another session on the same study (a second console process) is refused too, by the study's lock.
        with pytest.raises(TrialError, match=rf"trial {tid} \(participant P1, task reorient, pid \d+\) is running"):
            s2.start("P2", "reorient", "B")
        rec = s1.stop()
        assert rec["outcome"] == "aborted" and rec["end_reason"] == "stopped"
        clock.t += 1.0
        s2.start("P2", "reorient", "B")
        s2.mark_success()
        with pytest.raises(TrialError, match="no trial is running"):
            s2.mark_failure()
        with pytest.raises(StudyError, match="not in study"):
            s1.start("P7", "reorient", "A")
    assert [t["outcome"] for t in read_log(study.log_path).trials] == ["aborted", "success"]


def test_fall_gives_time_to_fall_in_sim_time_and_ends_the_trial(study):
    clock = FakeClock()
    events = []
    with _session(study, clock) as s:
        s.add_listener(events.append)
        s.feed_state(_state(50.0, True))  # the sim is running: the trial is timed by sim time
        clock.t += 0.01
        tid = s.start("P1", "regrasp", "teleop+dexgen")
        assert s.status().state == "running" and s.status().label == s.study.label_of("teleop+dexgen")
        sim = 50.0
        for _ in range(400):  # 4 s of sim at 100 Hz; the hand lets go at 2.5 s
            sim += 0.01
            clock.t += 0.01
            t = sim - 50.0
            held = t < 2.5
            z = 0.5 if held else max(0.5 - 4.9 * (t - 2.5) ** 2, 0.28)
            s.feed_state(_state(sim, held, z, on_table=z <= 0.28))
            rec = s.poll()
            if rec is not None:
                break
        assert rec is not None and s.status().state == "idle"
    assert rec["trial_id"] == tid and rec["outcome"] == "failure" and rec["end_reason"] == "fall"
    assert rec["clock"] == "sim" and abs(rec["time_to_fall_s"] - 2.5) <= 0.1
    assert rec["ttf_norm"] == pytest.approx(rec["time_to_fall_s"] / 10.0)
    assert rec["condition"] == "teleop+dexgen" and rec["label"] in ("A", "B")
    assert "blind_key" not in rec["settings"]["study"] and rec["settings"]["fall_detector"]["out_of_hand_s"] == 0.3
    assert rec["software"]["package"] == "dexgen-teleop"
    assert [e["event"] for e in events] == ["start", "fall", "stop"]
    assert all(e["condition"] in ("A", "B") for e in events)  # listeners (the GUI) see only the label


def test_timeout_marks_and_notes_and_familiarization(study):
    clock = FakeClock()
    with _session(study, clock) as s:
        assert s.start_familiarization("P2", "B") == 5.0
        clock.t += 2.0
        assert s.status().state == "familiarizing" and s.status().familiarization_remaining_s == pytest.approx(3.0)
        clock.t += 3.5
        s.poll()
        assert s.status().state == "idle"
        # No robot states: the trial runs on wall time, and ends at the episode length as a failure.
        s.start("P2", "reorient", "B", slot_index=0, settings={"operator": "exp1"})
        s.add_note("glove slipped")
        clock.t += 10.5
        rec = s.poll()
        assert rec["end_reason"] == "timeout" and rec["outcome"] == "failure" and rec["clock"] == "wall"
        assert rec["time_to_fall_s"] is None and rec["ttf_norm"] == 1.0 and rec["duration_s"] == 10.0
        assert rec["notes"] == ["glove slipped"] and rec["settings"]["extra"] == {"operator": "exp1"}
        assert s.add_note("afterwards: participant tired") == rec["trial_id"]
        # Marks can be kept without ending the trial; stop() then takes the mark.
        s.start("P2", "regrasp", "B")
        s.mark_success(end=False)
        assert s.running
        assert s.stop()["outcome"] == "success"
    tl = read_log(study.log_path)
    assert tl.ok and tl.notes_of(rec["trial_id"]) == ["glove slipped", "afterwards: participant tired"]
    fam = [e for e in tl.events if e["trial_id"] == "familiarization"]
    assert [e["data"]["action"] for e in fam] == ["start", "end"] and fam[1]["data"]["reason"] == "expired"


def test_next_slot_follows_the_order(study):
    clock = FakeClock()
    with _session(study, clock) as s:
        order = study.order("P1")
        assert s.next_slot("P1") == order[0]
        s.start("P1", order[0].task, order[0].label)
        s.stop()  # aborted: does not count as done
        assert s.next_slot("P1") == order[0]
        s.start("P1", order[0].task, order[0].label)
        s.mark_failure()
        assert s.next_slot("P1") == order[1]
        assert s.assist_for(order[0].label) == (order[0].condition == "teleop+dexgen")


def test_a_trial_picked_by_hand_fills_its_slot_in_the_order(study):
    """Issue 25.7: slot_index was blank in the CSV for trials not started through "Next in order"."""
    clock = FakeClock()
    with _session(study, clock) as s:
        order = study.order("P1")
        later = order[-1]  # picked by hand, out of order
        assert s.next_slot("P1") != later
        assert s.slot_for("P1", later.task, later.label) == later
        s.start("P1", later.task, later.label, slot_index=s.slot_for("P1", later.task, later.label).index)
        s.mark_success()
        assert s.slot_for("P1", later.task, later.label) is None or \
            s.slot_for("P1", later.task, later.label).index != later.index  # that slot is done now
        assert s.next_slot("P1") == order[0]  # the order's first is still open
        rows = [t for t in read_log(study.log_path).trials if t["participant"] == "P1"]
        assert rows[-1]["slot_index"] == later.index
        assert s.slot_for("P1", "no_such_task", later.label) is None  # outside the plan: blank


def test_log_is_append_only_and_survives_a_torn_last_line(study, caplog):
    clock = FakeClock()
    with _session(study, clock) as s:
        for task in ("reorient", "regrasp"):
            s.start("P1", task, "A")
            clock.t += 1.0
            s.mark_success()
    before = study.log_path.read_bytes()
    # A crash mid-write: half of a trial line reaches the disk.
    with open(study.log_path, "ab") as f:
        f.write(b'{"kind":"trial","trial_id":"t-torn","outc')
    with caplog.at_level(logging.WARNING):
        tl = read_log(study.log_path)
    assert [t["task"] for t in tl.trials] == ["reorient", "regrasp"]
    assert len(tl.issues) == 1 and tl.issues[0].kind == "torn" and tl.issues[0].offset == len(before)
    assert "skipped torn line" in caplog.text
    # The next session appends after the torn fragment, on a fresh line; nothing earlier is rewritten.
    with _session(study, clock) as s:
        s.start("P2", "reorient", "B")
        s.mark_failure()
    data = study.log_path.read_bytes()
    assert data.startswith(before)
    tl = read_log(study.log_path)
    assert [t["participant"] for t in tl.trials] == ["P1", "P1", "P2"]
    assert [i.kind for i in tl.issues] == ["corrupt"]  # the fragment is now a line of its own, still skipped
    lines = data.decode().splitlines()
    assert all(json.loads(line)["kind"] in ("event", "trial") for line in lines if "t-torn" not in line)


def test_log_writer_fsyncs_and_reports_garbage(tmp_path):
    w = TrialLogWriter(tmp_path / "l.jsonl")
    w.append({"kind": "event", "trial_id": "x", "event": "start", "v": np.float32(1.5)}, sync=True)
    w.close()
    with open(tmp_path / "l.jsonl", "ab") as f:
        f.write(b"[1, 2]\n\xff\xfe\n")
    tl = read_log(tmp_path / "l.jsonl")
    assert len(tl.events) == 1 and tl.events[0]["v"] == 1.5 and [i.kind for i in tl.issues] == ["corrupt"] * 2
    assert read_log(tmp_path / "missing.jsonl").ok


def test_a_trial_whose_object_was_never_held_is_no_grasp_and_left_out_of_the_summary(study):
    """Issue 15, item 2: never grasping is "not started / no grasp", not a perfect hold (TTF 1.0)."""
    from teleop_app.trials import format_table, summarize

    clock = FakeClock()
    with TrialSession(study, cfg=TrialSessionConfig(clock="sim"), clock=clock, wall=lambda: 1.7e9 + clock.t) as s:
        # Trial 1: the object lies wedged against the back of the hand the whole time (contact, but neither the
        # palm nor two fingertips: not a grasp), then the trial runs out.
        s.start("P1", "reorient", "A")
        wedged = {"hand_object_contact": True, "palm_contact": False, "fingertip_contact": [False, True, False, False],
                  "object_on_table": False}
        for i in range(1100):
            s.feed_state({"sim_time_s": 0.01 * i, "object_pos": np.array([0.45, 0.0, 0.5]), "contacts": wedged})
            clock.t += 0.01
        rec = s.poll()
        assert rec["end_reason"] == "timeout"
        assert rec["grasped"] is False and rec["ttf_norm"] is None and rec["time_to_fall_s"] is None
        # Trial 2: held by the palm the whole episode: a hold to the end (TTF 1.0), counted.
        s.start("P1", "reorient", "B")
        held = dict(wedged, palm_contact=True)
        for i in range(1100):
            s.feed_state({"sim_time_s": 20 + 0.01 * i, "object_pos": np.array([0.45, 0.0, 0.5]), "contacts": held})
            clock.t += 0.01
        rec = s.poll()
        assert rec["grasped"] is True and rec["ttf_norm"] == 1.0
    summary = summarize(study)
    a, b = summary.cell("reorient", study.condition_of("A")), summary.cell("reorient", study.condition_of("B"))
    assert (a.n, a.n_no_grasp, a.ttf_norm_mean) == (0, 1, None)
    assert (b.n, b.n_no_grasp, b.ttf_norm_mean) == (1, 0, 1.0)
    assert "1 trials excluded: not started / no grasp" in format_table(summary)


def test_a_trial_row_records_the_guidance_settings_in_force(study):
    """The controller's settings of its newest action (controller_action.guidance) go into the trial's row."""
    from controller.model import GuidanceSettings

    clock = FakeClock()
    guidance = GuidanceSettings(command_filter=0.5).to_dict()
    with _session(study, clock) as s:
        s.start("P1", "reorient", "A")
        s.stop()
        s.feed_action({"hand_q_target": np.zeros(16), "guidance": guidance})
        s.start("P1", "reorient", "A")
        s.stop()
    rows = read_log(study.log_path).trials
    assert rows[0]["settings"]["guidance"] is None  # no action seen yet: said so, not invented
    assert rows[1]["settings"]["guidance"] == guidance
