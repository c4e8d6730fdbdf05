"""Kinematic view of a serial arm inside any MuJoCo model: joint subset, limits, end-effector FK and 6-D Jacobian."""

from __future__ import annotations

import logging
from collections.abc import Sequence

import mujoco
import numpy as np

from controller.world import ARM_HOME_Q, ARM_JOINT_NAMES, HAND_BASE_BODY, SceneConfig, build_scene
from controller.world.transforms import matrix_to_quat

log = logging.getLogger(__name__)

# Franka Panda joint velocity limits (rad/s), docs/robot-facts.md (Franka datasheet): 2.175 for joints 1-4, 2.61 for joints 5-7.
PANDA_VELOCITY_LIMIT_RAD_S = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])


class ArmModel:
    """FK and world-frame Jacobian [v; ω] of one end-effector body or site as a function of `joint_names` only.

    The model is used kinematically: an internal MjData holds every other joint at its `qpos0` (e.g. the hand's
    fingers, which do not move the hand base), and only `mj_kinematics` + `mj_comPos` run, never `mj_step`.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        joint_names: Sequence[str],
        ee_name: str,
        ee_kind: str = "body",
        home_q: Sequence[float] | None = None,
        velocity_limit_rad_s: Sequence[float] | None = None,
    ) -> None:
        if ee_kind not in ("body", "site"):
            raise ValueError(f"ee_kind must be 'body' or 'site', got {ee_kind!r}")
        self.model = model
        self.data = mujoco.MjData(model)
        self.joint_names = tuple(joint_names)
        self.ee_name = ee_name
        self.ee_kind = ee_kind
        joints = [model.joint(n) for n in self.joint_names]
        for j in joints:
            if int(j.type[0]) not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
                raise ValueError(f"joint {j.name!r} is not a hinge or slide joint")
        self.n = len(joints)
        self._qadr = np.array([int(j.qposadr[0]) for j in joints])
        self._dadr = np.array([int(j.dofadr[0]) for j in joints])
        limited = np.array([bool(model.jnt_limited[j.id]) for j in joints])
        rng = np.array([model.jnt_range[j.id] for j in joints], dtype=np.float64)
        self.q_lower = np.where(limited, rng[:, 0], -np.inf)
        self.q_upper = np.where(limited, rng[:, 1], np.inf)
        if home_q is None:
            home = model.qpos0[self._qadr].copy()
        else:
            home = np.asarray(home_q, dtype=np.float64).reshape(-1)
        if home.shape != (self.n,):
            raise ValueError(f"home_q must have {self.n} values")
        self.home_q = np.clip(home, self.q_lower, self.q_upper)
        if velocity_limit_rad_s is None:
            log.warning("no joint velocity limits given for %s; using 2 rad/s for every joint", ee_name)
            vel = np.full(self.n, 2.0)
        else:
            vel = np.asarray(velocity_limit_rad_s, dtype=np.float64).reshape(-1)
        if vel.shape != (self.n,) or not np.all(vel > 0):
            raise ValueError(f"velocity_limit_rad_s must be {self.n} positive values")
        self.velocity_limit = vel
        self._ee_id = model.body(ee_name).id if ee_kind == "body" else model.site(ee_name).id
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._jac = np.zeros((6, self.n))

    @classmethod
    def panda_allegro(cls) -> ArmModel:
        """Our Franka Panda with the Allegro hand; the end effector is the hand base body (`allegro/hand_base`)."""
        model = build_scene(SceneConfig(with_arm=True, object_name=None))
        return cls(model, ARM_JOINT_NAMES, HAND_BASE_BODY, "body", ARM_HOME_Q, PANDA_VELOCITY_LIMIT_RAD_S)

    def _update(self, q: np.ndarray) -> None:
        self.data.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)  # mj_jac* read cdof and subtree_com, which mj_comPos computes

    def _pose(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        if self.ee_kind == "body":
            return d.xpos[self._ee_id].copy(), d.xmat[self._ee_id].reshape(3, 3).copy()
        return d.site_xpos[self._ee_id].copy(), d.site_xmat[self._ee_id].reshape(3, 3).copy()

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End-effector world position (3,) and rotation matrix (3, 3) at joint positions q."""
        self._update(np.asarray(q, dtype=np.float64))
        return self._pose()

    def fk_quat(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End-effector world position (3,) and quaternion (w, x, y, z) at q."""
        pos, rot = self.fk(q)
        return pos, matrix_to_quat(rot)

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (3,), rotation (3, 3) and the world-frame Jacobian (6, n) = [∂p/∂q; ω-rows] at q."""
        self._update(np.asarray(q, dtype=np.float64))
        if self.ee_kind == "body":
            mujoco.mj_jacBody(self.model, self.data, self._jacp, self._jacr, self._ee_id)
        else:
            mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self._ee_id)
        self._jac[:3] = self._jacp[:, self._dadr]
        self._jac[3:] = self._jacr[:, self._dadr]
        pos, rot = self._pose()
        return pos, rot, self._jac.copy()
