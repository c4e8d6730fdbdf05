"""The robot node sets up an operator task as `dexgen eval tasks` starts a trial: the task's object in the hand in a
cached start grasp, the task's palm orientation, a target grasp in robot/state (issue 15, item 1)."""
import numpy as np
import pytest

from controller.grasps import GraspGenConfig, generate_grasps
from controller.world import WorldConfig
from controller.world.transforms import quat_to_matrix
from teleop_app.bus import keys
from teleop_app.eval_tasks.runner import _MemoryBus
from teleop_app.eval_tasks.scenes import TaskScenesConfig
from teleop_app.eval_tasks.tasks import TASKS
from teleop_app.nodes.robot import RobotNode, RobotNodeConfig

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
    bus = _MemoryBus()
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
    assert "regrasp_ball: error" in node._status()
