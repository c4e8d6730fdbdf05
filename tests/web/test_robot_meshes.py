"""The robot's own meshes (example-robot-data): the URDF's link frames are our MJCF's body frames, the hand is the right
one, and the scene draws every link as a mesh posed from MuJoCo (robot opaque, ghosts translucent), cheaply."""
import time

import mujoco
import numpy as np
import pytest
import viser

from controller.world import (
    ARM_HOME_Q,
    ARM_JOINT_NAMES,
    ARM_Q_LOWER,
    ARM_Q_UPPER,
    DEFAULT_HAND_Q,
    HAND_JOINT_NAMES,
    HAND_Q_LOWER,
    HAND_Q_UPPER,
    SceneConfig,
    build_scene,
)
from web.robot_meshes import (
    ALLEGRO_BODIES,
    ALLEGRO_JOINTS,
    ALLEGRO_LEFT_URDF,
    ALLEGRO_RIGHT_URDF,
    PANDA_BODIES,
    PANDA_JOINTS,
    PANDA_URDF,
    erd_root,
    parse_urdf,
    robot_mesh_parts,
    urdf_link_poses,
)
from web.scene import GHOST_GUIDED, GHOST_TARGET, GHOST_TELEOP, ROBOT, RobotPose, SceneView, SceneViewConfig

# tests/controller/test_world_fk.py checks our MJCF against the robot-facts tables to 1e-6 m; the tables round the
# URDF's thumb angles (rpy 0 −1.658 −1.571 for −1.65806 −1.5708), which moves the thumb links by ≈ 0.02 mm. So the
# URDF file's frames match the MJCF's bodies to this, and the left hand's miss by centimetres.
POS_TOL_M = 5e-5
ROT_TOL = 1e-3


@pytest.fixture(scope="module")
def arm_model():
    return build_scene(SceneConfig(with_arm=True, object_name="cube_large"))


def _frame_errors(model, rel, bodies, joints, n=60, seed=0):
    """Worst position (m) and rotation-matrix entry error between the URDF's link frames (FK from the root, placed
    where our root body is) and our MJCF's bodies, over random joint configurations within the limits."""
    urdf = parse_urdf(erd_root() / rel)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    qadr = {n: model.jnt_qposadr[model.joint(n).id] for n in (*HAND_JOINT_NAMES, *ARM_JOINT_NAMES)
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) >= 0}
    worst_pos = worst_rot = 0.0
    for k in range(n):
        q = np.concatenate([rng.uniform(HAND_Q_LOWER, HAND_Q_UPPER), rng.uniform(ARM_Q_LOWER, ARM_Q_UPPER)])
        if k == 0:
            q = np.concatenate([np.clip(np.zeros(16), HAND_Q_LOWER, HAND_Q_UPPER), ARM_HOME_Q])
        for name, v in zip((*HAND_JOINT_NAMES, *ARM_JOINT_NAMES), q):
            if name in qadr:
                data.qpos[qadr[name]] = v
        mujoco.mj_kinematics(model, data)
        root = model.body(bodies[urdf.root]).id
        base = np.eye(4)
        base[:3, :3], base[:3, 3] = data.xmat[root].reshape(3, 3), data.xpos[root]
        poses = urdf_link_poses(urdf, {uj: data.qpos[qadr[mj]] for uj, mj in joints.items()}, base)
        for link, body in bodies.items():
            b = model.body(body).id
            worst_pos = max(worst_pos, float(np.linalg.norm(poses[link][:3, 3] - data.xpos[b])))
            worst_rot = max(worst_rot, float(np.abs(poses[link][:3, :3] - data.xmat[b].reshape(3, 3)).max()))
    return worst_pos, worst_rot


@pytest.mark.parametrize("with_arm", [True, False], ids=["on_arm", "mocap_wrist"])
def test_allegro_urdf_frames_are_our_hand_bodies_and_it_is_the_right_hand(with_arm):
    model = build_scene(SceneConfig(with_arm=with_arm, object_name=None))
    pos, rot = _frame_errors(model, ALLEGRO_RIGHT_URDF, ALLEGRO_BODIES, ALLEGRO_JOINTS)
    assert pos <= POS_TOL_M and rot <= ROT_TOL, f"right hand: {pos * 1e3:.3f} mm, {rot:.2e}"
    left_pos, _ = _frame_errors(model, ALLEGRO_LEFT_URDF, ALLEGRO_BODIES, ALLEGRO_JOINTS, n=5)
    assert left_pos > 0.01, "the left hand's URDF matches too: this check cannot tell the hands apart"


def test_panda_urdf_frames_are_our_arm_bodies(arm_model):
    pos, rot = _frame_errors(arm_model, PANDA_URDF, PANDA_BODIES, PANDA_JOINTS)
    assert pos <= POS_TOL_M and rot <= ROT_TOL, f"panda: {pos * 1e3:.3f} mm, {rot:.2e}"


def test_every_link_has_its_mesh_decimated_and_the_cache_gives_the_same(arm_model, tmp_path):
    t0 = time.perf_counter()
    parts = robot_mesh_parts(arm_model, 1500, 600, tmp_path)
    made_s = time.perf_counter() - t0
    bodies = {p.body for p in parts}
    assert bodies == set(ALLEGRO_BODIES.values()) | set(PANDA_BODIES.values())
    faces = {}
    for p in parts:
        assert p.faces.max() < len(p.vertices) and np.isfinite(p.vertices).all()
        faces[(p.body, p.key.split(":")[0])] = faces.get((p.body, p.key.split(":")[0]), 0) + len(p.faces)
    # Decimation stops short where a mesh's boundary does not let it go further (the Allegro's palm: 986 of 600).
    for prefix, budget in (("panda/", 1500), ("allegro/", 600)):
        counts = [n for (b, _), n in faces.items() if b.startswith(prefix)]
        assert max(counts) <= 2 * budget and sum(counts) <= 1.1 * budget * len(counts), (prefix, counts)
    assert not any(f.startswith("hand.dae") for _, f in faces), "the Panda's gripper is drawn under the Allegro"
    # The Panda's shells are white, its joint caps dark; the Allegro's links dark and its tips white (its URDF).
    assert {p.rgb for p in parts if p.body == "panda/link4"} == {(232, 234, 236), (60, 60, 64)}
    assert {p.rgb for p in parts if p.body == "allegro/index_link1"} == {(51, 51, 51)}
    t0 = time.perf_counter()
    again = robot_mesh_parts(arm_model, 1500, 600, tmp_path)
    read_s = time.perf_counter() - t0
    assert len(list(tmp_path.iterdir())) == 1
    assert [(p.key, p.body) for p in again] == [(p.key, p.body) for p in parts]
    for a, b in zip(parts, again):
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.faces, b.faces)
        np.testing.assert_allclose(a.offset, b.offset)
    print(f"mesh parts: made in {made_s:.2f} s, read back in {read_s * 1e3:.0f} ms")


def _body_pose(data, body_id, offset):
    R = data.xmat[body_id].reshape(3, 3)
    return data.xpos[body_id] + R @ offset[:3, 3]


def test_scene_draws_links_as_meshes_posed_from_mujoco(arm_model, tmp_path):
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    view = SceneView(server, arm_model, SceneViewConfig(mesh_cache_dir=str(tmp_path)))
    try:
        assert view.meshes is not None
        # Every Panda and Allegro body is drawn by a mesh, none by the MJCF's primitives (only object and mount are).
        meshed = {arm_model.body(b).id for b in view.meshes.bodies}
        primitive_geoms = np.concatenate(list(view.primitive_instances(ROBOT).values()))
        assert not meshed & set(arm_model.geom_bodyid[primitive_geoms].tolist())
        assert {arm_model.body(int(b)).name for b in arm_model.geom_bodyid[primitive_geoms]} == \
            {"panda/hand_mount", "object"}
        q_teleop = DEFAULT_HAND_Q + 0.3
        view.update(RobotPose(hand_q=DEFAULT_HAND_Q, arm_q=ARM_HOME_Q + 0.1), teleop_q=q_teleop, guided_q=None)
        # The robot's instances sit where MuJoCo puts their bodies; the teleop ghost's follow its own joints.
        d = view.posed(ROBOT)
        for b in view.meshes.batches.values():
            for i, layer in enumerate(b.layers):
                data = view.posed(layer)
                if layer in view.meshes.hidden:
                    continue
                np.testing.assert_allclose(b.sent[0][i], _body_pose(data, b.bodies[i], b.offsets[i]), atol=1e-5)
        robot_tips = view.meshes.world_positions(ROBOT)
        ghost_tips = view.meshes.world_positions(GHOST_TELEOP)
        assert len(ghost_tips) and np.abs(view.posed(GHOST_TELEOP).qpos - d.qpos).max() > 0.1
        assert len(robot_tips) > len(ghost_tips)  # the ghosts are the hand only
        # Shown and hidden per ghost, in the same handles: hidden instances get scale 0.
        assert view.ghost_visible(GHOST_TELEOP) and not view.ghost_visible(GHOST_GUIDED)
        assert not view.ghost_visible(GHOST_TARGET)
        for b in view.meshes.batches.values():
            if b.layers[0] == ROBOT:
                assert b.handle.opacity is None  # the robot is opaque
                continue
            scales = np.asarray(b.handle.batched_scales)[:, 0]
            assert set(scales[[n == GHOST_TELEOP for n in b.layers]]) == {1.0}
            assert set(scales[[n != GHOST_TELEOP for n in b.layers]]) == {0.0}
        # A still robot sends nothing: no handle is written again.
        sent = {k: b.sent for k, b in view.meshes.batches.items()}
        view.update(RobotPose(hand_q=DEFAULT_HAND_Q, arm_q=ARM_HOME_Q + 0.1), teleop_q=q_teleop, guided_q=None)
        assert all(view.meshes.batches[k].sent is s for k, s in sent.items())
    finally:
        view.remove()
        server.stop()


def test_without_example_robot_data_the_scene_falls_back_to_primitives(arm_model, monkeypatch):
    import web.scene

    def missing(*_a, **_k):
        raise FileNotFoundError("example-robot-data is not installed")

    monkeypatch.setattr(web.scene, "robot_mesh_parts", missing)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    view = SceneView(server, arm_model)
    try:
        assert view.meshes is None and "robot/box" in view.nodes
        view.update(RobotPose(hand_q=DEFAULT_HAND_Q, arm_q=ARM_HOME_Q), teleop_q=DEFAULT_HAND_Q, guided_q=None)
        assert view.ghost_visible(GHOST_TELEOP)
    finally:
        view.remove()
        server.stop()


def test_instance_colours_are_sent_linear_so_the_table_shows_its_own_colour(arm_model, tmp_path):
    """Issue 25.1's washed-out view: three.js reads a batched mesh's instance colours as linear light, so the MJCF's
    sRGB colours sent as they were came out pale (the table's brown as (220, 215, 209)). They go out decoded."""
    from web.geometry import instance_rgb

    brown = np.array([[140, 115, 89]])
    assert instance_rgb(brown).tolist() == [[67, 44, 25]]  # the sRGB transfer function, decoded
    assert instance_rgb(np.array([[0, 0, 0], [255, 255, 255]])).tolist() == [[0, 0, 0], [255, 255, 255]]
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    view = SceneView(server, arm_model, SceneViewConfig(mesh_cache_dir=str(tmp_path)))
    try:
        table = arm_model.geom("table/top").id
        boxes = view.primitive_instances("static")["box"]
        sent = np.asarray(view.nodes["static/box"].batched_colors)[list(boxes).index(table)]
        assert sent.tolist() == instance_rgb(np.round(arm_model.geom_rgba[[table], :3] * 255)).tolist()[0]
        robot_hand = next(b for k, b in view.meshes.batches.items() if k.startswith("link_1.0"))
        assert np.asarray(robot_hand.handle.batched_colors).tolist()[0] == instance_rgb(np.array([[51, 51, 51]]))[0].tolist()
    finally:
        view.remove()
        server.stop()


def test_loading_banner_says_what_the_page_waits_for():
    from web.loading import NO_STATE, loading_text

    assert loading_text(None) == NO_STATE
    assert "regrasp_ball" in loading_text({"scene": {"task": "regrasp_ball", "pending": True}})
    assert loading_text({"scene": {"task": "regrasp_ball", "pending": False}}) == ""
    assert loading_text({"command_source": "teleop"}) == ""
