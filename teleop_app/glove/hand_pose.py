"""From a tracker's camera-space hand landmarks to a glove frame's fields: wrist-frame keypoints and a wrist pose."""
from __future__ import annotations

import dataclasses

import numpy as np

from controller.world.transforms import matrix_to_quat
from teleop_app.glove.hand_model import HandModel

# The palm's near-rigid points (wrist, index/middle/ring/little MCP): their plane gives the wrist orientation.
PALM_KEYPOINTS = (0, 5, 9, 13, 17)
_PALM_MODEL = HandModel().forward(np.zeros(20))[list(PALM_KEYPOINTS)]

# Camera axes (OpenCV / MediaPipe: x right in the image, y down, z away from the camera) to the glove's world frame
# for an operator facing the camera: world x = toward the camera (forward), y = the operator's left (the image's
# right), z = up. So moving the hand toward the camera moves the robot hand forward.
WORLD_FROM_CAMERA = np.array([[0.0, 0.0, -1.0],
                              [1.0, 0.0, 0.0],
                              [0.0, -1.0, 0.0]])


def palm_rotation(world_landmarks: np.ndarray) -> np.ndarray:
    """R (camera from wrist frame) that best maps the hand model's palm points onto the observed ones (Kabsch).

    A right hand's landmarks are expected (mirror a left hand first); the fit is a proper rotation, det = +1.
    """
    obs = np.asarray(world_landmarks, dtype=np.float64)[list(PALM_KEYPOINTS)]
    a = _PALM_MODEL - _PALM_MODEL.mean(0)
    b = obs - obs.mean(0)
    u, _, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def keypoints_in_wrist_frame(world_landmarks: np.ndarray, r_cam_wrist: np.ndarray) -> np.ndarray:
    """The 21 landmarks relative to the wrist, in the wrist frame of recordings/FORMAT.md (m)."""
    p = np.asarray(world_landmarks, dtype=np.float64)
    return (p - p[0]) @ r_cam_wrist


def camera_position(world_landmarks: np.ndarray, image_px: np.ndarray, focal_px: float,
                    centre_px: tuple[float, float]) -> np.ndarray:
    """The wrist's position in the camera frame (m) from where it is in the image and how big the hand looks.

    Weak perspective: the image offsets between landmarks are (f / Z) times their metric x, y offsets, so a least
    squares fit of that ratio over all 21 points gives the depth Z; it uses the landmarks' own 3D shape, so a
    tilted hand (short in the image) is not taken for a far one.
    """
    p3 = np.asarray(world_landmarks, dtype=np.float64)
    p = p3[:, :2]
    uv = np.asarray(image_px, dtype=np.float64)[:, :2]
    dp = p - p.mean(0)
    duv = uv - uv.mean(0)
    ratio = float(np.sum(dp * duv) / max(np.sum(dp * dp), 1e-12))  # f / Z of the landmarks' centroid
    depth = focal_px / max(ratio, 1e-6) + (p3[0, 2] - p3[:, 2].mean())  # the wrist sits off the centroid
    u, v = uv[0]
    return np.array([(u - centre_px[0]) * depth / focal_px, (v - centre_px[1]) * depth / focal_px, depth])


def focal_from_fov(width_px: int, hfov_deg: float) -> float:
    return 0.5 * width_px / np.tan(np.radians(hfov_deg) / 2.0)


@dataclasses.dataclass
class WristSmoothingConfig:
    position_alpha: float = 0.5  # image position (x, y): weight of the new sample
    depth_alpha: float = 0.2  # depth from apparent size is the noisiest estimate: smoothed more
    rotation_alpha: float = 0.6
    reset_after_s: float = 0.3  # a hand back after this long starts the filters afresh (no glide from the old pose)


class WristPoseEstimator:
    """Camera-frame wrist estimates in, a smoothed wrist pose in the glove's world frame out."""

    def __init__(self, cfg: WristSmoothingConfig | None = None) -> None:
        self.cfg = cfg or WristSmoothingConfig()
        self._pos: np.ndarray | None = None
        self._quat: np.ndarray | None = None
        self._t_s = float("-inf")

    def reset(self) -> None:
        self._pos = self._quat = None

    def update(self, t_s: float, pos_cam: np.ndarray, r_cam_wrist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(wrist_pos (3,), wrist_quat wxyz (4,)) in the world frame for one tracked frame at t_s."""
        cfg = self.cfg
        if t_s - self._t_s > cfg.reset_after_s:
            self.reset()
        self._t_s = t_s
        pos = WORLD_FROM_CAMERA @ np.asarray(pos_cam, dtype=np.float64)
        quat = matrix_to_quat(WORLD_FROM_CAMERA @ r_cam_wrist)
        if self._pos is None or self._quat is None:
            self._pos, self._quat = pos, quat
        else:
            # Depth is along the camera's z = the world's −x (WORLD_FROM_CAMERA): its own, slower filter.
            a = np.array([cfg.depth_alpha, cfg.position_alpha, cfg.position_alpha])
            self._pos = self._pos + a * (pos - self._pos)
            if np.dot(quat, self._quat) < 0:  # q and −q are one rotation: blend along the short way
                quat = -quat
            q = self._quat + cfg.rotation_alpha * (quat - self._quat)
            self._quat = q / np.linalg.norm(q)
        return self._pos.copy(), self._quat.copy()
