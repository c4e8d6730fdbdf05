"""Forward kinematics of the hand alone: joint positions -> the 8 keypoints in the hand base frame."""

from __future__ import annotations

import mujoco
import numpy as np

from .allegro import KEYPOINT_SITE_NAMES, allegro_hand_mjcf


class HandKinematics:
    """FK on the standalone hand model, whose base is the world origin, so site positions are base-frame keypoints."""

    def __init__(self) -> None:
        self.model = mujoco.MjModel.from_xml_string(allegro_hand_mjcf())
        self.data = mujoco.MjData(self.model)
        self._sites = np.array([self.model.site(n).id for n in KEYPOINT_SITE_NAMES])

    def keypoints(self, hand_q: np.ndarray) -> np.ndarray:
        """(16,) joint positions -> (8, 3) keypoints (order: KEYPOINT_NAMES)."""
        self.data.qpos[:] = hand_q
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self._sites].copy()

    def keypoints_batch(self, hand_q: np.ndarray) -> np.ndarray:
        """(N, 16) -> (N, 8, 3)."""
        return np.stack([self.keypoints(q) for q in np.atleast_2d(hand_q)])
