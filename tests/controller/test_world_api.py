"""World API surface: objects registry, proprioception history, observation, wrist control, and the pk chain."""

import mujoco
import numpy as np
import pytest

from controller.world import (
    HAND_JOINT_NAMES,
    HELD_OUT_OBJECTS,
    KEYPOINT_NAMES,
    NUM_KEYPOINTS,
    OBJECTS,
    PALM_UP_QUAT,
    PROPRIO_STEP_DIM,
    TRAIN_OBJECTS,
    HandKinematics,
    ProprioHistory,
    SceneConfig,
    World,
    WorldConfig,
    allegro_hand_mjcf,
    build_scene,
    get_object,
)
from controller.world.transforms import axis_angle_to_quat, quat_multiply


def test_object_registry():
    assert set(TRAIN_OBJECTS) >= {"cube_large", "cube_small", "ball", "cylinder", "long_box", "pen", "screwdriver", "syringe"}
    assert not set(TRAIN_OBJECTS) & set(HELD_OUT_OBJECTS) and len(HELD_OUT_OBJECTS) >= 3
    for name in OBJECTS:
        model = build_scene(SceneConfig(with_arm=False, object_name=name))
        mass = model.body_mass[model.body("object").id]
        assert 0.03 - 1e-9 <= mass <= 0.25 and mass == pytest.approx(get_object(name).mass_kg)
    assert len(get_object("screwdriver").geoms) >= 3
    with pytest.raises(ValueError, match="unknown object"):
        get_object("anvil")


def test_hand_mjcf_total_mass_and_names():
    model = mujoco.MjModel.from_xml_string(allegro_hand_mjcf())
    assert mujoco.mj_getTotalmass(model) == pytest.approx(0.955, abs=0.002)
    assert [model.joint(i).name for i in range(model.njnt)] == list(HAND_JOINT_NAMES)


def test_observation_and_history():
    world = World(WorldConfig(with_arm=False, object_name="ball", history_len=4))
    obs = world.observation()
    np.testing.assert_allclose(obs["keypoints"], world.keypoints(), atol=1e-9)  # no noise: FK == sim sites
    assert obs["keypoints"].shape == (NUM_KEYPOINTS, 3) and len(KEYPOINT_NAMES) == 8
    first = world.history.flat()
    assert first.shape == (4 * PROPRIO_STEP_DIM,) == (288,)
    target = world.set_hand_target(np.full(16, 0.4))
    world.step()
    hist = world.history.as_dict()
    assert hist["keypoints"].shape == (4, 8, 3) and hist["hand_q"].shape == (4, 16)
    np.testing.assert_allclose(hist["hand_target"][-1], target)  # newest last
    np.testing.assert_allclose(hist["control_error"][-1], target - world.hand_q)
    np.testing.assert_allclose(world.history.flat()[: 3 * PROPRIO_STEP_DIM], first[PROPRIO_STEP_DIM:])


def test_proprio_history_validates():
    hist = ProprioHistory(2)
    with pytest.raises(RuntimeError):
        hist.flat()
    with pytest.raises(ValueError):
        hist.reset({"keypoints": np.zeros((4, 3)), "hand_q": np.zeros(16), "hand_target": np.zeros(16),
                    "control_error": np.zeros(16)})


def test_wrist_pose_and_object_in_hand():
    world = World(WorldConfig(with_arm=False, object_name="cube_small"))
    start, _ = world.hand_base_pose()
    pos = start + np.array([-0.03, 0.02, 0.03])
    quat = quat_multiply(axis_angle_to_quat([0, 0, 1], 0.3), PALM_UP_QUAT)
    for k in range(1, 6):  # 0.5 s; the weld drags the floating hand after the mocap target
        world.set_wrist_pose(start + (pos - start) * k / 5, quat, interpolate=True)
        world.step()
    world.step(0.3)
    got_pos, got_quat = world.hand_base_pose()
    np.testing.assert_allclose(got_pos, pos, atol=5e-4)
    assert abs(np.dot(got_quat, quat)) == pytest.approx(1.0, abs=1e-6)
    p_in_hand, _ = world.object_pose_in_hand()
    assert p_in_hand[0] > 0.0111 + 0.019  # still on the palm face (palm normal is hand +x), not sunk into it
    world.set_wrist_pose(pos + [0, 0, 0.1], quat)  # teleport: hand and mocap together, no lag
    np.testing.assert_allclose(world.hand_base_pose()[0], pos + [0, 0, 0.1], atol=1e-12)
    summary = world.contacts_summary()
    assert set(summary) >= {"n_contacts", "fingertip_contact", "palm_contact", "object_on_table"}
    with pytest.raises(RuntimeError):
        world.set_arm_target(np.zeros(7))


def test_pytorch_kinematics_chain_matches():
    pk = pytest.importorskip("pytorch_kinematics")
    torch = pytest.importorskip("torch")
    # pytorch_kinematics 0.10.0 looks joint types up with numpy ints; int keys make the lookup work.
    pk.mjcf.JOINT_TYPE_MAP = {int(k): v for k, v in pk.mjcf.JOINT_TYPE_MAP.items()}
    chain = pk.build_chain_from_mjcf(allegro_hand_mjcf())
    assert chain.get_joint_parameter_names() == list(HAND_JOINT_NAMES)
    q = np.random.default_rng(0).uniform(0.0, 1.0, 16)
    frames = chain.forward_kinematics(torch.tensor(q, dtype=torch.float64).to(chain.dtype))
    got = np.stack([frames["allegro/" + n].get_matrix()[0, :3, 3].double().numpy() for n in KEYPOINT_NAMES])
    np.testing.assert_allclose(got, HandKinematics().keypoints(q), atol=1e-5)


def _contacts_reference(w):
    """contacts_summary as numpy set operations over the raw contact list (its definition before issue 26)."""
    d, lay = w.data, w.layout
    g1, g2 = d.contact.geom1[: d.ncon], d.contact.geom2[: d.ncon]
    obj1, obj2 = np.isin(g1, lay.object_geoms), np.isin(g2, lay.object_geoms)
    other = np.where(obj1, g2, g1)[obj1 | obj2]
    hand1, hand2 = np.isin(g1, lay.hand_geoms), np.isin(g2, lay.hand_geoms)
    table = lay.table_geom
    return {"n_contacts": int(d.ncon), "n_object_contacts": int(other.size),
            "fingertip_contact": [bool(np.any(other == t)) for t in lay.fingertip_geoms],
            "palm_contact": bool(np.any(other == lay.palm_geom)),
            "hand_object_contact": bool(np.any(np.isin(other, lay.hand_geoms))),
            "object_on_table": bool(np.any(other == table)),
            "hand_on_table": bool(np.any((hand1 & (g2 == table)) | (hand2 & (g1 == table))))}


def test_contacts_summary_matches_its_definition_with_the_object_in_the_hand():
    rng = np.random.default_rng(0)
    w = World(WorldConfig(object_name="cube_large", with_arm=False))
    seen = set()
    for ep in range(3):  # the cube dropped onto the palm, fingers closing now and then
        w.reset(seed=ep)
        w.reset(seed=ep, object_pose=(w.palm_position() + np.array([0, 0, 0.06 + 0.01 * ep]),
                                      np.array([1.0, 0, 0, 0])), randomize=False)
        for k in range(120):
            if k % 30 == 0:
                w.set_hand_target(rng.uniform(-0.3, 1.5, 16))
            w.step(0.01)
            got = w.contacts_summary()
            assert got == _contacts_reference(w)
            seen |= {key for key, v in got.items() if v is True or (isinstance(v, list) and any(v))}
    assert {"palm_contact", "hand_object_contact", "fingertip_contact"} <= seen  # the states covered grasping
