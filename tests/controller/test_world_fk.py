"""Forward kinematics of our MJCF against an independent FK written here from the robot-facts tables."""

import mujoco
import numpy as np
import pytest

from controller.world import HAND_Q_LOWER, HAND_Q_UPPER, KEYPOINT_NAMES, World, WorldConfig, allegro_hand_mjcf
from controller.world.scene import SceneConfig, build_scene

# ---- facts, copied by hand from docs/robot-facts.md (not imported from controller.world) ----
FINGER_J0 = {  # offset, roll of j0
    "index": ((0, 0.0435, -0.001542), -0.0873),
    "middle": ((0, 0, 0.0007), 0.0),
    "ring": ((0, -0.0435, -0.001542), 0.0873),
}
LONG_FINGER_REST = [((0, 0, 0.0164), (0, 1, 0)), ((0, 0, 0.054), (0, 1, 0)), ((0, 0, 0.0384), (0, 1, 0))]
LONG_TIP = (0, 0, 0.0267)
THUMB = [
    ((-0.0182, 0.019333, -0.045987), (0, -1.658, -1.571), (-1, 0, 0)),
    ((-0.027, 0.005, 0.0399), (0, 0, 0), (0, 0, 1)),
    ((0, 0, 0.0177), (0, 0, 0), (0, 1, 0)),
    ((0, 0, 0.0514), (0, 0, 0), (0, 1, 0)),
]
THUMB_TIP = (0, 0, 0.0423)
LIMITS = np.array(
    [(-0.47, 0.47), (-0.196, 1.61), (-0.174, 1.709), (-0.227, 1.618)] * 3
    + [(0.263, 1.396), (-0.105, 1.163), (-0.189, 1.644), (-0.162, 1.719)]
)
PANDA_DH = [  # a, d, alpha
    (0, 0.333, 0), (0, 0, -np.pi / 2), (0, 0.316, np.pi / 2), (0.0825, 0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2), (0, 0, np.pi / 2), (0.088, 0, np.pi / 2),
]
PANDA_LIMITS = np.array([(-2.8973, 2.8973), (-1.7628, 1.7628), (-2.8973, 2.8973), (-3.0718, -0.0698),
                         (-2.8973, 2.8973), (-0.0175, 3.7525), (-2.8973, 2.8973)])
FLANGE_D = 0.107


def trans(p):
    t = np.eye(4)
    t[:3, 3] = p
    return t


def rot_axis(axis, angle):
    """Rodrigues rotation as a 4x4."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    t = np.eye(4)
    t[:3, :3] = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
    return t


def rpy(r, p, y):
    return rot_axis((0, 0, 1), y) @ rot_axis((0, 1, 0), p) @ rot_axis((1, 0, 0), r)


def finger_chain(finger):
    """[(offset, rpy, axis)] × 4 and the tip offset."""
    if finger == "thumb":
        return THUMB, THUMB_TIP
    off, roll = FINGER_J0[finger]
    return [(off, (roll, 0, 0), (0, 0, 1))] + [(o, (0, 0, 0), a) for o, a in LONG_FINGER_REST], LONG_TIP


def reference_keypoints(q):
    """(8, 3): mid points (half-way along the third link) then tips, fingers in index/middle/ring/thumb order."""
    mids, tips = [], []
    for f_i, finger in enumerate(("index", "middle", "ring", "thumb")):
        chain, tip = finger_chain(finger)
        t = np.eye(4)
        for k, (off, angles, axis) in enumerate(chain):
            t = t @ trans(off) @ rpy(*angles) @ rot_axis(axis, q[4 * f_i + k])
            if k == 2:
                next_off = np.asarray(chain[3][0], float)
                mids.append((t @ trans(next_off / 2))[:3, 3])
        tips.append((t @ trans(tip))[:3, 3])
    return np.array(mids + tips)


def reference_flange(q):
    t = np.eye(4)
    for (a, d, alpha), qi in zip(PANDA_DH, q):
        t = t @ rot_axis((1, 0, 0), alpha) @ trans((a, 0, 0)) @ rot_axis((0, 0, 1), qi) @ trans((0, 0, d))
    return t @ trans((0, 0, FLANGE_D))


def random_configs(limits, n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(limits[:, 0], limits[:, 1], size=(n, len(limits)))


@pytest.fixture(scope="module")
def hand():
    model = mujoco.MjModel.from_xml_string(allegro_hand_mjcf())
    return model, mujoco.MjData(model)


def test_hand_limits_match_facts():
    np.testing.assert_allclose(np.stack([HAND_Q_LOWER, HAND_Q_UPPER], axis=1), LIMITS)


def test_keypoints_match_independent_fk(hand):
    model, data = hand
    sites = [model.site("allegro/" + n).id for n in KEYPOINT_NAMES]
    configs = np.vstack([np.zeros(16), random_configs(LIMITS, 200, seed=1)])
    worst = 0.0
    for q in configs:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        worst = max(worst, np.abs(data.site_xpos[sites] - reference_keypoints(q)).max())
    assert worst <= 1e-3, f"max keypoint error {worst * 1e3:.3f} mm"
    assert worst < 1e-6  # in practice exact


def test_world_keypoints_are_in_hand_base_frame():
    """On the arm (any pose) the World's keypoints equal the fixed-base FK."""
    world = World(WorldConfig(with_arm=True, object_name=None))
    rng = np.random.default_rng(3)
    for q in random_configs(LIMITS, 5, seed=2):
        world.reset(hand_q=q)
        world.data.qpos[world.layout.arm_qpos] = world.arm_q + rng.uniform(-0.3, 0.3, 7)
        mujoco.mj_forward(world.model, world.data)
        np.testing.assert_allclose(world.keypoints(), reference_keypoints(q), atol=1e-6)


def test_panda_flange_matches_modified_dh():
    model = build_scene(SceneConfig(with_arm=True, object_name=None))
    data = mujoco.MjData(model)
    qadr = [model.joint(f"panda/joint{i}").qposadr[0] for i in range(1, 8)]
    np.testing.assert_allclose(model.jnt_range[[model.joint(f"panda/joint{i}").id for i in range(1, 8)]], PANDA_LIMITS)
    site = model.site("panda/flange").id
    worst_pos, worst_rot = 0.0, 0.0
    for q in np.vstack([np.zeros(7), random_configs(PANDA_LIMITS, 150, seed=4)]):
        data.qpos[qadr] = q
        mujoco.mj_kinematics(model, data)
        ref = reference_flange(q)
        worst_pos = max(worst_pos, np.linalg.norm(data.site_xpos[site] - ref[:3, 3]))
        worst_rot = max(worst_rot, np.abs(data.site_xmat[site].reshape(3, 3) - ref[:3, :3]).max())
    assert worst_pos <= 1e-3, f"max flange error {worst_pos * 1e3:.3f} mm"
    assert worst_rot < 1e-6
