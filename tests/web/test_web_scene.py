"""web.scene without a browser: meshes are created once, updates only re-pose them, poses match MuJoCo, and the update rate."""
import logging
import time

import mujoco
import numpy as np
import pytest
import viser

from controller.world import ARM_HOME_Q, DEFAULT_HAND_Q, SceneConfig, build_scene
from web.geometry import unit_box, unit_cylinder, unit_sphere
from web.scene import GHOST_GUIDED, GHOST_TELEOP, RobotPose, SceneView, SceneViewConfig

PRIMITIVES_ONLY = SceneViewConfig(robot_meshes=False)  # the MJCF's own geoms for every body (tests of that path)

log = logging.getLogger(__name__)


@pytest.fixture(scope="module")
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def model():
    return build_scene(SceneConfig(with_arm=True, object_name="cube_large"))


def pose(i: int = 0) -> RobotPose:
    return RobotPose(hand_q=DEFAULT_HAND_Q + 0.2 * np.sin(0.1 * i), arm_q=ARM_HOME_Q + 0.05 * np.sin(0.05 * i),
                     object_pos=np.array([0.55, 0.0, 0.3 + 0.01 * np.sin(0.1 * i)]),
                     object_quat=np.array([1.0, 0.0, 0.0, 0.0]))


@pytest.mark.parametrize("mesh", [unit_box(), unit_sphere(), unit_cylinder()], ids=["box", "sphere", "cylinder"])
def test_unit_meshes_are_closed_and_face_outward(mesh):
    v, f = mesh.vertices.astype(float), mesh.faces
    assert f.max() < len(v)
    tri = v[f]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centroids = tri.mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", normals, centroids) > 0), "a face points inward"
    # Closed: every edge is shared by exactly two faces, in opposite directions.
    edges = {}
    for a, b, c in f:
        for e in ((a, b), (b, c), (c, a)):
            edges[e] = edges.get(e, 0) + 1
    assert all(edges.get((b, a)) == 1 for (a, b) in edges)


def test_scene_holds_robot_object_table_and_both_ghosts(server, model):
    view = SceneView(server, model, PRIMITIVES_ONLY)
    try:
        for name in ("robot/box", "robot/sphere", "robot/cylinder", "static/box",
                     "ghost_teleop/sphere", "ghost_guided/sphere", "arrows/commanded", "arrows/guided"):
            assert name in view.nodes, name
        # Every geom is drawn: each capsule is one cylinder plus two spheres.
        n_inst = sum(len(h.batched_positions) for k, h in view.nodes.items()
                     if k.startswith(("robot/", "static/")) and hasattr(h, "batched_positions"))
        n_caps = int(np.sum(model.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE))
        assert n_inst == model.ngeom + 2 * n_caps
        # Ghosts hold only the hand's geoms.
        hand_geoms = sum(model.body(int(model.geom_bodyid[g])).name.startswith("allegro/") for g in range(model.ngeom))
        n_ghost = sum(len(view.nodes[f"ghost_teleop/{p}"].batched_positions) for p in ("box", "sphere", "cylinder"))
        hand_caps = sum(model.body(int(model.geom_bodyid[g])).name.startswith("allegro/")
                        and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE for g in range(model.ngeom))
        assert n_ghost == hand_geoms + 2 * hand_caps
    finally:
        view.remove()


def test_meshes_created_once_and_poses_follow_mujoco(server, model):
    view = SceneView(server, model, PRIMITIVES_ONLY)
    try:
        created = view.stats.meshes_created
        handles = dict(view.nodes)
        q_teleop = DEFAULT_HAND_Q + 0.3
        for i in range(20):
            view.update(pose(i), teleop_q=q_teleop, guided_q=None)
        assert view.stats.meshes_created == created
        assert view.nodes == handles, "update must re-pose the same handles, not make new ones"
        assert view.ghost_visible(GHOST_TELEOP) and not view.ghost_visible(GHOST_GUIDED)
        # The palm box of the robot sits where MuJoCo puts it for this pose.
        p = pose(19)
        d = mujoco.MjData(model)
        for names, q in (([f"allegro/j{i}" for i in range(16)], p.hand_q),
                         ([f"panda/joint{i}" for i in range(1, 8)], p.arm_q)):
            for n, v in zip(names, q):
                d.qpos[model.jnt_qposadr[model.joint(n).id]] = v
        mujoco.mj_kinematics(model, d)
        palm = model.geom("allegro/palm").id
        positions = view.nodes["robot/box"].batched_positions
        assert np.min(np.linalg.norm(positions - d.geom_xpos[palm], axis=1)) < 1e-5
        # The teleop ghost's fingers are posed with its own joint targets, so its tips differ from the robot's.
        ghost = view.nodes["ghost_teleop/sphere"].batched_positions
        robot = view.nodes["robot/sphere"].batched_positions
        tip = d.geom_xpos[model.geom("allegro/index_tip").id]
        assert np.min(np.linalg.norm(robot - tip, axis=1)) < 1e-5
        assert np.min(np.linalg.norm(ghost - tip, axis=1)) > 1e-3
    finally:
        view.remove()


def test_arrows_run_from_the_tips_along_the_offsets(server, model):
    view = SceneView(server, model)
    try:
        kp = np.tile(np.array([[0.0, 0.0, 0.1]]), (8, 1))
        dx_in = np.zeros((2, 8, 3))
        dx_in[-1, :, 0] = 0.01
        dx_guided = np.zeros((2, 8, 3))
        view.update(pose(), teleop_q=DEFAULT_HAND_Q, guided_q=DEFAULT_HAND_Q, keypoints=kp,
                    input_offsets=dx_in, guided_offsets=dx_guided)
        cmd = view.nodes["arrows/commanded"].points
        guided = view.nodes["arrows/guided"].points
        assert cmd.shape == (4, 2, 3) and view.nodes["arrows/commanded"].visible
        length = np.linalg.norm(cmd[:, 1] - cmd[:, 0], axis=1)
        assert np.allclose(length, 0.01 * view.cfg.arrow_scale, atol=1e-6)
        assert np.allclose(guided[:, 1], guided[:, 0])
        view.update(pose(), teleop_q=None, guided_q=None)
        assert not view.nodes["arrows/guided"].visible and not view.ghost_visible(GHOST_GUIDED)
    finally:
        view.remove()


def test_mocap_model_and_object_rebuild(server):
    view = SceneView(server, build_scene(SceneConfig(with_arm=False, object_name="ball")))
    try:
        base = np.array([0.4, 0.1, 0.6])
        view.update(RobotPose(hand_q=DEFAULT_HAND_Q, hand_base_pos=base, hand_base_quat=np.array([1.0, 0, 0, 0])))
        pos, _ = view.hand_base_pose()
        assert np.allclose(pos, base)
        before = view.stats.meshes_created
        view.set_model(build_scene(SceneConfig(with_arm=False, object_name="long_box")))
        assert view.stats.meshes_created > before
    finally:
        view.remove()


def test_pose_update_rate(server, model):
    """The scene re-poses (3 × mj_kinematics + ~20 handle writes) far above 30 fps on one core."""
    view = SceneView(server, model)
    try:
        rng = np.random.default_rng(1)
        view.update(pose())
        n = 200
        t0 = time.perf_counter()
        for i in range(n):
            view.update(pose(i), teleop_q=DEFAULT_HAND_Q + 0.1, guided_q=DEFAULT_HAND_Q - 0.1,
                        keypoints=np.zeros((8, 3)), input_offsets=rng.normal(size=(2, 8, 3)) * 0.01,
                        guided_offsets=rng.normal(size=(2, 8, 3)) * 0.01)
        fps = n / (time.perf_counter() - t0)
        log.info("scene pose updates: %.0f fps", fps)
        print(f"scene pose updates: {fps:.0f} fps")
        assert fps >= 60, f"only {fps:.0f} pose updates/s"
    finally:
        view.remove()


def _label_box(view, ghost: str, cam_pos, look_at, size=(760, 540), fov_deg=75.0) -> tuple[float, ...]:
    """The screen box (x0, y0, x1, y1, px) of a ghost's label as the page draws it: a pinhole camera with up +z
    (Viser's fov is vertical), the label's anchor, 12 CSS px per em at its font scale, ~0.6 em per character."""
    h = view.nodes[f"labels/{'teleop' if ghost == GHOST_TELEOP else 'guided'}"]
    cam_pos, look_at = np.asarray(cam_pos, float), np.asarray(look_at, float)
    fwd = (look_at - cam_pos) / np.linalg.norm(look_at - cam_pos)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    rel = np.asarray(h.position, float) - cam_pos
    depth = rel @ fwd
    f = 0.5 * size[1] / np.tan(np.radians(fov_deg) / 2)
    x, y = size[0] / 2 + f * (rel @ right) / depth, size[1] / 2 - f * (rel @ up) / depth
    em = 12.0 * view.cfg.label_font_scale
    w, hgt = 0.6 * em * len(str(h.text)), 1.3 * em
    vert, horiz = str(h.anchor).split("-")
    x0 = {"left": x, "center": x - w / 2, "right": x - w}[horiz]
    y0 = {"top": y, "center": y - hgt / 2, "bottom": y - hgt}[vert]
    return x0, y0, x0 + w, y0 + hgt


def _overlap(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def test_ghost_labels_do_not_overlap_in_the_default_view_or_any_orbit(server, model):
    """Issue 25.2: the two ghost labels read "raw teleop cocontroller passthrough…" at the default view: they sat at
    nearly the same spot. Now one hangs above the hand, one below, each on a leader line from its ghost's tip."""
    from web import ConsoleAppConfig

    app_cfg = ConsoleAppConfig()
    texts = {GHOST_TELEOP: "raw teleop command", GHOST_GUIDED: "controller passthrough (assist OFF)"}

    def boxes(view, cam_pos, look_at=app_cfg.camera_look_at, size=(760, 540)):
        return [_label_box(view, g, cam_pos, look_at, size) for g in (GHOST_TELEOP, GHOST_GUIDED)]

    def orbits(look):
        # About the hand (this test's arm pose puts it 15 cm below the app's look-at point, framed on the task's
        # palm-up hand: orbiting that point from above would look straight down on this hand).
        for az in np.radians(np.arange(0, 360, 30)):
            for el in np.radians((5, 20, 35, 50, 65)):  # side to steeply above (straight down they can meet)
                for dist in (0.25, 0.6, 1.5):  # zoomed in to zoomed out
                    yield look + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])

    view = SceneView(server, model)
    old = SceneView(server, model, SceneViewConfig(root="/old", label_lift_m=(0.0, 0.0),
                                                   label_anchors=("top-left", "top-left")))
    try:
        for i in range(0, 60, 10):
            for v in (view, old):
                v.update(pose(i), teleop_q=DEFAULT_HAND_Q + 0.35, guided_q=DEFAULT_HAND_Q + 0.15)
                for g, text in texts.items():
                    v.set_label(g, text)
            for size in ((760, 540), (1280, 720)):
                a, b = boxes(view, app_cfg.camera_position, size=size)
                assert not _overlap(a, b), f"labels overlap in the default view {size}: {a} {b}"
            hand = view.hand_base_pose()[0]
            for cam in orbits(hand):
                a, b = boxes(view, cam, look_at=hand)
                assert not _overlap(a, b), f"labels overlap seen from {cam}: {a} {b}"
            # Each label hangs from its own ghost's fingertip (the leader line starts on the ghost).
            for g, short in ((GHOST_TELEOP, "teleop"), (GHOST_GUIDED, "guided")):
                start = view.nodes[f"labels/{short}_leader"].points[0, 0]
                assert np.min(np.linalg.norm(view.ghost_geom_positions(g) - start, axis=1)) < 0.01
        # Both at their fingertips with the same anchor (the old layout): they overlap in the default view.
        a, b = boxes(old, app_cfg.camera_position)
        assert _overlap(a, b), "the old layout does not overlap: the test would not catch issue 25.2"
    finally:
        view.remove()
        old.remove()
