"""A kinematic model of the average adult human right hand: 20 joint angles to 21 MANO-order keypoints in the wrist frame.

Wrist frame (same as the Allegro base): origin at the wrist keypoint, +z from the wrist toward the middle
fingertip of the straight hand, +y toward the thumb/index side, +x = y × z out of the palm (the palmar
normal: fingers flex toward +x). Positive flexion curls toward the palm, positive abduction spreads a
finger toward +y, positive thumb CMC flexion sweeps the thumb across the palm toward the little finger,
positive thumb CMC abduction lifts it out of the palm plane (+x, toward opposition).
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np

FINGERS = ("thumb", "index", "middle", "ring", "little")
JOINT_NAMES: tuple[str, ...] = (
    "thumb_cmc_flex", "thumb_cmc_abd", "thumb_mcp_flex", "thumb_ip_flex",
    *(f"{f}_{j}" for f in FINGERS[1:] for j in ("mcp_abd", "mcp_flex", "pip_flex", "dip_flex")),
)
NUM_JOINTS = len(JOINT_NAMES)  # 20
# Keypoint indices of each finger's chain (root joint .. tip), MANO / MediaPipe order.
FINGER_KEYPOINTS = {name: tuple(range(1 + 4 * i, 5 + 4 * i)) for i, name in enumerate(FINGERS)}
TIP_KEYPOINTS = (4, 8, 12, 16, 20)


@dataclasses.dataclass(frozen=True)
class FingerGeometry:
    """A long finger: MCP position in the wrist frame, phalanx lengths (proximal, middle, distal to tip), rest splay."""

    mcp_pos_m: tuple[float, float, float]
    lengths_m: tuple[float, float, float]
    rest_abd_rad: float  # the straight relaxed finger fans out from the middle finger


@dataclasses.dataclass(frozen=True)
class ThumbGeometry:
    """The thumb: CMC position, bone lengths (metacarpal, proximal, distal to tip), rest direction and pad twist."""

    cmc_pos_m: tuple[float, float, float] = (0.010, 0.020, 0.030)
    lengths_m: tuple[float, float, float] = (0.046, 0.032, 0.027)
    rest_dir: tuple[float, float, float] = (0.0, 0.64, 0.77)  # in the palm plane, ~40° from the index
    # The thumb is pronated relative to the fingers: its MCP/IP flex toward the fingers and the palm, not straight palmar.
    pad_twist_rad: float = -1.0


# Average adult values (hand length ≈ 0.186 m wrist to middle tip, ≈ 0.061 m index-to-little MCP) after
# anthropometric surveys; the wrist-to-MCP vectors include the carpals.
DEFAULT_FINGERS: tuple[FingerGeometry, ...] = (
    FingerGeometry((0.0, 0.024, 0.088), (0.040, 0.024, 0.021), 0.08),   # index
    FingerGeometry((0.0, 0.002, 0.091), (0.045, 0.028, 0.022), 0.0),    # middle
    FingerGeometry((0.0, -0.018, 0.085), (0.042, 0.027, 0.022), -0.08), # ring
    FingerGeometry((-0.002, -0.036, 0.077), (0.034, 0.020, 0.020), -0.18),  # little
)


def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    """Batched rotation matrices about the x (0), y (1) or z (2) axis: (...,) -> (..., 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(np.shape(angle) + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def _apply(r: np.ndarray, length: float) -> np.ndarray:
    """Bone vector R·(0, 0, L): the bone points along its local +z."""
    return r[..., :, 2] * length


@dataclasses.dataclass(frozen=True)
class HandModel:
    """Forward kinematics of the hand; `scale` multiplies every length (operator hand size versus the average)."""

    scale: float = 1.0
    fingers: tuple[FingerGeometry, ...] = DEFAULT_FINGERS
    thumb: ThumbGeometry = ThumbGeometry()

    @functools.cached_property
    def _thumb_base(self) -> np.ndarray:
        """Thumb CMC frame: z along the rest metacarpal, x toward the palm normal, y = z × x (radial, proximal)."""
        z_b = np.asarray(self.thumb.rest_dir, dtype=np.float64)
        z_b = z_b / np.linalg.norm(z_b)
        x_b = np.array([1.0, 0.0, 0.0]) - z_b[0] * z_b
        x_b /= np.linalg.norm(x_b)
        return np.stack([x_b, np.cross(z_b, x_b), z_b], axis=1)

    def forward(self, joint_angles: np.ndarray) -> np.ndarray:
        """Keypoints (..., 21, 3) in the wrist frame (m) from joint angles (..., 20) in JOINT_NAMES order (rad)."""
        q = np.asarray(joint_angles, dtype=np.float64)
        if q.shape[-1] != NUM_JOINTS:
            raise ValueError(f"expected {NUM_JOINTS} joint angles, got shape {q.shape}")
        batch = q.shape[:-1]
        kp = np.zeros(batch + (21, 3))
        s = self.scale

        th = self.thumb
        r = self._thumb_base @ _rot(0, q[..., 0]) @ _rot(1, q[..., 1])  # CMC: flexion across the palm, then palmar abduction
        p = np.broadcast_to(np.asarray(th.cmc_pos_m) * s, batch + (3,))
        kp[..., 1, :] = p
        p = p + _apply(r, th.lengths_m[0] * s)
        kp[..., 2, :] = p
        r = r @ _rot(2, np.full(batch, th.pad_twist_rad)) @ _rot(1, q[..., 2])
        p = p + _apply(r, th.lengths_m[1] * s)
        kp[..., 3, :] = p
        r = r @ _rot(1, q[..., 3])
        kp[..., 4, :] = p + _apply(r, th.lengths_m[2] * s)

        for i, fg in enumerate(self.fingers):
            j = 4 + 4 * i
            k = 5 + 4 * i
            # Rotation about -x spreads toward +y; rotation about +y flexes toward the palm (+x).
            r = _rot(0, -(fg.rest_abd_rad + q[..., j])) @ _rot(1, q[..., j + 1])
            p = np.broadcast_to(np.asarray(fg.mcp_pos_m) * s, batch + (3,))
            kp[..., k, :] = p
            for n in range(3):
                p = p + _apply(r, fg.lengths_m[n] * s)
                kp[..., k + 1 + n, :] = p
                if n < 2:
                    r = r @ _rot(1, q[..., j + 2 + n])
        return kp

    def bone_lengths(self) -> dict[str, float]:
        """Scaled bone lengths (m), keyed `<finger>_<bone>`; the wrist-to-root segments are included."""
        s = self.scale
        out = {"thumb_wrist_cmc": float(np.linalg.norm(self.thumb.cmc_pos_m)) * s}
        for name, length in zip(("metacarpal", "proximal", "distal"), self.thumb.lengths_m):
            out[f"thumb_{name}"] = length * s
        for fname, fg in zip(FINGERS[1:], self.fingers):
            out[f"{fname}_wrist_mcp"] = float(np.linalg.norm(fg.mcp_pos_m)) * s
            for name, length in zip(("proximal", "middle", "distal"), fg.lengths_m):
                out[f"{fname}_{name}"] = length * s
        return out

    def with_bone_jitter(self, rng: np.random.Generator, std: float) -> HandModel:
        """A copy with every phalanx length multiplied by (1 + N(0, std)): individual bone proportions differ."""
        def jit(lengths: tuple[float, ...]) -> tuple[float, ...]:
            return tuple(float(v * (1.0 + rng.normal(0.0, std))) for v in lengths)

        fingers = tuple(dataclasses.replace(fg, lengths_m=jit(fg.lengths_m)) for fg in self.fingers)
        thumb = dataclasses.replace(self.thumb, lengths_m=jit(self.thumb.lengths_m))
        return dataclasses.replace(self, fingers=fingers, thumb=thumb)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data description for recording headers."""
        return {"name": "dexgen-human-hand-v1", "scale": self.scale, "joint_names": list(JOINT_NAMES),
                **dataclasses.asdict(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> HandModel:
        fingers = tuple(FingerGeometry(tuple(f["mcp_pos_m"]), tuple(f["lengths_m"]), float(f["rest_abd_rad"]))
                        for f in d["fingers"])
        t = d["thumb"]
        thumb = ThumbGeometry(tuple(t["cmc_pos_m"]), tuple(t["lengths_m"]), tuple(t["rest_dir"]),
                              float(t["pad_twist_rad"]))
        return cls(scale=float(d["scale"]), fingers=fingers, thumb=thumb)
