"""The robot node sets up an operator task as `dexgen eval tasks` starts a trial: the task's object in the hand in a
cached start grasp, the task's palm orientation, a target grasp in robot/state (issue 15, item 1)."""
import numpy as np
import pytest

from controller.grasps import GraspGenConfig, generate_grasps
from controller.world import WorldConfig
from controller.world.transforms import quat_to_matrix
from helpers import NodeThreads, watch_in_hand
from teleop_app.bus import MemoryBus, keys
from teleop_app.nodes.robot import RobotNode, RobotNodeConfig
from teleop_app.tasks.catalog import TASKS
from teleop_app.tasks.scenes import TaskScenesConfig

BASE = dict(assist=False, guidance_strength=0.05, ddim_steps=10, mode="default", input_source="synthetic",
            estop=False)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("grasps")
    # Unfiltered (no hold check) to keep the test quick; the node loads a cache as it finds it.
    generate_grasps("cube_small", 300, GraspGenConfig(heuristic_fraction=0.1), seed=0,
                    progress=False).save(root / "cube_small.npz")
    return TaskScenesConfig(grasp_cache_dir=str(root), app_cache_dir=str(root / "app"))


def node_for(scenes, with_arm):
    bus = MemoryBus()
    node = RobotNode(RobotNodeConfig(world=WorldConfig(with_arm=with_arm, object_name="cube_large"),
                                     scenes=scenes, reset_hold_s=0.5), bus)
    return node, bus.latest(keys.APP_CONFIG)


def send(config, task, reset_seq=0, object_name="cube_large", seq=[0]):  # noqa: B006 - a message counter
    seq[0] += 1
    config.value = dict(BASE, object_name=object_name, seq=seq[0], extra={"task": task, "reset_seq": reset_seq})


@pytest.mark.parametrize("with_arm", [False, True], ids=["mocap", "arm"])
def test_choosing_a_task_sets_object_palm_and_start_grasp(scenes, with_arm):
    node, config = node_for(scenes, with_arm)
    send(config, "free")
    s = node.tick()
    assert s["object_name"] == "cube_large" and s["scene"]["task"] == "free"
    task = TASKS["reorient_small_down"]
    send(config, task.name)  # the console's Task panel (object_name may still say the old object)
    assert node.scenes.wait(task.name, 30.0)
    for _ in range(100):  # 1 s: the reset pose is held 0.5 s, then holding still keeps the grasp
        s = node.tick()
    scene = s["scene"]
    assert s["object_name"] == "cube_small" == task.object_name
    assert scene["task"] == task.name and scene["wrist"] == "palm_down" and scene["reset_count"] == 1
    # Palm down: the hand's palm normal (hand base x) points at the floor.
    palm_normal = quat_to_matrix(s["hand_base_quat"])[:, 0]
    np.testing.assert_allclose(palm_normal, [0, 0, -1], atol=1e-2)
    # The object is in the hand, held by the start grasp (palm down: only the fingers keep it up).
    c = s["contacts"]
    assert c["hand_object_contact"] and not c["object_on_table"]
    assert sum(c["fingertip_contact"]) + c["palm_contact"] >= 2, c
    pos_hand, _ = node.world.object_pose_in_hand()
    assert np.linalg.norm(pos_hand - node.scene.object_pos_hand) < 0.02
    # The target grasp travels in the state (the console draws it as the third ghost).
    assert len(scene["target_hand_q"]) == 16 and len(scene["target_object_quat"]) == 4
    assert scene["start_index"] != scene["target_index"]
    # Reset while a task runs: a new trial of it (the reset counter moves on, same object and wrist).
    send(config, task.name, reset_seq=1)
    s = node.tick()
    assert s["scene"]["reset_count"] == 2 and s["object_name"] == "cube_small" and s["command_source"] == "reset"
    # Back to free: the object picker rules again.
    send(config, "free", reset_seq=1, object_name="ball")
    s = node.tick()
    assert s["scene"]["task"] == "free" and s["object_name"] == "ball"


def test_unknown_task_or_missing_grasps_keep_the_scene_and_say_so(scenes, tmp_path, caplog):
    node, config = node_for(TaskScenesConfig(grasp_cache_dir=str(tmp_path), app_cache_dir=str(tmp_path / "app"),
                                             app_grasps=0), with_arm=False)
    send(config, "no_such_task")
    s = node.tick()
    assert s["scene"]["task"] == "free" and "unknown task" in caplog.text
    send(config, "regrasp_ball")  # no cache, and 0 grasps to generate: an error, the node keeps running
    node.scenes.wait("regrasp_ball", 30.0)
    s = node.tick()
    assert s["object_name"] == "cube_large" and node.scenes.status("regrasp_ball").startswith("error")
    assert "regrasp_ball: error" in node.status()


def test_the_task_demo_manipulates_the_object_in_the_hand(scenes):
    """Issue 15, item 11: the default synthetic script ("task") operates on the robot's task: the object stays held
    while the hand turns it toward the target grasp (robot, input and retargeter nodes over Zenoh)."""

    from teleop_app.bus import Bus, find_free_base_port
    from teleop_app.nodes.input import InputNode, InputNodeConfig
    from teleop_app.nodes.retargeter import RetargeterNode, RetargeterNodeConfig
    from teleop_app.topology import NODE_TABLE, TopologyConfig

    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    buses = [Bus(topo.bus_for(n), node=n) for n in ("robot", "input", "retargeter")]
    robot = RobotNode(RobotNodeConfig(world=WorldConfig(with_arm=False, object_name="cube_large"),
                                      task="reorient_small_up", scenes=scenes, heartbeat_hz=0.5,
                                      require_config=False), buses[0])  # no console here: run on its defaults
    assert robot.scenes.wait("reorient_small_up", 30.0)
    glove = InputNode(InputNodeConfig(script="task", follow_config=False, heartbeat_hz=0.0), buses[1])
    retarget = RetargeterNode(RetargeterNodeConfig(with_arm=False), buses[2])
    states = buses[2].latest(keys.ROBOT_STATE)  # read what the robot publishes, not its world (another thread's)
    with NodeThreads((robot, glove, retarget), buses):
        assert wait_until(lambda: ((states.get(0.5) or {}).get("scene") or {}).get("task") == "reorient_small_up",
                          10.0)
        seen = watch_in_hand(states, 10.0)
        described = glove.describe()
    assert "teleop" in seen["sources"], (f"the glove never drove the hand ({set(seen['sources'])}, "
                                         f"{glove.stats.published} frames, {retarget.published} commands, "
                                         f"{glove.status})")
    assert glove.stats.published > 50 and "robot's task" in described
    assert all(seen["held"]), "the object left the hand during the demo"
    assert max(seen["turned"]) > 0.15, f"the object never turned in the hand (max {max(seen['turned']):.2f} rad)"


def wait_until(pred, timeout_s):
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


def test_a_recorded_start_is_used_as_it_is_and_a_bad_one_is_refused(scenes, caplog):
    """Issue 15, item 11: app_config's task_start (a scene recording's) is the start the robot sets up, at every
    reset; a malformed one is warned about and the task's grasps are drawn instead."""
    from teleop_app.recording import DEFAULT_RECORDINGS_ROOT, read_recording

    recorded = read_recording(DEFAULT_RECORDINGS_ROOT / "cube_reorient_palm_up.dgrec").header.meta["task_start"]
    node, config = node_for(scenes, with_arm=False)

    def send_start(start, reset_seq=0, seq=[100]):  # noqa: B006 - a message counter
        seq[0] += 1
        config.value = dict(BASE, object_name="cube_large", seq=seq[0],
                            extra={"task": start["task"], "task_start": start, "reset_seq": reset_seq})

    send_start(recorded)
    s = node.tick()
    assert s["scene"]["task"] == recorded["task"] and s["scene"]["start_index"] == recorded["start_index"]
    np.testing.assert_allclose(node.world.hand_target, recorded["hand_q_target"], atol=1e-9)
    send_start(recorded, reset_seq=1)  # Reset: the same recorded start again
    s = node.tick()
    assert s["scene"]["reset_count"] == 2 and s["scene"]["target_index"] == recorded["target_index"]
    np.testing.assert_allclose(node.world.hand_target, recorded["hand_q_target"], atol=1e-9)
    # A malformed start (15 joints): warned, and the task starts from drawn grasps of the small cube's cache.
    bad = dict(recorded, task="reorient_small_up", object_name="cube_small", hand_q=[0.0] * 15)
    send_start(bad, reset_seq=2)
    assert node.scenes.wait("reorient_small_up", 30.0)
    s = node.tick()
    assert "task_start is unusable" in caplog.text and "hand_q" in caplog.text
    assert s["scene"]["task"] == "reorient_small_up" and s["object_name"] == "cube_small"
