"""The simulated world as a plain class: reset, joint targets in, physics steps, keypoints and proprioception out."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import mujoco
import numpy as np

from . import allegro
from .allegro import (
    FINGERTIP_GEOM_NAMES,
    HAND_ACTUATOR_NAMES,
    HAND_BASE_BODY,
    HAND_JOINT_NAMES,
    HAND_Q_LOWER,
    HAND_Q_UPPER,
    KEYPOINT_SITE_NAMES,
    PALM_CENTER_M,
    PALM_GEOM,
    PALM_SIZE_M,
)
from .kinematics import HandKinematics
from .objects import OBJECT_BODY, OBJECT_JOINT, TABLE_TOP_GEOM, TableSpec, get_object
from .panda import ARM_ACTUATOR_NAMES, ARM_HOME_Q, ARM_JOINT_NAMES, ARM_Q_LOWER, ARM_Q_UPPER, FLANGE_SITE
from .proprio import ProprioHistory
from .randomization import EpisodeParams, ModelRandomizer, RandomForce, RandomizationConfig, sample_episode
from .scene import DEFAULT_PHYSICS_DT_S, WRIST_FREE_JOINT, WRIST_MOCAP_BODY, SceneConfig, build_scene
from .transforms import as_finite_vector, matrix_to_quat, quat_conjugate, quat_multiply, quat_slerp, quat_to_matrix

log = logging.getLogger(__name__)

DEFAULT_HAND_Q = np.clip(np.zeros(16), HAND_Q_LOWER, HAND_Q_UPPER)  # open, flat hand (thumb at its lower limit)
# Mocap default: palm up (hand +x = world +z), fingers pointing along world +x, above the table.
PALM_UP_QUAT = matrix_to_quat(np.array([[0, 0, 1], [0, -1, 0], [1, 0, 0]], dtype=float))
DEFAULT_WRIST_POS = np.array([0.45, 0.0, 0.50])
_PALM_SURFACE_X = PALM_CENTER_M[0] + PALM_SIZE_M[0] / 2  # palm face (base frame x) the fingers close towards

_BOX, _CAPSULE, _SPHERE = (int(t) for t in (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE,
                                            mujoco.mjtGeom.mjGEOM_SPHERE))


@dataclass
class WorldConfig:
    """Everything that makes one World: scene content, timing, PD gains, history length, seed, randomization."""

    object_name: str | None = "cube_large"
    with_arm: bool = True
    physics_dt_s: float = DEFAULT_PHYSICS_DT_S
    control_dt_s: float = 0.1
    hand_kp: float = allegro.HAND_DEFAULT_KP
    hand_kd: float = allegro.HAND_DEFAULT_KD
    history_len: int = 4
    seed: int = 0
    integrator: str = "implicitfast"
    table: TableSpec = field(default_factory=TableSpec)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)

    def scene_config(self) -> SceneConfig:
        return SceneConfig(
            with_arm=self.with_arm,
            object_name=self.object_name,
            physics_dt_s=self.physics_dt_s,
            integrator=self.integrator,
            hand_kp=self.hand_kp,
            hand_kd=self.hand_kd,
            table=self.table,
        )



@dataclass(frozen=True)
class StateLayout:
    """Where the hand, object and wrist live in MjData (qpos / qvel addresses, actuator ids, the mocap index), for
    code that reads or rolls out the model directly (the MPC expert). Absent parts are None."""

    hand_qpos: np.ndarray
    hand_dof: np.ndarray
    hand_actuators: np.ndarray
    object_qpos: int | None
    object_dof: int | None
    wrist_qpos: int | None  # the mocap wrist's free joint (hand base pose), with_arm=False only
    wrist_dof: int | None
    mocap: int | None
    palm_geom: int
    object_body: int | None  # the object's body id (its mass, the random force's point)
    object_geoms: np.ndarray  # the object's geom ids, ascending (ObjectSpec.geoms order); empty without an object
    hand_geoms: np.ndarray  # every geom of the hand (contact summaries, randomized friction)
    fingertip_geoms: np.ndarray  # index, middle, ring, thumb tip geoms
    arm_qpos: np.ndarray | None  # the Panda's 7 joint addresses, with_arm=True only
    table_geom: int  # the table top


class World:
    """Allegro hand (on a Panda or a mocap wrist) with a table and one object; no bus, no threads.

    Args:
        cfg: scene content, timing, PD gains, history length, seed, randomization (default WorldConfig()).

    The loop is reset() once per episode, then per control period set_hand_target() (and set_arm_target() or
    set_wrist_pose()), step() and observation().
    """

    def __init__(self, cfg: WorldConfig | None = None) -> None:
        self.cfg = cfg or WorldConfig()
        self.model = build_scene(self.cfg.scene_config())
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.substeps_per_control = max(1, round(self.cfg.control_dt_s / m.opt.timestep))
        self._hand_qadr = np.array([m.joint(n).qposadr[0] for n in HAND_JOINT_NAMES])
        self._hand_dadr = np.array([m.joint(n).dofadr[0] for n in HAND_JOINT_NAMES])
        self._hand_act = np.array([m.actuator(n).id for n in HAND_ACTUATOR_NAMES])
        self._sites = np.array([m.site(n).id for n in KEYPOINT_SITE_NAMES])
        self._hand_base = m.body(HAND_BASE_BODY).id
        hand_bodies = [b for b in range(m.nbody) if m.body(b).name.startswith(allegro.PREFIX)]
        self._hand_geoms = np.flatnonzero(np.isin(m.geom_bodyid, hand_bodies))
        self._tip_geoms = np.array([m.geom(n).id for n in FINGERTIP_GEOM_NAMES])
        self._palm_geom = m.geom(PALM_GEOM).id
        self._table_geom = m.geom(TABLE_TOP_GEOM).id
        self._tip_geom_ids = self._tip_geoms.tolist()
        self._geom_is_hand = np.isin(np.arange(m.ngeom), self._hand_geoms).tolist()  # per geom id: a hand geom
        if self.cfg.with_arm:
            self._arm_qadr = np.array([m.joint(n).qposadr[0] for n in ARM_JOINT_NAMES])
            self._arm_dadr = np.array([m.joint(n).dofadr[0] for n in ARM_JOINT_NAMES])
            self._arm_act = np.array([m.actuator(n).id for n in ARM_ACTUATOR_NAMES])
            self._mocap = None
        else:
            self._mocap = int(m.body_mocapid[m.body(WRIST_MOCAP_BODY).id])
            self._wrist_qadr = m.joint(WRIST_FREE_JOINT).qposadr[0]
            self._wrist_dadr = m.joint(WRIST_FREE_JOINT).dofadr[0]
        if self.cfg.object_name:
            self.object_spec = get_object(self.cfg.object_name)
            self._obj_body = m.body(OBJECT_BODY).id
            self._obj_qadr = m.joint(OBJECT_JOINT).qposadr[0]
            self._obj_dadr = m.joint(OBJECT_JOINT).dofadr[0]
            self._obj_geoms = np.flatnonzero(m.geom_bodyid == self._obj_body)
        else:
            self.object_spec, self._obj_body = None, None
            self._obj_geoms = np.array([], dtype=int)
        self._geom_is_object = np.isin(np.arange(m.ngeom), self._obj_geoms).tolist()
        self.randomizer = ModelRandomizer(m, self._obj_body, self._hand_geoms, self._hand_act, self._hand_dadr)
        self.episode: EpisodeParams | None = None
        self.kinematics = HandKinematics()
        self.history = ProprioHistory(self.cfg.history_len)
        self._random_force = RandomForce()
        self._wrist_path: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._scratch: tuple | None = None  # hand_clearance_m's scratch state and geometry
        self.rng = np.random.default_rng(self.cfg.seed)
        self.reset()

    @property
    def layout(self) -> StateLayout:
        mocap = self._mocap is not None
        obj = self._obj_body is not None
        obj_body = int(self._obj_body) if obj else None
        return StateLayout(self._hand_qadr.copy(), self._hand_dadr.copy(), self._hand_act.copy(),
                           int(self._obj_qadr) if obj else None, int(self._obj_dadr) if obj else None,
                           int(self._wrist_qadr) if mocap else None, int(self._wrist_dadr) if mocap else None,
                           self._mocap, int(self._palm_geom), obj_body, self._obj_geoms.copy(),
                           self._hand_geoms.copy(), self._tip_geoms.copy(),
                           self._arm_qadr.copy() if self.cfg.with_arm else None, int(self._table_geom))

    # ---- episode -------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, hand_q=None, object_pose=None, wrist_pose=None,
              randomize: bool = True, arm_q=None) -> None:
        """Start an episode: restore (and, if enabled, re-randomize) the model, then set the initial state.

        object_pose / wrist_pose are (pos(3), quat_wxyz(4)) in the world; defaults: the object on the table under
        the hand (arm) or resting on the palm of a palm-up wrist (mocap). `randomize=False` keeps the current
        episode's model (the same domain-randomization draw) and only resets the state. arm_q (arm only): the
        arm's start joints (default ARM_HOME_Q), e.g. from IK for a task's wrist pose.
        """
        if self.cfg.with_arm and wrist_pose is not None:
            raise ValueError("wrist_pose is for the mocap wrist (with_arm=False); give the arm arm_q instead")
        if not self.cfg.with_arm and arm_q is not None:
            raise ValueError("arm_q needs the arm (with_arm=True); give the mocap wrist wrist_pose instead")
        arm0 = ARM_HOME_Q if arm_q is None else np.clip(as_finite_vector(arm_q, 7, "arm_q"), ARM_Q_LOWER, ARM_Q_UPPER)
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        m, d = self.model, self.data
        dr = self.cfg.randomization
        if not (randomize or (dr.enabled and self.episode is None)):
            log.debug("reset keeps the model of the last episode")
        elif dr.enabled:
            self.episode = sample_episode(dr, self.rng, has_object=self._obj_body is not None)
            self.randomizer.apply(self.episode, d)
            log.debug("randomized episode: %s", self.episode)
        else:
            self.episode = None
            self.randomizer.restore(d)
        mujoco.mj_resetData(m, d)
        self._random_force.reset()
        self._wrist_path = None
        if self.cfg.with_arm:
            d.qpos[self._arm_qadr] = arm0
            self._arm_target = arm0.copy()
            d.ctrl[self._arm_act] = arm0
        else:
            pos, quat = wrist_pose if wrist_pose is not None else (DEFAULT_WRIST_POS, PALM_UP_QUAT)
            self._teleport_wrist(as_finite_vector(pos, 3, "wrist pos"), self._unit_quat(quat))
        q0 = DEFAULT_HAND_Q.copy() if hand_q is None else as_finite_vector(hand_q, 16, "hand_q")
        if dr.enabled:
            q0 = q0 + self.rng.uniform(*dr.hand_init_joint_noise, size=16)
        q0 = np.clip(q0, HAND_Q_LOWER, HAND_Q_UPPER)
        d.qpos[self._hand_qadr] = q0
        self._hand_target = q0.copy()
        d.ctrl[self._hand_act] = q0
        mujoco.mj_kinematics(m, d)
        if self._obj_body is not None:
            pos, quat = object_pose if object_pose is not None else self._default_object_pose()
            d.qpos[self._obj_qadr : self._obj_qadr + 3] = as_finite_vector(pos, 3, "object pos")
            d.qpos[self._obj_qadr + 3 : self._obj_qadr + 7] = self._unit_quat(quat)
        mujoco.mj_forward(m, d)
        self._update_payload_compensation()
        self.history.reset(self.observation())

    def _default_object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        lift = self.object_spec.resting_height() * self._object_scale() + 0.002
        if self.cfg.with_arm:
            top = self.cfg.table.top_center()
            xy = self.data.xpos[self._hand_base][:2]  # under the hand at home
            return np.array([xy[0], xy[1], top[2] + lift]), np.array([1.0, 0, 0, 0])
        # On the palm: the palm face's centre, raised by the object's resting height along the palm normal.
        rot = self.data.xmat[self._hand_base].reshape(3, 3)
        local = np.array([_PALM_SURFACE_X, 0.0, PALM_CENTER_M[2]])
        pos = self.data.xpos[self._hand_base] + rot @ local + rot[:, 0] * lift
        return pos, np.array([1.0, 0, 0, 0])

    def _object_scale(self) -> float:
        return self.episode.object_scale if self.episode and self.episode.object_scale else 1.0

    # ---- commands ------------------------------------------------------------------------------
    def set_hand_target(self, q_target) -> np.ndarray:
        """Joint targets q̃ (16,), clamped to the joint limits; non-finite raises ValueError and keeps the old target."""
        q = np.clip(as_finite_vector(q_target, 16, "hand target"), HAND_Q_LOWER, HAND_Q_UPPER)
        self._hand_target = q
        self.data.ctrl[self._hand_act] = q
        return q.copy()

    def set_arm_target(self, q_target) -> np.ndarray:
        """Arm joint targets (7,), clamped to the joint limits (arm variant only)."""
        if not self.cfg.with_arm:
            raise RuntimeError("this World has no arm (with_arm=False); use set_wrist_pose")
        q = np.clip(as_finite_vector(q_target, 7, "arm target"), ARM_Q_LOWER, ARM_Q_UPPER)
        self._arm_target = q
        self.data.ctrl[self._arm_act] = q
        return q.copy()

    def set_wrist_pose(self, pos, quat_wxyz, interpolate: bool = False) -> None:
        """Move the wrist (hand base) to a world pose: teleport now, or if `interpolate` move the mocap target
        linearly over the next step() and let the weld drag the hand (contacts then see the hand's velocity)."""
        if self.cfg.with_arm:
            raise RuntimeError("this World has an arm (with_arm=True); use set_arm_target")
        pos = as_finite_vector(pos, 3, "wrist pos")
        quat = self._unit_quat(quat_wxyz)
        d = self.data
        if interpolate:
            self._wrist_path = (d.mocap_pos[self._mocap].copy(), d.mocap_quat[self._mocap].copy(), pos, quat)
        else:
            self._wrist_path = None
            self._teleport_wrist(pos, quat)
            mujoco.mj_forward(self.model, d)

    def _teleport_wrist(self, pos: np.ndarray, quat: np.ndarray) -> None:
        d = self.data
        d.mocap_pos[self._mocap] = pos
        d.mocap_quat[self._mocap] = quat
        d.qpos[self._wrist_qadr : self._wrist_qadr + 3] = pos
        d.qpos[self._wrist_qadr + 3 : self._wrist_qadr + 7] = quat
        d.qvel[self._wrist_dadr : self._wrist_dadr + 6] = 0.0

    @staticmethod
    def _unit_quat(quat) -> np.ndarray:
        q = as_finite_vector(quat, 4, "quaternion")
        n = np.linalg.norm(q)
        if n < 1e-9:
            raise ValueError("quaternion has zero norm")
        return q / n

    # ---- physics -------------------------------------------------------------------------------
    def step(self, duration_s: float | None = None) -> None:
        """Advance physics; DR forces and action noise are drawn once per call.

        Args:
            duration_s: simulated time to advance, rounded to whole physics steps (default: one control period).
        """
        duration = self.cfg.control_dt_s if duration_s is None else float(duration_s)
        n = max(1, round(duration / self.model.opt.timestep))
        m, d, dr = self.model, self.data, self.cfg.randomization
        if dr.enabled:
            noisy = self._hand_target + self.rng.normal(0.0, dr.action_noise_std, size=16)
            d.ctrl[self._hand_act] = np.clip(noisy, HAND_Q_LOWER, HAND_Q_UPPER)
            if self._obj_body is not None:
                force = self._random_force.update(
                    dr, self.rng, self.episode.random_force_scale, float(m.body_mass[self._obj_body]), duration
                )
                d.xfrc_applied[self._obj_body, :3] = force
        if self._wrist_path is None:
            mujoco.mj_step(m, d, nstep=n)
        else:
            p0, q0, p1, q1 = self._wrist_path
            for k in range(1, n + 1):
                d.mocap_pos[self._mocap] = p0 + (p1 - p0) * (k / n)
                d.mocap_quat[self._mocap] = quat_slerp(q0, q1, k / n)
                mujoco.mj_step(m, d)
            self._wrist_path = None
        # Derived quantities (sites, contacts, actuator forces) refer to the state after the last substep.
        mujoco.mj_forward(m, d)
        self._update_payload_compensation()
        self.history.push(self.observation())

    def _update_payload_compensation(self) -> None:
        """Arm torques that carry the hand's weight, like the Franka controller's end-effector load setting.

        Arm links use MuJoCo gravcomp; the hand cannot (gravcomp would also float the fingers on their own
        joints), so its weight at its current centre of mass is cancelled on the arm joints only, once per
        control period. The object's weight is not compensated.
        """
        if not self.cfg.with_arm:
            return
        m, d = self.model, self.data
        jac = np.zeros((3, m.nv))
        mujoco.mj_jacSubtreeCom(m, d, jac, self._hand_base)
        weight = m.body_subtreemass[self._hand_base] * m.opt.gravity
        d.qfrc_applied[self._arm_dadr] = -jac[:, self._arm_dadr].T @ weight

    @property
    def sim_time_s(self) -> float:
        return float(self.data.time)

    # ---- state ---------------------------------------------------------------------------------
    @property
    def hand_q(self) -> np.ndarray:
        return self.data.qpos[self._hand_qadr].copy()

    @property
    def hand_qd(self) -> np.ndarray:
        return self.data.qvel[self._hand_dadr].copy()

    @property
    def hand_target(self) -> np.ndarray:
        """The commanded (clamped, noise-free) hand target."""
        return self._hand_target.copy()

    @property
    def hand_torque(self) -> np.ndarray:
        """Actuator torques (N·m) of the last physics step, clipped to the effort limit."""
        return self.data.actuator_force[self._hand_act].copy()

    @property
    def arm_q(self) -> np.ndarray:
        self._require_arm()
        return self.data.qpos[self._arm_qadr].copy()

    @property
    def arm_qd(self) -> np.ndarray:
        self._require_arm()
        return self.data.qvel[self._arm_dadr].copy()

    @property
    def arm_target(self) -> np.ndarray:
        self._require_arm()
        return self._arm_target.copy()

    def _require_arm(self) -> None:
        if not self.cfg.with_arm:
            raise RuntimeError("this World has no arm (with_arm=False)")

    def keypoints(self) -> np.ndarray:
        """(8, 3) keypoints in the hand base frame, order KEYPOINT_NAMES (4 middle links, then 4 tips)."""
        d = self.data
        rot = d.xmat[self._hand_base].reshape(3, 3)
        return (d.site_xpos[self._sites] - d.xpos[self._hand_base]) @ rot

    def hand_base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the hand base frame: pos (3,), quat_wxyz (4,)."""
        return self.data.xpos[self._hand_base].copy(), self.data.xquat[self._hand_base].copy()

    def hand_clearance_m(self, hand_q, arm_q=None, wrist_pose=None) -> float:
        """Height of the hand's lowest point above the table top if the joints stood at `hand_q` (and `arm_q`, or
        with a mocap wrist the hand base at `wrist_pose` = (pos, quat_wxyz)).

        Kinematics on a scratch copy of the state, so the physics is untouched; the lowest point of each hand geom
        (sphere, capsule, box; any other shape by its bounding sphere) is exact. The robot node keeps its targets
        above the table with it (~20 µs a call).
        """
        if self._scratch is None:
            self._scratch = self._clearance_setup()
        d, weights, radius, top = self._scratch
        d.qpos[:] = self.data.qpos
        d.qpos[self._hand_qadr] = hand_q
        if arm_q is not None:
            self._require_arm()
            d.qpos[self._arm_qadr] = arm_q
        if wrist_pose is not None:
            if self.cfg.with_arm:
                raise RuntimeError("this World has an arm (with_arm=True); pass arm_q")
            d.qpos[self._wrist_qadr : self._wrist_qadr + 3] = wrist_pose[0]
            d.qpos[self._wrist_qadr + 3 : self._wrist_qadr + 7] = wrist_pose[1]
        mujoco.mj_kinematics(self.model, d)
        g = self._hand_geoms
        # Lowest point of a geom: its centre minus Σ |world z of local axis i| · w_i, minus r.
        low = d.geom_xpos[g, 2] - (np.abs(d.geom_xmat[g, 6:9]) * weights).sum(axis=1) - radius
        return float(low.min() - top)

    def _clearance_setup(self) -> tuple[mujoco.MjData, np.ndarray, np.ndarray, float]:
        m, g = self.model, self._hand_geoms
        kind, size = m.geom_type[g], m.geom_size[g]
        weights, radius = np.zeros((len(g), 3)), m.geom_rbound[g].copy()
        box, capsule, sphere = kind == _BOX, kind == _CAPSULE, kind == _SPHERE
        weights[box], radius[box] = size[box], 0.0
        weights[capsule, 2], radius[capsule] = size[capsule, 1], size[capsule, 0]
        radius[sphere] = size[sphere, 0]
        t = self._table_geom  # static: its pose does not depend on qpos
        top = float(self.data.geom_xpos[t, 2] + m.geom_size[t, 2])
        return mujoco.MjData(m), weights, radius, top

    def flange_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the Panda flange (arm variant)."""
        self._require_arm()
        sid = self.model.site(FLANGE_SITE).id
        return self.data.site_xpos[sid].copy(), matrix_to_quat(self.data.site_xmat[sid].reshape(3, 3))

    def palm_position(self) -> np.ndarray:
        """World position of the palm box's centre."""
        return self.data.geom_xpos[self._palm_geom].copy()

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the object: pos (3,), quat_wxyz (4,)."""
        self._require_object()
        q = self.data.qpos[self._obj_qadr : self._obj_qadr + 7]
        return q[:3].copy(), q[3:].copy() / np.linalg.norm(q[3:])

    def object_velocity(self) -> np.ndarray:
        """Object (linear world velocity, angular velocity in the body frame), (6,) as MuJoCo's free joint stores it."""
        self._require_object()
        return self.data.qvel[self._obj_dadr : self._obj_dadr + 6].copy()

    def object_pose_in_hand(self) -> tuple[np.ndarray, np.ndarray]:
        """Object pose in the hand base frame."""
        p_o, q_o = self.object_pose()
        p_b, q_b = self.hand_base_pose()
        rot = quat_to_matrix(q_b)
        q = quat_multiply(quat_conjugate(q_b), q_o)
        return rot.T @ (p_o - p_b), q / np.linalg.norm(q)

    def _require_object(self) -> None:
        if self._obj_body is None:
            raise RuntimeError("this World has no object (object_name=None)")

    def contacts_summary(self) -> dict:
        """Counts and flags from the current contacts (object vs fingertips / palm / table, hand vs table)."""
        d = self.data
        n = int(d.ncon)
        # The robot node publishes this at 100 Hz: a few contacts, looked up in per-geom flags (built once), since
        # each numpy set operation on them costs more than the whole loop.
        is_obj, is_hand, table = self._geom_is_object, self._geom_is_hand, self._table_geom
        others: set[int] = set()
        n_obj = 0
        hand_on_table = False
        for g1, g2 in zip(d.contact.geom1[:n].tolist(), d.contact.geom2[:n].tolist()):
            if is_obj[g1] or is_obj[g2]:
                n_obj += 1
                others.add(g2 if is_obj[g1] else g1)  # the geom touching the object
            if (is_hand[g1] and g2 == table) or (is_hand[g2] and g1 == table):
                hand_on_table = True
        return {
            "n_contacts": n,
            "n_object_contacts": n_obj,
            "fingertip_contact": [t in others for t in self._tip_geom_ids],
            "palm_contact": self._palm_geom in others,
            "hand_object_contact": any(is_hand[g] for g in others),
            "object_on_table": table in others,
            "hand_on_table": hand_on_table,
        }

    def observation(self) -> dict:
        """Proprioception (joint noise added when DR is enabled); keypoints are FK of the observed joint positions.

        Returns:
            hand_q, hand_qd, hand_target (16,), control_error = target - observed q, keypoints in the hand
            base frame (8, 3), sim_time_s; with an arm also arm_q and arm_target (7,).
        """
        q = self.hand_q
        dr = self.cfg.randomization
        if dr.enabled:
            q = q + self.episode.joint_obs_bias + self.rng.normal(0.0, dr.joint_obs_noise_white_std, size=16)
        obs = {
            "hand_q": q,
            "hand_qd": self.hand_qd,
            "hand_target": self.hand_target,
            "control_error": self.hand_target - q,
            "keypoints": self.kinematics.keypoints(q),
            "sim_time_s": self.sim_time_s,
        }
        if self.cfg.with_arm:
            obs["arm_q"] = self.arm_q
            obs["arm_target"] = self.arm_target
        return obs
