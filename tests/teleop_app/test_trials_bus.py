"""A trial over a real Zenoh session: events on trial/event, a fall detected from robot/state, a log row and a recording."""
import threading
import time

import numpy as np
import pytest

from helpers import wait_for
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.recording import read_recording
from teleop_app.topology import NODE_TABLE, TopologyConfig
from teleop_app.trials import Study, StudyConfig, TrialError, TrialSession, TrialSessionConfig, read_log


@pytest.fixture
def topology() -> TopologyConfig:
    return TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))


def _robot_state(pub, sim_t: float, in_hand: bool, z: float) -> None:
    pub.publish(sim_time_s=sim_t, hand_q=np.zeros(16), hand_qd=np.zeros(16), hand_q_target=np.zeros(16),
                keypoints=np.zeros((8, 3)), arm_q=np.zeros(7), arm_q_target=np.zeros(7), object_name="cube",
                object_pos=np.array([0.45, 0.0, z]), object_quat=np.array([1.0, 0, 0, 0]),
                contacts={"hand_object_contact": in_hand, "object_on_table": z <= 0.28},
                command_source="teleop", stale=False)


def test_a_trial_over_zenoh_logs_a_row_and_a_recording_that_reads_back(topology, tmp_path):
    study = Study.create(tmp_path / "s", StudyConfig(name="s", tasks=["reorient"], participants=["P1"],
                                                     blinded=True, episode_length_s=20.0))
    seen: list[dict] = []
    with Bus(topology.bus_for("console"), node="console") as console_bus, \
            Bus(topology.bus_for("robot"), node="robot") as robot_bus:
        watcher = robot_bus.subscribe(keys.TRIAL_EVENT, seen.append)
        state_pub = robot_bus.publisher(keys.ROBOT_STATE)
        config_pub = robot_bus.publisher(keys.APP_CONFIG)
        session = TrialSession(study, console_bus, TrialSessionConfig(poll_interval_s=0.01))
        assert state_pub.wait_matched(5.0) and config_pub.wait_matched(5.0)
        config_pub.publish(assist=True, guidance_strength=2.0, ddim_steps=10, mode="default",
                           input_source="synthetic", object_name="cube", estop=False)
        label = study.label_of("teleop+dexgen")
        stop = threading.Event()
        sim = {"t": 10.0, "release": None}

        def robot() -> None:  # 200 Hz sim states (paced at 2× real time); the hand lets go when told to
            while not stop.is_set():
                sim["t"] += 0.005
                rel = sim["release"]
                z = 0.5 if rel is None else max(0.5 - 4.9 * (sim["t"] - rel) ** 2, 0.28)
                _robot_state(state_pub, sim["t"], rel is None, z)
                time.sleep(0.0025)

        thread = threading.Thread(target=robot, daemon=True)
        thread.start()
        try:
            assert wait_for(lambda: session.has_robot_and_settings, 5.0)
            tid = session.start("P1", "reorient", label)
            with pytest.raises(TrialError, match="stop it before starting another"):
                session.start("P1", "reorient", label)  # the console's second tab
            assert wait_for(lambda: session.status().elapsed_s >= 1.0, 5.0)
            sim["release"] = sim["t"]
            release_elapsed = session.status().elapsed_s
            assert wait_for(lambda: not session.running, 5.0), "the fall was not detected"
        finally:
            stop.set()
            thread.join(timeout=2.0)
        assert wait_for(lambda: any(e["event"] == "stop" for e in seen), 5.0)
        session.close()
        watcher.close()
    tl = read_log(study.log_path)
    assert tl.ok and len(tl.trials) == 1
    row = tl.trials[0]
    assert row["trial_id"] == tid and row["end_reason"] == "fall" and row["outcome"] == "failure"
    assert row["clock"] == "sim" and abs(row["time_to_fall_s"] - release_elapsed) <= 0.1
    assert row["settings"]["app_config"]["assist"] is True and not row["settings"]["assist_mismatch"]
    assert row["settings"]["rig"] == "default" and row["recording"] == f"trials/{tid}.dgrec"
    # On the bus the trial shows only its label; the condition stays in the study file and the log.
    assert [e["event"] for e in seen] == ["start", "fall", "stop"] and {e["condition"] for e in seen} == {label}
    rec = read_recording(study.dir / row["recording"])
    assert rec.ok and row["recording_records"] == len(rec.records)
    counts = rec.topic_counts()
    assert counts[keys.ROBOT_STATE] > 100
    assert rec.records[0].topic == keys.APP_CONFIG and rec.records[0].message["assist"] is True  # settings at its head
    events = [r.message["event"] for r in rec.messages(keys.TRIAL_EVENT)]
    assert events == ["start", "fall", "stop"]
    assert rec.messages(keys.TRIAL_EVENT)[0].message["trial_id"] == tid


def test_a_trial_whose_recording_cannot_be_written_says_so_in_the_trial_log(topology, tmp_path):
    """Issue 24 item 5: the trial's recording hits a full disk (its descriptor made to refuse writes with ENOSPC):
    the trial log gets a recording_error event at once and the row names the error."""
    import os

    study = Study.create(tmp_path / "s", StudyConfig(name="s", tasks=["reorient"], participants=["P1"],
                                                     episode_length_s=20.0))
    with Bus(topology.bus_for("console"), node="console") as console_bus, \
            Bus(topology.bus_for("robot"), node="robot") as robot_bus:
        state_pub = robot_bus.publisher(keys.ROBOT_STATE)
        session = TrialSession(study, console_bus, TrialSessionConfig(poll_interval_s=0.01))
        assert state_pub.wait_matched(5.0)
        tid = session.start("P1", "reorient", study.label_of("teleop"))
        path = (study.recordings_dir / f"{tid}.dgrec").resolve()
        fd = next(int(n) for n in os.listdir("/proc/self/fd")
                  if os.path.realpath(f"/proc/self/fd/{n}") == str(path))
        full = os.open("/dev/full", os.O_WRONLY)
        os.dup2(full, fd)  # from here every write of the trial's recording fails with ENOSPC
        os.close(full)
        for i in range(20):
            _robot_state(state_pub, 10.0 + 0.01 * i, True, 0.5)
            time.sleep(0.01)
        assert wait_for(lambda: any(e["event"] == "recording_error" for e in read_log(study.log_path).events), 5.0)
        session.stop()
        session.close()
    tl = read_log(study.log_path)
    event = next(e for e in tl.events if e["event"] == "recording_error")
    assert event["trial_id"] == tid and "No space left" in event["data"]["error"]
    row = tl.trials[0]
    assert "No space left" in row["recording_error"] and row["recording_lost"] > 0


def test_the_rig_recorders_write_fault_goes_into_the_trial_log(topology, tmp_path):
    """`dexgen run --record`'s recorder says error in its heartbeat during a trial: the trial log records it."""
    study = Study.create(tmp_path / "s", StudyConfig(name="s", tasks=["reorient"], participants=["P1"],
                                                     episode_length_s=20.0))
    with Bus(topology.bus_for("console"), node="console") as console_bus, \
            Bus(topology.bus_for("recorder"), node="recorder") as recorder_bus:
        session = TrialSession(study, console_bus, TrialSessionConfig(poll_interval_s=0.01, record=False))
        beat = recorder_bus.start_heartbeat(20.0, status=lambda: "error: cannot write s.dgrec: [Errno 28] No space")
        tid = session.start("P1", "reorient", study.label_of("teleop"))
        assert wait_for(lambda: any(e["event"] == "recording_error" for e in read_log(study.log_path).events), 5.0)
        session.stop()
        session.close()
        beat.stop()
    tl = read_log(study.log_path)
    event = next(e for e in tl.events if e["event"] == "recording_error")
    assert event["trial_id"] == tid and event["data"]["recorder"] == "rig" and "No space" in event["data"]["error"]
    assert "No space" in tl.trials[0]["rig_recording_error"]
