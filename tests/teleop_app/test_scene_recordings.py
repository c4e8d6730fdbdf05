"""Scene recordings (issue 15, item 11): a sample recording that carries its task start makes the robot start the
task there, and replaying it manipulates the object (robot, input and retargeter nodes over Zenoh)."""
import threading
import time

import numpy as np
import pytest

from controller.world import WorldConfig
from helpers import NodeThreads, wait_for, watch_in_hand
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.glove.samples import SCENE_SAMPLES, write_scene_recording
from teleop_app.nodes.input import InputNode, InputNodeConfig
from teleop_app.nodes.retargeter import RetargeterNode, RetargeterNodeConfig
from teleop_app.nodes.robot import RobotNode, RobotNodeConfig
from teleop_app.recording import DEFAULT_RECORDINGS_ROOT, SUFFIX, read_recording
from teleop_app.tasks.catalog import TaskStart
from teleop_app.tasks.scenes import TaskScenesConfig
from teleop_app.topology import NODE_TABLE, TopologyConfig

BASE = dict(assist=False, guidance_strength=0.05, ddim_steps=10, mode="default", input_source="replay",
            estop=False)


def recorded_start(name):
    return read_recording(DEFAULT_RECORDINGS_ROOT / f"{name}{SUFFIX}").header.meta["task_start"]


@pytest.mark.parametrize("name", sorted(SCENE_SAMPLES))
def test_scene_samples_carry_a_valid_start_of_their_task(name):
    start = TaskStart.from_dict(recorded_start(name))
    assert start.task == SCENE_SAMPLES[name][0]
    assert start.start_index != start.target_index


def test_a_scene_sample_regenerates_from_its_start_to_the_same_frames(tmp_path):
    name = "cube_reorient_palm_up"
    task, description, seed = SCENE_SAMPLES[name]
    write_scene_recording(tmp_path / "x.dgrec", recorded_start(name), seed, description, created_unix_s=0.0)
    new, old = read_recording(tmp_path / "x.dgrec"), read_recording(DEFAULT_RECORDINGS_ROOT / f"{name}{SUFFIX}")
    stale = "scene samples are stale: python -m teleop_app.glove.samples"
    assert [r.message["seq"] for r in new.records] == [r.message["seq"] for r in old.records], stale
    np.testing.assert_allclose(np.stack([r.message["joint_angles"] for r in new.records]),
                               np.stack([r.message["joint_angles"] for r in old.records]), atol=1e-4, err_msg=stale)


def test_a_bad_task_start_is_refused_with_the_field_named():
    good = recorded_start("cube_reorient_palm_up")
    for bad, why in ((dict(good, task="no_such"), "unknown task"), (dict(good, hand_q=[0.0] * 15), "hand_q"),
                     (dict(good, wrist_quat=[float("nan")] * 4), "wrist_quat"),
                     (dict(good, object_name="ball"), "cube_large")):
        with pytest.raises(ValueError, match=why):
            TaskStart.from_dict(bad)


def test_replaying_a_scene_sample_starts_its_scene_and_turns_the_object_in_the_hand(tmp_path):
    name = "cube_reorient_palm_up"
    start = recorded_start(name)
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    buses = [Bus(topo.bus_for(n), node=n) for n in ("robot", "input", "retargeter", "console")]
    # No grasp cache anywhere: the recorded start brings its grasps, so none is generated.
    scenes = TaskScenesConfig(grasp_cache_dir=str(tmp_path / "none"), app_cache_dir=str(tmp_path / "app"),
                              app_grasps=0)
    robot = RobotNode(RobotNodeConfig(world=WorldConfig(with_arm=False, object_name="ball"), scenes=scenes,
                                      heartbeat_hz=0.5), buses[0])
    glove = InputNode(InputNodeConfig(follow_config=True, heartbeat_hz=0.0), buses[1])
    retarget = RetargeterNode(RetargeterNodeConfig(with_arm=False), buses[2])
    config = buses[3].publisher(keys.APP_CONFIG)
    states = buses[3].latest(keys.ROBOT_STATE)
    stop = threading.Event()

    def console():  # what the console sends after the operator picked the recording
        while not stop.is_set():
            config.publish(**BASE, object_name="cube_large",
                           extra={"task": start["task"], "task_start": start, "recording": f"{name}{SUFFIX}",
                                  "reset_seq": 0, "replay_playing": True, "replay_loop": True})
            stop.wait(0.2)

    sender = threading.Thread(target=console, daemon=True)
    with NodeThreads((robot, glove, retarget), buses):
        sender.start()
        try:
            assert wait_for(lambda: ((states.get(0.5) or {}).get("scene") or {}).get("task") == start["task"],
                            20.0), "the robot never started the recorded task"
            scene = states.get(0.5)["scene"]
            assert (scene["start_index"], scene["target_index"]) == (start["start_index"], start["target_index"])
            np.testing.assert_allclose(scene["start_hand_q_target"], start["hand_q_target"], atol=1e-9)
            assert wait_for(lambda: glove.scene_count == scene["reset_count"], 10.0), "the replay did not restart"
            seen = watch_in_hand(states, 12.0)
        finally:
            stop.set()
            sender.join(2)
    assert "teleop" in seen["sources"], f"the replay never drove the hand ({set(seen['sources'])}, {glove.status})"
    assert all(seen["held"]), "the object left the hand during the replay"
    assert max(seen["tips"]) >= 2, "the fingertips never touched the object"
    assert max(seen["turned"]) > 0.15, f"the object never turned in the hand (max {max(seen['turned']):.2f} rad)"


def test_the_recordings_picker_knows_which_recordings_carry_a_scene(tmp_path):
    from teleop_app.recording.catalog import list_recordings

    entries = {e.name: e for e in list_recordings(DEFAULT_RECORDINGS_ROOT)}
    for name, (task, _, _) in SCENE_SAMPLES.items():
        assert entries[f"{name}{SUFFIX}"].task_start["task"] == task
    assert entries["pinch_regrasp.dgrec"].task_start == {}
    # A damaged start: the file still plays (listed, ok), without its scene, and the picker says so.
    start = dict(recorded_start("cube_reorient_palm_up"), hand_q=[0.0] * 3)
    write_scene_recording(tmp_path / "good.dgrec", recorded_start("cube_reorient_palm_up"), 11)
    rec = read_recording(tmp_path / "good.dgrec")
    from teleop_app.recording import RecordingWriter

    rec.header.meta["task_start"] = start
    with RecordingWriter(tmp_path / "bad.dgrec", rec.header) as w:
        for r in rec.records[:50]:
            w.write(r.topic, r.message, recv_s=r.recv_s)
    bad = {e.name: e for e in list_recordings(tmp_path)}["bad.dgrec"]
    assert bad.ok and bad.task_start == {} and "without its task scene" in bad.status and "hand_q" in bad.status


def _replay_args(*argv):
    import argparse

    from teleop_app.commands import replay as replay_cmd

    parser = argparse.ArgumentParser()
    replay_cmd.add_arguments(parser)
    return replay_cmd, parser.parse_args([*argv, "--insecure"])  # the test's buses are unsecured


def _robot_and_app_config_listener(tmp_path):
    """A robot node (holding a ball, no arm) on its own bus, and the app_configs a second bus hears."""
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    buses = [Bus(topo.bus_for(n), node=n) for n in ("robot", "console")]
    scenes = TaskScenesConfig(grasp_cache_dir=str(tmp_path / "none"), app_cache_dir=str(tmp_path / "app"),
                              app_grasps=0)
    robot = RobotNode(RobotNodeConfig(world=WorldConfig(with_arm=False, object_name="ball"), scenes=scenes,
                                      heartbeat_hz=2.0), buses[0])
    configs = []
    buses[1].subscribe(keys.APP_CONFIG, configs.append)
    return topo, buses, robot, configs


def test_dexgen_replay_of_a_scene_sample_starts_the_robot_in_its_recorded_start(tmp_path, caplog):
    """`dexgen replay` sets a scene recording's task start as the page's picker does (app_config's task and
    task_start, source replay): the robot, holding for want of a console, starts the recorded scene."""
    import logging

    name = "cube_reorient_palm_up"
    start = recorded_start(name)
    topo, buses, robot, configs = _robot_and_app_config_listener(tmp_path)
    replay_cmd, args = _replay_args(f"{name}{SUFFIX}", "--duration", "5", "--wait", "0", "--base-port",
                                    str(topo.base_port), "--set", "heartbeat_hz=0")
    with NodeThreads((robot,), buses), caplog.at_level(logging.INFO):
        assert replay_cmd.main(args) == 0
        scene = robot.scene
    assert len(configs) == 1, "one app_config, as one pick in the page sends"
    extra = configs[0]["extra"]
    assert (extra["task"], extra["task_start"], extra["recording"]) == (start["task"], start, f"{name}{SUFFIX}")
    assert configs[0]["input_source"] == "replay" and configs[0]["object_name"] == start["object_name"]
    assert scene is not None, "the robot never started the recorded scene"
    assert (scene.task, scene.start_index, scene.target_index) == (start["task"], start["start_index"],
                                                                  start["target_index"])
    np.testing.assert_allclose(scene.hand_q_target, start["hand_q_target"], atol=1e-9)
    assert f"is a scene recording: task {start['task']} from its recorded start" in caplog.text
    assert "replaying" in caplog.text and "from its start" in caplog.text  # the input node met the robot's reset


def write_bad_start_recording(folder, records=60):
    """folder/bad.dgrec: a scene recording whose task start is unusable (hand_q of 3 joints); its glove frame count."""
    from teleop_app.recording import RecordingWriter

    write_scene_recording(folder / "good.dgrec", recorded_start("cube_reorient_palm_up"), 11)
    rec = read_recording(folder / "good.dgrec")
    rec.header.meta["task_start"] = dict(rec.header.meta["task_start"], hand_q=[0.0] * 3)
    with RecordingWriter(folder / "bad.dgrec", rec.header) as w:
        for r in rec.records[:records]:
            w.write(r.topic, r.message, recv_s=r.recv_s)
    return sum(r.topic == keys.GLOVE_FRAME for r in rec.records[:records])


def test_dexgen_replay_of_a_recording_with_a_bad_task_start_warns_and_plays_as_before(tmp_path, caplog):
    import logging

    recorded = write_bad_start_recording(tmp_path)
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    with Bus(topo.bus_for("retargeter"), node="retargeter") as bus, caplog.at_level(logging.INFO):
        configs, frames = [], []
        bus.subscribe(keys.APP_CONFIG, configs.append)
        bus.subscribe(keys.GLOVE_FRAME, frames.append)
        replay_cmd, args = _replay_args("bad.dgrec", "--root", str(tmp_path), "--speed", "4", "--wait", "5",
                                        "--base-port", str(topo.base_port), "--set", "heartbeat_hz=0")
        assert replay_cmd.main(args) == 0
    assert "bad.dgrec plays without its task scene" in caplog.text and "hand_q" in caplog.text
    assert not configs, "an unusable start must not be sent"
    assert len(frames) == recorded and f"{recorded} frames published" in caplog.text  # played as before


def test_dexgen_replay_beside_a_console_keeps_its_settings_and_the_console_keeps_the_replay():
    """With a console on the bus the replay's app_config is the console's with the pick's fields changed (assist,
    e-stop and the rest as the console has them, under the replay's own origin); the console adopts it, as it
    adopts another console's, so its republishing keeps the replay playing rather than switching it away."""
    from web.settings import ConsoleSettings

    name = "cube_reorient_palm_up"
    start = recorded_start(name)
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    with Bus(topo.bus_for("console"), node="console") as bus:
        pub = bus.publisher(keys.APP_CONFIG)
        current = [ConsoleSettings(assist=True, guidance_strength=0.7, input_source="synthetic", gesture="open")]
        replays, sources = [], []

        def on_config(msg):  # the console: adopt what another publisher sends
            if msg["extra"].get("origin", "").startswith("replay:"):
                replays.append(msg)
                current[0] = ConsoleSettings.from_app_config(msg, base=current[0])

        bus.subscribe(keys.APP_CONFIG, on_config)
        bus.subscribe(keys.GLOVE_FRAME, lambda m: sources.append(m["source"]))
        stop = threading.Event()

        def console():  # ... and republish the settings in force, as it does every second
            while not stop.wait(0.2):
                pub.publish(**current[0].app_config_fields("console:test"))

        sender = threading.Thread(target=console, daemon=True)
        sender.start()
        try:
            replay_cmd, args = _replay_args(f"{name}{SUFFIX}", "--duration", "3", "--wait", "5", "--base-port",
                                            str(topo.base_port), "--set", "heartbeat_hz=0")
            assert replay_cmd.main(args) == 0
        finally:
            stop.set()
            sender.join(2)
    assert len(replays) == 1
    sent = ConsoleSettings.from_app_config(replays[0])
    assert (sent.assist, sent.guidance_strength, sent.gesture, sent.estop) == (True, 0.7, "open", False)
    assert (sent.input_source, sent.recording, sent.task, sent.task_start) == ("replay", f"{name}{SUFFIX}",
                                                                              start["task"], start)
    assert len(sources) > 100 and all(s.startswith("replay:") for s in sources), set(sources)


def _run_args(*argv):
    import argparse

    from teleop_app.commands import run as run_cmd

    parser = argparse.ArgumentParser()
    run_cmd.add_arguments(parser)
    return run_cmd, parser.parse_args([*argv, "--insecure"])  # the test's buses are unsecured


def test_dexgen_run_input_replay_of_a_scene_sample_starts_the_robot_in_its_recorded_start(tmp_path, monkeypatch,
                                                                                         caplog):
    """`dexgen run --input replay FILE` sends a scene recording's start as `dexgen replay FILE` does, once the robot
    is up. The launched robot is a node on a thread here: the launcher only ticks while it waits for the scene."""
    import logging
    import time

    name = "cube_reorient_palm_up"
    start = recorded_start(name)
    topo, buses, robot, configs = _robot_and_app_config_listener(tmp_path)
    launched = []

    def supervise(launcher, duration_s=0.0, on_tick=None):  # the nodes it would start are the threads here
        launched.append([n.name for n in launcher.cfg.nodes])
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and (robot.scene is None or robot.scene.task != start["task"]):
            on_tick()
            time.sleep(0.2)

    monkeypatch.setattr("teleop_app.launcher.Launcher.run", supervise)
    run_cmd, args = _run_args("--input", "replay", f"{name}{SUFFIX}", "--headless", "--no-guidance",
                              "--base-port", str(topo.base_port))
    with NodeThreads((robot,), buses), caplog.at_level(logging.INFO):
        assert run_cmd.main(args) == 0
        scene = robot.scene
    assert launched == [["robot", "input", "retargeter"]]
    assert len(configs) == 1, "one app_config, as one pick in the page sends"
    extra = configs[0]["extra"]
    assert (extra["task"], extra["task_start"], extra["recording"]) == (start["task"], start, f"{name}{SUFFIX}")
    assert configs[0]["input_source"] == "replay" and configs[0]["object_name"] == start["object_name"]
    assert scene is not None and scene.task == start["task"], "the robot never started the recorded scene"
    assert (scene.start_index, scene.target_index) == (start["start_index"], start["target_index"])
    np.testing.assert_allclose(scene.hand_q_target, start["hand_q_target"], atol=1e-9)
    assert f"is a scene recording: task {start['task']} from its recorded start" in caplog.text


def test_dexgen_run_input_replay_of_a_bad_task_start_warns_and_launches_as_before(tmp_path, monkeypatch, caplog):
    import logging

    monkeypatch.setattr("teleop_app.recording.paths.DEFAULT_RECORDINGS_ROOT", tmp_path)
    write_bad_start_recording(tmp_path)
    launched = []
    monkeypatch.setattr("teleop_app.commands.launch.launch", lambda nodes, topo, duration_s, on_tick=None:
                        launched.append((nodes, on_tick)) or 0)
    run_cmd, args = _run_args("--input", "replay", "bad.dgrec", "--headless", "--no-guidance")
    with caplog.at_level(logging.INFO):
        assert run_cmd.main(args) == 0
    assert "bad.dgrec plays without its task scene" in caplog.text and "hand_q" in caplog.text
    [(nodes, on_tick)] = launched
    assert on_tick is None, "an unusable start must not be sent"
    assert "recording=bad.dgrec" in {n.name: n for n in nodes}["input"].overrides  # played as before


def test_dexgen_replay_of_a_scene_on_a_secured_rig_sends_its_settings_as_a_console():
    """On a secured rig (the CLI's default) only a console may put app/config: `dexgen replay` in the input slot
    sends the scene's settings on a bus of the console's role, and the robot's role hears them."""
    import argparse

    from teleop_app.commands import replay as replay_cmd

    topo = TopologyConfig(rig="scenesec", base_port=find_free_base_port(len(NODE_TABLE)), secure=True)
    parser = argparse.ArgumentParser()
    replay_cmd.add_arguments(parser)
    args = parser.parse_args([f"cube_reorient_palm_up{SUFFIX}", "--duration", "2", "--wait", "0", "--rig", topo.rig,
                              "--base-port", str(topo.base_port), "--set", "heartbeat_hz=0"])
    with Bus(topo.bus_for("robot"), node="robot") as bus:
        configs = []
        bus.subscribe(keys.APP_CONFIG, configs.append)
        assert replay_cmd.main(args) == 0
        time.sleep(0.2)
    assert len(configs) == 1 and configs[0]["input_source"] == "replay"
