"""dexgen eval tasks: the synthetic operator's inverse retargeting, the success criteria, a tiny end-to-end run, a bad
task name, and the same operator → retargeter → guidance chain over Zenoh."""
import argparse
import json
import time

import numpy as np
import pytest

from controller.grasps import GraspGenConfig, GraspKinematics, HoldCheckConfig, generate_grasps, squeeze_targets
from controller.model import GuidanceSettings
from controller.world import get_object
from retarget import Retargeter
from teleop_app.bus import MemoryBus
from teleop_app.evaluation.operator_episodes import TasksEvalConfig
from teleop_app.evaluation.tasks import run_tasks_eval, validate
from teleop_app.tasks.catalog import TASKS, functional_success, get_task, regrasp_success, reorient_success
from teleop_app.tasks.operator import InverseRetargeter, OperatorConfig, OperatorGlove

LONG_FINGER_TIPS = [4, 5, 6]  # robot_keypoints rows of the index, middle, ring tips (KEYPOINT_NAMES)


@pytest.fixture(scope="module")
def intended():
    """Squeezed targets of a few generated cube grasps: what the operator means to command."""
    cache = generate_grasps("cube_large", 6, GraspGenConfig(heuristic_fraction=1.0), seed=3, progress=False)
    kin = GraspKinematics(get_object("cube_large"), reach_cloud_size=0)
    return [squeeze_targets(kin, cache.grasp(i), HoldCheckConfig(tip_squeeze_m=0.02)) for i in range(len(cache))][:6]


def _glove_for(q_star, inverse, seconds=1.0):
    h = inverse.solve(q_star)
    return OperatorGlove(np.array([0.0, seconds]), np.array([h, h]), OperatorConfig.perfect().glove_config(0))


def test_noise_free_operator_retargets_near_the_intended_grasp(intended):
    """The key check of the inverse mapping: perfect glove frames of the intent come back as (nearly) the intent.

    Measured where the retargeter matches (its 8 keypoints: the middle links and tips); the joints themselves are
    looser (a finger's last joint is weakly pinned by tip + middle-link vectors); each retargeted hand must also be
    closer to its own intent than to any other intended grasp.
    """
    inverse = InverseRetargeter()
    rt = Retargeter.from_config("allegro_right")
    kp_err, q_out = [], []
    for q_star in intended:
        glove = _glove_for(q_star, inverse)
        rt.reset()  # a cold start, as the retargeter node has
        for k in range(50):
            res = rt.retarget(glove.sample(k / 50.0, seq=k).keypoints)
        want = rt.keypoint_positions(q_star)
        kp_err.append(np.linalg.norm(res.robot_keypoints - want, axis=1))
        q_out.append(res.robot_keypoints)
    kp_err = np.array(kp_err)
    assert kp_err.mean() < 0.015, f"keypoints {1e3 * kp_err.mean(0)} mm from the intent"
    assert np.median(kp_err[:, LONG_FINGER_TIPS]) < 0.015
    intents = np.array([rt.keypoint_positions(q) for q in intended])
    for i, kp in enumerate(q_out):
        d = np.linalg.norm(intents - kp, axis=2).mean(1)
        assert np.argmin(d) == i, (i, d)


def test_imperfect_operator_differs_but_stays_close(intended):
    """Tremor, noise, a pose offset and a smaller hand move the command, but not to a different grasp."""
    inverse = InverseRetargeter()
    q_star = intended[0]
    h = inverse.solve(q_star)
    perfect = OperatorGlove(np.array([0.0, 1.0]), np.array([h, h]), OperatorConfig.perfect().glove_config(1))
    noisy = OperatorGlove(np.array([0.0, 1.0]), np.array([h, h]), OperatorConfig().glove_config(1))
    kp_p, kp_n = perfect.sample(0.5).keypoints, noisy.sample(0.5).keypoints
    assert 0.001 < np.abs(kp_p - kp_n).max() < 0.05


def test_success_criteria_on_hand_made_states():
    base = dict(pos_err_m=0.01, rot_err_rad=0.2, hand_q_err_rad=0.3, tip_contacts=3, palm_contact=False)
    assert reorient_success(base)
    assert not reorient_success({**base, "rot_err_rad": 0.31})
    assert not reorient_success({**base, "pos_err_m": 0.031})
    assert regrasp_success(base)
    assert not regrasp_success({**base, "hand_q_err_rad": 0.6})
    assert not regrasp_success({**base, "pos_err_m": 0.02})
    assert not regrasp_success({**base, "rot_err_rad": 0.4})
    assert regrasp_success({**base, "rot_err_rad": 2.0}, symmetric=True)  # a ball's orientation does not count
    assert functional_success(base)
    assert not functional_success({**base, "tip_contacts": 2})
    assert functional_success({**base, "tip_contacts": 0, "palm_contact": True})
    assert not functional_success({**base, "rot_err_rad": 0.6})
    assert TASKS["regrasp_ball"].success({**base, "rot_err_rad": 2.0})
    assert not TASKS["regrasp_cylinder"].success({**base, "rot_err_rad": 2.0})


def test_bad_task_name_is_a_clear_error(tmp_path, capsys):
    from teleop_app.commands.eval_tasks import add_tasks_arguments, main_tasks

    with pytest.raises(ValueError, match="unknown task 'reorient_huge'.*reorient_large_up"):
        get_task("reorient_huge")
    p = argparse.ArgumentParser()
    add_tasks_arguments(p)
    rc = main_tasks(p.parse_args(["--out", str(tmp_path), "--tasks", "regrasp_ball,reorient_huge"]))
    assert rc == 2
    assert "unknown task 'reorient_huge'" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_tiny_run_writes_the_table(tmp_path):
    caches = tmp_path / "grasps"
    generate_grasps("ball", 30, GraspGenConfig(heuristic_fraction=0.1), seed=0, progress=False).save(caches / "ball.npz")
    cfg = TasksEvalConfig(tasks=("regrasp_ball",), trials=1, episode_s=0.6, hold_start_s=0.2, warmup_s=0.2, workers=1,
                          grasp_cache_dir=str(caches), guidance=GuidanceSettings(ddim_steps=2))
    out = tmp_path / "out"
    result = run_tasks_eval(cfg, out, progress=False)
    assert {p.name for p in out.iterdir()} == {"eval_tasks.csv", "eval_tasks.md", "eval_tasks.json"}
    rows = result["rows"]
    assert [(r["task"], r["condition"], r["n"]) for r in rows] == [("regrasp_ball", "teleop", 1),
                                                                  ("regrasp_ball", "teleop+dexgen", 1)]
    assert all(0.0 <= r["ttf_norm_mean"] <= 1.0 for r in rows)
    eps = result["episodes"]
    assert eps[0]["seed"] == eps[1]["seed"] and eps[0]["start"] == eps[1]["start"]  # shared between conditions
    assert eps[1]["correction_mm"] > 0 and eps[0]["correction_mm"] == 0  # only the assisted one went through DexGen
    md = (out / "eval_tasks.md").read_text()
    assert "| regrasp_ball | ball | " in md and "Regrasp (Ball)" not in md.split("\n")[0]
    assert "5/10 / 78%" in md  # the paper's numbers beside ours
    assert "regrasp_ball" in result["table"] and "teleop+dexgen" in result["table"]
    assert json.loads((out / "eval_tasks.json").read_text())["rows"][0]["task"] == "regrasp_ball"
    assert set(result["grasp_caches"]) == {"ball"} and len(result["grasp_caches"]["ball"]) == 16


def test_the_same_chain_over_zenoh(intended):
    """The synthetic operator's frames through the real RetargeterNode and GuidanceNode on Zenoh sessions give the
    same commands as the in-memory bus the evaluation uses, and the guidance node answers with an action."""
    from controller.world import HandKinematics
    from teleop_app.bus import Bus, find_free_base_port, keys
    from teleop_app.nodes.guidance import GuidanceNode, GuidanceNodeConfig
    from teleop_app.nodes.retargeter import RetargeterNode, RetargeterNodeConfig
    from teleop_app.topology import NODE_TABLE, TopologyConfig

    inverse = InverseRetargeter()
    h0, h1 = inverse.solve(intended[0]), inverse.solve(intended[1])
    glove = OperatorGlove(np.array([0.0, 0.2, 0.6]), np.array([h0, h0, h1]), OperatorConfig().glove_config(4))
    frames = [glove.sample(k / 50.0, seq=k + 1, t_s=100.0 + k / 50.0).to_message() for k in range(25)]

    mem = RetargeterNode(RetargeterNodeConfig(with_arm=False), MemoryBus())
    expected = []
    for f in frames:
        mem.bus.put(keys.GLOVE_FRAME, f)
        expected.append(mem.tick(0.02)["hand_q_target"])

    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    buses = {n: Bus(topo.bus_for(n), node=n) for n in ("retargeter", "input", "guidance", "robot")}
    try:
        node = RetargeterNode(RetargeterNodeConfig(with_arm=False), buses["retargeter"])
        gnode = GuidanceNode(GuidanceNodeConfig(guidance=GuidanceSettings(guidance_strength=0.05, ddim_steps=2)),
                             buses["guidance"])
        pub = buses["input"].publisher(keys.GLOVE_FRAME)
        state_pub = buses["robot"].publisher(keys.ROBOT_STATE)
        assert pub.wait_matched(5.0) and state_pub.wait_matched(5.0)
        got = []
        for f in frames:
            deadline = time.monotonic() + 3.0
            out = None
            while time.monotonic() < deadline:
                pub.put(f)
                time.sleep(0.01)
                out = node.tick(0.02)
                if out is not None and out["glove_seq"] == f["seq"]:
                    break
            assert out is not None and out["glove_seq"] == f["seq"], "a frame never became a command"
            got.append(out["hand_q_target"])
        np.testing.assert_allclose(np.array(got), np.array(expected), atol=1e-5)

        q = np.asarray(got[-1], dtype=float)
        state = dict(sim_time_s=0.0, hand_q=q, hand_qd=np.zeros(16), hand_q_target=q,
                     keypoints=HandKinematics().keypoints(q), arm_q=np.zeros(7), arm_q_target=np.zeros(7),
                     object_name="cube_large", object_pos=np.zeros(3), object_quat=np.array([1.0, 0, 0, 0]),
                     contacts={}, command_source="teleop", stale=False)
        action = None
        deadline = time.monotonic() + 5.0
        while action is None and time.monotonic() < deadline:
            state_pub.publish(**state)
            pub.put(frames[-1])
            node.tick(0.02)  # republishes the newest command on the bus
            time.sleep(0.02)
            action = gnode.tick()
        assert action is not None, "the guidance node never acted on the operator's command"
        assert np.all(np.isfinite(action["hand_q_target"])) and action["keypoint_offsets"].shape == (2, 8, 3)
    finally:
        for b in buses.values():
            b.close()


def test_the_guidance_node_of_the_task_episodes_takes_the_guidance_settings(tmp_path):
    import torch

    from helpers import save_toy_checkpoint
    from teleop_app.evaluation.operator_episodes import EpisodeWorker

    torch.manual_seed(0)
    ckpt = save_toy_checkpoint(tmp_path / "ckpt")
    settings = GuidanceSettings(checkpoint=str(ckpt), command_motion="inverse_dynamics", command_squeeze=0.5,
                                command_filter=0.3)
    node, _ = EpisodeWorker(TasksEvalConfig(guidance=settings)).guidance()
    assert node.cfg.guidance == settings and node.policy is not None
    bad = GuidanceSettings(checkpoint=str(ckpt), command_motion="fk", command_squeeze=0.5)
    with pytest.raises(ValueError, match="command_squeeze"):  # checked before any worker starts
        validate(TasksEvalConfig(tasks=("regrasp_ball",), guidance=bad))
    with pytest.raises(ValueError, match="checkpoint"):
        validate(TasksEvalConfig(tasks=("regrasp_ball",), guidance=GuidanceSettings(checkpoint=str(tmp_path / "no"))))


def test_the_chain_applies_targets_through_the_robot_limits():
    """Issue 27: the task evaluation's chain applies a decision as the robot node does: a target jump moves the hand
    at most the rated speed (times the resume ramp after the start), the wrist stays in the robot's box."""
    from controller.world import HAND_QD_MAX, World, WorldConfig
    from teleop_app.evaluation.chain import OperatorChain
    from teleop_app.nodes.robot import CommandDecision
    from teleop_app.nodes.robot_safety import SafetyConfig

    world = World(WorldConfig(object_name=None, with_arm=False))
    chain = OperatorChain(TasksEvalConfig(), glove=None, assisted=False, seed=0, hand_base=world.hand_base_pose())
    q0, far = world.hand_target.copy(), np.full(16, 1.2)
    pos, quat = world.hand_base_pose()
    decision = CommandDecision(far, None, (pos + np.array([5.0, 0.0, 0.0]), quat), "teleop", False)
    chain.apply(world, decision)
    step = np.abs(world.hand_target - q0)
    assert np.all(step <= HAND_QD_MAX * chain.dt * SafetyConfig().resume_min_fraction + 1e-9) and step.max() > 0
    assert world.hand_base_pose()[0][0] <= SafetyConfig().wrist_max_m[0] + 1e-6  # the box, not 5 m out
    assert chain.limit_counts()["hand_speed"] == 1


def test_the_mpc_condition_is_the_privileged_operator_on_the_same_trials(tmp_path):
    """`--set 'conditions=["teleop","mpc"]'`: the MPC expert sets the targets itself on the teleop trials' seeds,
    start and target grasps; the teleop records do not change for it; the table gets its columns."""
    caches = tmp_path / "grasps"
    generate_grasps("ball", 30, GraspGenConfig(heuristic_fraction=0.1), seed=0, progress=False).save(caches / "ball.npz")
    base = dict(tasks=("regrasp_ball",), trials=1, episode_s=0.6, hold_start_s=0.2, warmup_s=0.2, workers=1,
                grasp_cache_dir=str(caches))
    with_mpc = run_tasks_eval(TasksEvalConfig(**base, conditions=("teleop", "mpc"), mpc=("rollouts=4",)),
                              tmp_path / "a", progress=False)
    alone = run_tasks_eval(TasksEvalConfig(**base, conditions=("teleop",)), tmp_path / "b", progress=False)
    teleop, mpc = (next(e for e in with_mpc["episodes"] if e["condition"] == c) for c in ("teleop", "mpc"))
    assert (mpc["seed"], mpc["start"], mpc["target"]) == (teleop["seed"], teleop["start"], teleop["target"])
    assert mpc["plan_ms_p50"] > 0 and mpc["operator_scale"] is None and "plan_ms_p50" not in teleop
    same = {k: v for k, v in teleop.items() if k != "wall_s"}
    assert same == {k: v for k, v in alone["episodes"][0].items() if k != "wall_s"}
    assert [r["condition"] for r in with_mpc["rows"]] == ["teleop", "mpc"]
    assert "MPC (privileged) SR" in with_mpc["markdown"] and "| teleop + DexGen SR |" not in with_mpc["markdown"]
    for bad, why in ((dict(conditions=("teleop", "nosuch")), "conditions"), (dict(conditions=()), "conditions"),
                     (dict(conditions=("mpc",), mpc=("nosuch=1",)), "nosuch"),
                     (dict(conditions=("mpc",), tasks=("screwdriver",)), "single-stage")):
        with pytest.raises(ValueError, match=why):
            validate(TasksEvalConfig(**{**base, **bad}))
