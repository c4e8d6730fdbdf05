import numpy as np
import pytest

from teleop_app.glove.frame import GloveFrame
from teleop_app.glove.gestures import GESTURES
from teleop_app.glove.hand_model import JOINT_NAMES, NUM_JOINTS, TIP_KEYPOINTS, HandModel

PALM = [0, 5, 9, 13, 17]


_MODEL = HandModel()


def _kp(name: str, model: HandModel = _MODEL) -> np.ndarray:
    return model.forward(GESTURES[name](0.0))


def test_bone_lengths_are_adult_sized_and_match_keypoint_distances():
    m = HandModel()
    kp = m.forward(np.zeros(NUM_JOINTS))
    lengths = m.bone_lengths()
    assert 0.17 < np.linalg.norm(kp[12]) < 0.20  # hand length wrist -> middle tip
    assert 0.055 < np.linalg.norm(kp[5] - kp[17]) < 0.09  # palm breadth at the MCPs
    for a, b, key in [(5, 6, "index_proximal"), (10, 11, "middle_middle"), (19, 20, "little_distal"),
                      (2, 3, "thumb_proximal"), (0, 9, "middle_wrist_mcp")]:
        assert np.linalg.norm(kp[b] - kp[a]) == pytest.approx(lengths[key], abs=1e-9)
    assert len(JOINT_NAMES) == NUM_JOINTS == 20


def test_bone_lengths_hold_for_any_pose_and_scale():
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.3, 1.5, size=(50, NUM_JOINTS))
    a, b = HandModel().forward(q), HandModel(scale=1.2).forward(q)
    bones = [(0, r) for r in (1, 5, 9, 13, 17)] + [(r + i, r + i + 1) for r in (1, 5, 9, 13, 17) for i in range(3)]
    seg = lambda k: np.stack([np.linalg.norm(k[:, j] - k[:, i], axis=-1) for i, j in bones], axis=-1)  # noqa: E731
    np.testing.assert_allclose(seg(b), 1.2 * seg(a), rtol=1e-9)
    np.testing.assert_allclose(seg(a), seg(a[:1]).repeat(50, 0), atol=1e-12)


def test_axes_follow_the_allegro_base_convention():
    kp = HandModel().forward(np.zeros(NUM_JOINTS))
    assert kp[12, 2] > 0.15 and abs(kp[12, 1]) < 0.01  # z toward the middle fingertip
    assert kp[4, 1] > 0.05 and kp[8, 1] > kp[16, 1] > kp[20, 1]  # y toward thumb and index
    bent = np.zeros(NUM_JOINTS)
    bent[[5, 9, 13, 17]] = 1.0  # MCP flexion of the four fingers
    assert np.all(HandModel().forward(bent)[[8, 12, 16, 20], 0] > 0.03)  # flexion curls toward +x, out of the palm


def test_open_hand_fingertips_are_far_from_the_wrist():
    tips = np.linalg.norm(_kp("open")[list(TIP_KEYPOINTS)], axis=1)
    assert np.all(tips > 0.13) and tips[2] > 0.17


def test_power_grasp_brings_fingertips_near_the_palm():
    kp, open_kp = _kp("power_grasp"), _kp("open")
    centre = kp[PALM].mean(0)
    d = np.linalg.norm(kp[[8, 12, 16, 20]] - centre, axis=1)
    d_open = np.linalg.norm(open_kp[[8, 12, 16, 20]] - centre, axis=1)
    assert np.all(d < 0.06) and np.all(d < 0.6 * d_open)


def test_pinch_and_tripod_bring_the_thumb_to_the_fingers():
    kp = _kp("precision_pinch")
    assert np.linalg.norm(kp[4] - kp[8]) < 0.02
    kp = _kp("tripod")
    assert np.linalg.norm(kp[4] - kp[8]) < 0.03 and np.linalg.norm(kp[4] - kp[12]) < 0.03
    assert np.linalg.norm(_kp("open")[4] - _kp("open")[8]) > 0.05


def test_model_dict_round_trip():
    m = HandModel(scale=1.1).with_bone_jitter(np.random.default_rng(1), 0.05)
    assert HandModel.from_dict(m.to_dict()) == m


def test_glove_frame_message_round_trip_and_validation():
    q = np.array([0.9, 0.1, -0.3, 0.2])
    f = GloveFrame(1.5, 7, "t", np.zeros((21, 3)), [1, 2, 3], q / np.linalg.norm(q), joint_angles=np.ones(20))
    msg = f.to_message()
    assert msg["schema"] == "glove_frame" and msg["v"] == 1 and msg["keypoints"].dtype == np.float32
    g = GloveFrame.from_message(msg)
    assert g.seq == 7 and np.array_equal(g.joint_angles, f.joint_angles)
    with pytest.raises(ValueError, match="shape"):
        GloveFrame.from_message({**msg, "keypoints": np.zeros((20, 3))})
    with pytest.raises(ValueError, match="version"):
        GloveFrame.from_message({**msg, "v": 2})
