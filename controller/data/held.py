"""The strict "object is held" test, evaluated cheaply on raw MuJoCo data at several substeps of a control period."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from controller.world import HAND_ACTUATOR_NAMES, HAND_BASE_BODY, HAND_JOINT_NAMES
from controller.world.allegro import FINGERTIP_GEOM_NAMES, PALM_CENTER_M, PALM_GEOM, PREFIX
from controller.world.objects import OBJECT_BODY, OBJECT_JOINT
from controller.world.scene import WRIST_FREE_JOINT, WRIST_MOCAP_BODY
from controller.world.transforms import quat_angle

PALM_BIT = 1  # contact bit of the palm; fingertip i (FINGERS order) is bit 2 << i
_TIP_BITS = np.array([2 << i for i in range(4)])


class Verdict(enum.IntEnum):
    """Outcome of one held check; DROP-class verdicts end an exploration chain "in a drop"."""

    HELD = 0
    CONTACTS = 1  # fewer than the required fingertip (or fingertip + palm) contacts
    DRIFT = 2  # moved or turned in the hand frame more than allowed during this control period
    SPEED = 3  # sliding or spinning in the hand too fast
    DROPPED = 4  # far from the palm, or no contact with the hand at all


@dataclass
class HeldTestConfig:
    """Thresholds of the held test; every check during a step must pass, the last one with the stricter speeds.

    Drift is measured from the object's in-hand pose at the start of the control period, speeds by finite
    differences of the in-hand pose between consecutive checks (so a cube rolling in a cupped palm fails on its
    fingertip count, and a grasp that lets the object slip fails on drift or speed even if it ends touching).
    """

    min_fingertips: int = 2  # ... or one fingertip together with the palm
    allow_fingertip_and_palm: bool = True
    check_every_substeps: int = 10  # 5 checks per 50-substep control period
    max_step_translation_m: float = 0.01
    max_step_rotation_rad: float = 0.25
    max_speed_mps: float = 0.25
    max_angular_speed_rps: float = 5.0
    max_final_speed_mps: float = 0.10  # at the end of the period the object must be nearly at rest in the hand
    max_final_angular_speed_rps: float = 2.0
    max_palm_distance_m: float = 0.10  # object origin to the palm centre
    drop_translation_m: float = 0.02  # a DRIFT failure beyond this counts as a drop


def vec_norm(v: np.ndarray) -> float:
    """‖v‖ for a small 1-D float64 vector: sqrt(v·v), bit for bit what np.linalg.norm computes, without its overhead."""
    return math.sqrt(float(v.dot(v)))


class HandObjectProbe:
    """Index arrays and fast reads (in-hand object pose, contact bits) on a mocap-wrist scene's model/data."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        m = model
        self.model, self.data = m, data
        self.hand_qadr = np.array([m.joint(n).qposadr[0] for n in HAND_JOINT_NAMES])
        self.hand_act = np.array([m.actuator(n).id for n in HAND_ACTUATOR_NAMES])
        self.wrist_qadr = int(m.joint(WRIST_FREE_JOINT).qposadr[0])  # the hand base body carries the free joint
        self.mocap = int(m.body_mocapid[m.body(WRIST_MOCAP_BODY).id])
        self.obj_body = int(m.body(OBJECT_BODY).id)
        self.obj_qadr = int(m.joint(OBJECT_JOINT).qposadr[0])
        if m.body(HAND_BASE_BODY).jntadr[0] != m.joint(WRIST_FREE_JOINT).id:
            raise RuntimeError("expected the wrist free joint on the hand base body")
        # Per-geom role bits: object geoms are marked with -1, palm 1, fingertips 2<<i, other hand geoms 0.
        self.role = np.full(m.ngeom, 0, dtype=np.int64)
        self.is_obj = m.geom_bodyid == self.obj_body
        self.is_hand = np.array([m.body(int(b)).name.startswith(PREFIX) for b in m.geom_bodyid])
        self.role[m.geom(PALM_GEOM).id] = PALM_BIT
        for i, name in enumerate(FINGERTIP_GEOM_NAMES):
            self.role[m.geom(name).id] = 2 << i
        self._palm_center = np.asarray(PALM_CENTER_M, dtype=float)
        self._is_obj_list, self._role_list = self.is_obj.tolist(), self.role.tolist()
        self._is_hand_list = self.is_hand.tolist()
        self._mat = np.empty(9)
        self._qbuf = np.empty(4)
        self._qconj = np.empty(4)

    def hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Hand base (pos, quat) read from its free joint, so it is current after mj_step (xpos lags a substep)."""
        q = self.data.qpos[self.wrist_qadr : self.wrist_qadr + 7]
        return q[:3].copy(), q[3:] / np.linalg.norm(q[3:])

    def object_in_hand(self) -> tuple[np.ndarray, np.ndarray]:
        """Object (pos, quat wxyz) in the hand base frame from the current qpos."""
        qp = self.data.qpos
        w, o = self.wrist_qadr, self.obj_qadr
        hq = qp[w + 3 : w + 7]
        mujoco.mju_quat2Mat(self._mat, hq)
        pos = self._mat.reshape(3, 3).T @ (qp[o : o + 3] - qp[w : w + 3]) / float(hq.dot(hq))
        mujoco.mju_negQuat(self._qconj, hq)
        mujoco.mju_mulQuat(self._qbuf, self._qconj, qp[o + 3 : o + 7])
        return pos, self._qbuf / vec_norm(self._qbuf)  # a new array (the division), safe to keep

    def contact_bits(self) -> tuple[int, bool]:
        """(OR of role bits of hand geoms touching the object, any hand geom touching the object)."""
        d = self.data
        if d.ncon == 0:
            return 0, False
        # A handful of contacts: a Python loop over plain lists beats a chain of small numpy calls here.
        bits, touching = 0, False
        is_obj, role, is_hand = self._is_obj_list, self._role_list, self._is_hand_list
        for g1, g2 in d.contact.geom.tolist():
            if is_obj[g1] == is_obj[g2]:
                continue
            other = g2 if is_obj[g1] else g1
            bits |= role[other]
            touching = touching or is_hand[other]
        return bits, touching

    def palm_distance(self, obj_pos_in_hand: np.ndarray) -> float:
        return vec_norm(obj_pos_in_hand - self._palm_center)


_TIP_COUNT = tuple(bin(b >> 1 & 0xF).count("1") for b in range(32))  # fingertip count per 5-bit contact mask


def grasp_ok(bits: int, cfg: HeldTestConfig) -> bool:
    """The contact part of the held test: ≥ min_fingertips fingertips, or a fingertip and the palm."""
    n_tips = _TIP_COUNT[bits & 0x1F]
    if n_tips >= cfg.min_fingertips:
        return True
    return cfg.allow_fingertip_and_palm and n_tips >= 1 and bool(bits & PALM_BIT)


def check_held(
    probe: HandObjectProbe,
    cfg: HeldTestConfig,
    start_pos: np.ndarray,
    start_quat: np.ndarray,
    prev_pos: np.ndarray,
    prev_quat: np.ndarray,
    dt_s: float,
    final: bool,
) -> tuple[Verdict, np.ndarray, np.ndarray, int]:
    """One check of the held test at the current substep; returns (verdict, in-hand pos, quat, contact bits)."""
    pos, quat = probe.object_in_hand()
    bits, touching = probe.contact_bits()
    if not touching or probe.palm_distance(pos) > cfg.max_palm_distance_m:
        return Verdict.DROPPED, pos, quat, bits
    moved = vec_norm(pos - start_pos)
    if moved > cfg.max_step_translation_m or quat_angle(quat, start_quat) > cfg.max_step_rotation_rad:
        return (Verdict.DROPPED if moved > cfg.drop_translation_m else Verdict.DRIFT), pos, quat, bits
    if not grasp_ok(bits, cfg):
        return Verdict.CONTACTS, pos, quat, bits
    speed = vec_norm(pos - prev_pos) / dt_s
    spin = quat_angle(quat, prev_quat) / dt_s
    max_v = cfg.max_final_speed_mps if final else cfg.max_speed_mps
    max_w = cfg.max_final_angular_speed_rps if final else cfg.max_angular_speed_rps
    if speed > max_v or spin > max_w:
        return Verdict.SPEED, pos, quat, bits
    return Verdict.HELD, pos, quat, bits
