"""The glove frame: one sample of human hand keypoints and wrist pose, as a dataclass and as a v1 bus message."""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np

from controller.world.transforms import quat_to_matrix

SCHEMA = "glove_frame"
VERSION = 1
NUM_KEYPOINTS = 21
HANDEDNESS = ("right", "left")


def _array(value: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float32)
    if arr.shape != shape:
        raise ValueError(f"glove_frame field {name!r} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"glove_frame field {name!r} has non-finite values")
    return arr


@dataclasses.dataclass
class GloveFrame:
    """21 keypoints (MANO order, wrist frame, m) plus the wrist pose in the world (m, wxyz quaternion)."""

    t_s: float
    seq: int
    source: str
    keypoints: np.ndarray  # (21, 3) float32, wrist frame, metres
    wrist_pos: np.ndarray  # (3,) float32, world, metres
    wrist_quat: np.ndarray  # (4,) float32, world, w x y z, unit norm
    joint_angles: np.ndarray | None = None  # (N,) float32, radians; layout given by the source (hand_model.JOINT_NAMES)
    handedness: str | None = None  # a tracker's "right" / "left" (the operator's hand); None from a glove
    confidence: float | None = None  # a tracker's confidence in this hand, 0..1

    def __post_init__(self) -> None:
        self.t_s = float(self.t_s)
        self.seq = int(self.seq)
        self.source = str(self.source)
        self.keypoints = _array(self.keypoints, (NUM_KEYPOINTS, 3), "keypoints")
        self.wrist_pos = _array(self.wrist_pos, (3,), "wrist_pos")
        self.wrist_quat = _array(self.wrist_quat, (4,), "wrist_quat")
        norm = float(np.linalg.norm(self.wrist_quat))
        if not 0.9 < norm < 1.1:  # a far-off norm means a wrong field, not rounding
            raise ValueError(f"glove_frame wrist_quat norm {norm:.3f} is not ~1")
        self.wrist_quat = self.wrist_quat / np.float32(norm)
        if self.joint_angles is not None:
            ja = np.asarray(self.joint_angles, dtype=np.float32)
            if ja.ndim != 1 or not np.all(np.isfinite(ja)):
                raise ValueError(f"glove_frame joint_angles must be a finite 1-D array, got shape {ja.shape}")
            self.joint_angles = ja
        if self.handedness is not None and self.handedness not in HANDEDNESS:
            raise ValueError(f"glove_frame handedness must be one of {HANDEDNESS}, got {self.handedness!r}")
        if self.confidence is not None:
            self.confidence = float(self.confidence)
            if not 0.0 <= self.confidence <= 1.0:
                raise ValueError(f"glove_frame confidence {self.confidence} is not in [0, 1]")

    def to_message(self) -> dict[str, Any]:
        """The v1 bus message: a plain dict with numpy arrays (the bus codec serializes them)."""
        msg: dict[str, Any] = {
            "schema": SCHEMA,
            "v": VERSION,
            "t_s": self.t_s,
            "seq": self.seq,
            "source": self.source,
            "keypoints": self.keypoints,
            "wrist_pos": self.wrist_pos,
            "wrist_quat": self.wrist_quat,
        }
        if self.joint_angles is not None:
            msg["joint_angles"] = self.joint_angles
        if self.handedness is not None:
            msg["handedness"] = self.handedness
        if self.confidence is not None:
            msg["confidence"] = self.confidence
        return msg

    @classmethod
    def from_message(cls, msg: Mapping[str, Any]) -> GloveFrame:
        """Parse a v1 message; raises ValueError on a wrong schema, version, missing field or bad shape."""
        if msg.get("schema") != SCHEMA:
            raise ValueError(f"expected schema {SCHEMA!r}, got {msg.get('schema')!r}")
        if msg.get("v") != VERSION:
            raise ValueError(f"unsupported {SCHEMA} version {msg.get('v')!r} (this code reads v{VERSION})")
        missing = [k for k in ("t_s", "seq", "source", "keypoints", "wrist_pos", "wrist_quat") if k not in msg]
        if missing:
            raise ValueError(f"glove_frame message lacks {', '.join(missing)}")
        return cls(
            t_s=msg["t_s"],
            seq=msg["seq"],
            source=msg["source"],
            keypoints=msg["keypoints"],
            wrist_pos=msg["wrist_pos"],
            wrist_quat=msg["wrist_quat"],
            joint_angles=msg.get("joint_angles"),
            handedness=msg.get("handedness"),
            confidence=msg.get("confidence"),
        )

    def keypoints_world(self) -> np.ndarray:
        """Keypoints in the world frame: p_world = R(wrist_quat) p_wrist + wrist_pos."""
        return self.keypoints.astype(np.float64) @ quat_to_matrix(self.wrist_quat).T + self.wrist_pos
