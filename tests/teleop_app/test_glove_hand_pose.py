"""Camera landmarks to glove-frame fields: palm-plane orientation, wrist-frame keypoints, depth from apparent size,
the smoothing of the wrist pose, and the tracker fields of the glove frame (no camera or MediaPipe needed)."""
import numpy as np
import pytest

from controller.world.transforms import quat_to_matrix
from teleop_app.bus import SchemaError, validate
from teleop_app.glove import hand_pose
from teleop_app.glove.frame import GloveFrame
from teleop_app.glove.hand_model import HandModel


def _random_rotation(rng):
    q = rng.normal(size=4)
    return quat_to_matrix(q / np.linalg.norm(q))


def _camera_hand(rng, pose_q=None):
    """A model hand (some pose) rotated into the camera frame, as MediaPipe's world landmarks would give it:
    metres, camera axes, origin at the hand's centre."""
    model = HandModel(scale=1.07)
    q = np.zeros(20) if pose_q is None else pose_q
    kp = model.forward(q)
    r = _random_rotation(rng)
    world = kp @ r.T
    return kp, r, world - world.mean(0)


def test_palm_rotation_and_wrist_frame_keypoints_undo_the_camera_rotation():
    rng = np.random.default_rng(0)
    for _ in range(20):
        pose = rng.uniform(0.0, 0.8, 20)
        kp, r, world = _camera_hand(rng, pose)
        r_fit = hand_pose.palm_rotation(world)
        assert np.linalg.det(r_fit) == pytest.approx(1.0)
        # The palm points are rigid in the model, so the fit is exact whatever the fingers do.
        assert np.allclose(r_fit, r, atol=1e-6)
        assert np.allclose(hand_pose.keypoints_in_wrist_frame(world, r_fit), kp, atol=1e-6)


def test_depth_and_position_from_image_size_and_place():
    rng = np.random.default_rng(1)
    f, centre = hand_pose.focal_from_fov(640, 60.0), (320.0, 240.0)
    for depth in (0.3, 0.6, 1.2):
        _, _, world = _camera_hand(rng)
        wrist_cam = np.array([0.05, -0.03, depth])
        pts = world - world[0] + wrist_cam  # the hand placed with its wrist at wrist_cam
        px = f * pts[:, :2] / pts[:, 2:3] + np.array(centre)  # pinhole projection
        est = hand_pose.camera_position(world, px, f, centre)
        # Weak perspective on a ~20 cm hand: a few per cent in depth, close up the most.
        assert est[2] == pytest.approx(depth, rel=0.06)
        assert np.allclose(est[:2], wrist_cam[:2], atol=0.06 * depth)


def test_wrist_estimator_smooths_then_starts_afresh_after_a_gap():
    smoothing = hand_pose.WristSmoothingConfig(position_alpha=0.5, depth_alpha=0.2, rotation_alpha=0.5,
                                               reset_after_s=0.3)
    est = hand_pose.WristPoseEstimator(smoothing)
    r = np.eye(3)
    p0, q0 = est.update(0.0, np.array([0.0, 0.0, 0.5]), r)
    assert np.allclose(p0, hand_pose.WORLD_FROM_CAMERA @ [0.0, 0.0, 0.5])  # depth (camera z) is world −x
    assert np.allclose(quat_to_matrix(q0), hand_pose.WORLD_FROM_CAMERA)
    p1, _ = est.update(0.033, np.array([0.1, 0.0, 0.7]), r)
    # x in the camera is the world's y (alpha 0.5); depth moves 0.2 of the way.
    assert p1[1] == pytest.approx(0.05) and -p1[0] == pytest.approx(0.54)
    p2, _ = est.update(1.0, np.array([0.1, 0.0, 0.7]), r)  # the hand back after 1 s: no glide from the old pose
    assert -p2[0] == pytest.approx(0.7) and p2[1] == pytest.approx(0.1)


def test_glove_frame_carries_handedness_and_confidence_through_the_schema():
    kp = HandModel().forward(np.zeros(20))
    f = GloveFrame(t_s=1.0, seq=3, source="camera:device0", keypoints=kp, wrist_pos=np.zeros(3),
                   wrist_quat=np.array([1.0, 0, 0, 0]), handedness="left", confidence=0.93)
    msg = validate("glove_frame", f.to_message())
    back = GloveFrame.from_message(msg)
    assert back.handedness == "left" and back.confidence == pytest.approx(0.93)
    plain = GloveFrame(t_s=1.0, seq=3, source="glove", keypoints=kp, wrist_pos=np.zeros(3),
                       wrist_quat=np.array([1.0, 0, 0, 0]))
    assert "handedness" not in plain.to_message()  # a glove without a tracker sends what it sent before
    bad = f.to_message() | {"handedness": "both"}
    with pytest.raises(SchemaError, match="handedness"):
        validate("glove_frame", bad)
    with pytest.raises(ValueError, match="confidence"):
        GloveFrame(t_s=1.0, seq=3, source="x", keypoints=kp, wrist_pos=np.zeros(3),
                   wrist_quat=np.array([1.0, 0, 0, 0]), confidence=1.5)
