"""A kinematic-only hand + object MuJoCo model for grasp synthesis: fingertip FK, per-finger IK, reach clouds, collisions."""

from __future__ import annotations

import mujoco
import numpy as np

from controller.world import allegro
from controller.world.allegro import FINGERS, HAND_JOINT_NAMES, HAND_Q_LOWER, HAND_Q_UPPER, TIP_RADIUS_M
from controller.world.objects import OBJECT_BODY, OBJECT_JOINT, ObjectSpec, object_body_xml

TIP_SITE_NAMES: tuple[str, ...] = tuple(f"{allegro.PREFIX}{f}_tip" for f in FINGERS)
N_FINGERS = len(FINGERS)
THUMB = FINGERS.index("thumb")


def finger_joints(finger: int) -> slice:
    """Hand-q indices of a finger's four joints (index 0-3, middle 4-7, ring 8-11, thumb 12-15)."""
    return slice(4 * finger, 4 * finger + 4)


def grasp_model_mjcf(spec: ObjectSpec) -> str:
    """The hand with its base at the origin (= the hand base frame) and the object on a free joint; no actuators."""
    return f"""<mujoco model="grasp_kinematics">
  <compiler angle="radian" autolimits="true"/>
  <worldbody>
{allegro.hand_body_xml()}
{object_body_xml(spec, pos=(0.1, 0.0, 0.0))}
  </worldbody>
  <contact>
{allegro.hand_contact_xml()}
  </contact>
</mujoco>
"""


class GraspKinematics:
    """Everything geometric about one hand/object pair, in the hand base frame; not thread-safe (one MjData)."""

    def __init__(self, spec: ObjectSpec, reach_cloud_size: int = 6000, seed: int = 0) -> None:
        self.spec = spec
        self.model = mujoco.MjModel.from_xml_string(grasp_model_mjcf(spec))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._hand_qadr = np.array([m.joint(n).qposadr[0] for n in HAND_JOINT_NAMES])
        self._hand_dadr = np.array([m.joint(n).dofadr[0] for n in HAND_JOINT_NAMES])
        self._obj_qadr = int(m.joint(OBJECT_JOINT).qposadr[0])
        self._tip_sites = np.array([m.site(n).id for n in TIP_SITE_NAMES])
        obj_body = m.body(OBJECT_BODY).id
        self.object_geoms = np.flatnonzero(m.geom_bodyid == obj_body)
        self.tip_geoms = np.array([m.geom(n).id for n in allegro.FINGERTIP_GEOM_NAMES])
        self._jac = np.zeros((3, m.nv))
        self.tip_radius_m = TIP_RADIUS_M
        self._build_reach_cloud(reach_cloud_size, np.random.default_rng(seed))

    # ---- state and FK ------------------------------------------------------------------------------
    def set_state(self, hand_q: np.ndarray, object_pos: np.ndarray | None = None,
                  object_quat: np.ndarray | None = None) -> None:
        d = self.data
        d.qpos[self._hand_qadr] = hand_q
        if object_pos is not None:
            d.qpos[self._obj_qadr : self._obj_qadr + 3] = object_pos
            d.qpos[self._obj_qadr + 3 : self._obj_qadr + 7] = object_quat
        else:  # park the object far away so only the hand is seen
            d.qpos[self._obj_qadr : self._obj_qadr + 7] = [10.0, 10.0, 10.0, 1.0, 0.0, 0.0, 0.0]
        mujoco.mj_kinematics(self.model, d)

    def tip_positions(self, hand_q: np.ndarray) -> np.ndarray:
        """(4, 3) tip-sphere centres in the hand base frame, order index, middle, ring, thumb."""
        self.set_state(hand_q)
        return self.data.site_xpos[self._tip_sites].copy()

    def _build_reach_cloud(self, n: int, rng: np.random.Generator) -> None:
        """Random in-limit joint samples and their tip positions per finger: nearest-q IK seeds and a reach test."""
        q = rng.uniform(HAND_Q_LOWER, HAND_Q_UPPER, size=(n, 16))
        tips = np.empty((n, N_FINGERS, 3))
        for i in range(n):
            self.set_state(q[i])
            tips[i] = self.data.site_xpos[self._tip_sites]
        self.reach_q = [q[:, finger_joints(f)].copy() for f in range(N_FINGERS)]
        self.reach_tips = [tips[:, f].copy() for f in range(N_FINGERS)]
        self._reach_sq = [(t**2).sum(axis=1) for t in self.reach_tips]

    def nearest_reach(self, finger: int, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For (k, 3) targets: distance to the finger's nearest reach-cloud tip, that tip, and its 4 joint values."""
        pts = np.atleast_2d(points)
        # |a - b|^2 = |a|^2 - 2 a.b + |b|^2 as one matrix product: this search is the hot loop of RandomPose.
        d2 = self._reach_sq[finger][None, :] - 2.0 * pts @ self.reach_tips[finger].T
        idx = d2.argmin(axis=1)
        best = np.maximum(d2[np.arange(len(pts)), idx] + (pts**2).sum(axis=1), 0.0)
        return np.sqrt(best), self.reach_tips[finger][idx], self.reach_q[finger][idx]

    # ---- IK --------------------------------------------------------------------------------------------
    def solve_ik(
        self,
        q0: np.ndarray,
        targets: np.ndarray,
        mask: np.ndarray,
        iters: int = 60,
        damping: float = 0.02,
        max_step_rad: float = 0.3,
        tol_m: float = 1e-4,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Damped least squares on the tip centres of the masked fingers (independent chains), clamped to the limits.

        dq = J^T (J J^T + lambda^2 I)^-1 e per finger; returns (q, per-finger residual in m; 0 for unmasked fingers).
        """
        m, d = self.model, self.data
        q = np.clip(np.asarray(q0, dtype=float).copy(), HAND_Q_LOWER, HAND_Q_UPPER)
        fingers = np.flatnonzero(mask)
        err = np.zeros((N_FINGERS, 3))
        history: list[float] = []
        for it in range(iters + 1):
            self.set_state(q)
            err[fingers] = targets[fingers] - d.site_xpos[self._tip_sites[fingers]]
            norms = np.linalg.norm(err, axis=1)
            active = [f for f in fingers if norms[f] > tol_m]
            history.append(float(norms.max()))
            # Stop when done, out of iterations, or stalled (a target beyond reach or pinned by a joint limit).
            if not active or it == iters or (it >= 8 and history[-1] > 0.95 * history[-8]):
                break
            mujoco.mj_comPos(m, d)  # mj_jac needs the com-based quantities
            for f in active:
                mujoco.mj_jacSite(m, d, self._jac, None, int(self._tip_sites[f]))
                jac = self._jac[:, self._hand_dadr[finger_joints(f)]]
                dq = jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(3), err[f])
                step = np.abs(dq).max()
                if step > max_step_rad:
                    dq *= max_step_rad / step
                sl = finger_joints(f)
                q[sl] = np.clip(q[sl] + dq, HAND_Q_LOWER[sl], HAND_Q_UPPER[sl])
        return q, np.linalg.norm(err, axis=1)

    def tip_jacobian(self, hand_q: np.ndarray, finger: int) -> np.ndarray:
        """(3, 4) d tip / d q of one finger at hand_q."""
        self.set_state(hand_q)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_jacSite(self.model, self.data, self._jac, None, int(self._tip_sites[finger]))
        return self._jac[:, self._hand_dadr[finger_joints(finger)]].copy()

    # ---- collisions --------------------------------------------------------------------------------------
    def deepest_penetration(self, hand_q: np.ndarray, object_pos: np.ndarray, object_quat: np.ndarray) -> float:
        """Largest overlap (m, >= 0) over all hand-object and hand-hand contacts in this configuration."""
        self.set_state(hand_q, object_pos, object_quat)
        mujoco.mj_collision(self.model, self.data)
        ncon = self.data.ncon
        if ncon == 0:
            return 0.0
        return float(max(0.0, -self.data.contact.dist[:ncon].min()))

    def collision_free(
        self, hand_q: np.ndarray, object_pos: np.ndarray, object_quat: np.ndarray, penetration_tol_m: float
    ) -> bool:
        """No hand geom (tips included, so an assigned tip may only touch) overlaps the object or another finger
        by more than the tolerance."""
        return self.deepest_penetration(hand_q, object_pos, object_quat) <= penetration_tol_m
