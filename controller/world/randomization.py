"""Domain randomization from the paper's table: per-episode model parameters, random object forces, observation and action noise."""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from controller.world.allegro import HAND_BACK_EMF_NMS


@dataclass
class RandomizationConfig:
    """One field per row of the paper's Domain Randomization table; `enabled=False` turns all of it off."""

    enabled: bool = False
    object_mass_kg: tuple[float, float] = (0.03, 0.25)  # absolute, U
    object_friction: tuple[float, float] = (0.5, 1.2)  # absolute sliding friction, U
    object_scale: tuple[float, float] = (0.95, 1.05)  # × nominal size, U
    hand_init_joint_noise: tuple[float, float] = (-0.05, 0.05)  # rad added to the initial joint positions, U
    hand_friction: tuple[float, float] = (0.5, 1.2)  # absolute sliding friction, U
    p_gain_scale: tuple[float, float] = (0.8, 1.1)  # × kp, U, per joint
    d_gain_scale: tuple[float, float] = (0.7, 1.2)  # × kd, U, per joint
    random_force_scales: tuple[float, ...] = (1.0, 2.0)  # one chosen per episode
    random_force_prob: float = 0.2  # chance per control period that a new force is drawn
    random_force_decay: float = 0.99  # force × decay every `random_force_interval_s`
    random_force_interval_s: float = 0.1
    # As in HORA/IsaacGym: F ~ N(0, I3) · scale · m_object (N). False: F ~ N(0, I3) · scale (N).
    random_force_mass_scaled: bool = True
    joint_obs_noise_white_std: float = 0.025  # rad, fresh each observation
    joint_obs_noise_episode_std: float = 0.005  # rad, bias drawn once per episode
    action_noise_std: float = 0.05  # rad added to the applied joint targets each control period


@dataclass
class EpisodeParams:
    """The values drawn for one episode (kept so a run can be logged and reproduced)."""

    object_mass_kg: float | None
    object_friction: float | None
    object_scale: float | None
    hand_friction: float
    kp_scale: np.ndarray
    kd_scale: np.ndarray
    random_force_scale: float
    joint_obs_bias: np.ndarray


def sample_episode(cfg: RandomizationConfig, rng: np.random.Generator, has_object: bool, n_hand: int = 16) -> EpisodeParams:
    """Draw one episode's parameters from `cfg` with `rng` (fixed draw order, so seeds reproduce)."""
    u = rng.uniform
    obj = (u(*cfg.object_mass_kg), u(*cfg.object_friction), u(*cfg.object_scale))
    return EpisodeParams(
        object_mass_kg=obj[0] if has_object else None,
        object_friction=obj[1] if has_object else None,
        object_scale=obj[2] if has_object else None,
        hand_friction=u(*cfg.hand_friction),
        kp_scale=u(*cfg.p_gain_scale, size=n_hand),
        kd_scale=u(*cfg.d_gain_scale, size=n_hand),
        random_force_scale=float(rng.choice(cfg.random_force_scales)),
        joint_obs_bias=rng.normal(0.0, cfg.joint_obs_noise_episode_std, size=n_hand),
    )


class ModelRandomizer:
    """Writes EpisodeParams into an MjModel and restores the nominal values it saved at construction."""

    _FIELDS = ("geom_friction", "geom_size", "geom_pos", "geom_rbound", "geom_aabb", "body_mass",
               "body_inertia", "body_ipos", "actuator_gainprm", "actuator_biasprm", "dof_damping")

    def __init__(self, model: mujoco.MjModel, object_body: int | None, hand_geoms: np.ndarray,
                 hand_actuators: np.ndarray, hand_dofs: np.ndarray):
        self.model = model
        self.object_body = object_body
        self.object_geoms = np.flatnonzero(model.geom_bodyid == object_body) if object_body is not None else np.array([], int)
        self.hand_geoms = np.asarray(hand_geoms)
        self.hand_actuators = np.asarray(hand_actuators)
        self.hand_dofs = np.asarray(hand_dofs)
        self._nominal = {name: getattr(model, name).copy() for name in self._FIELDS}

    def nominal(self, name: str) -> np.ndarray:
        """A copy of the nominal value of model field `name`."""
        return self._nominal[name].copy()

    def restore(self, data: mujoco.MjData) -> None:
        """Put every randomized field back to nominal (so randomization never accumulates)."""
        for name, value in self._nominal.items():
            getattr(self.model, name)[...] = value
        mujoco.mj_setConst(self.model, data)

    def apply(self, params: EpisodeParams, data: mujoco.MjData) -> None:
        """Restore nominal, then write `params`; derived constants (subtree mass, invweight) are recomputed."""
        m, nom = self.model, self._nominal
        for name, value in nom.items():
            getattr(m, name)[...] = value
        m.geom_friction[self.hand_geoms, 0] = params.hand_friction
        a = self.hand_actuators
        kp = nom["actuator_gainprm"][a, 0] * params.kp_scale
        m.actuator_gainprm[a, 0] = kp
        m.actuator_biasprm[a, 1] = -kp
        # The D term only: the drive's back-EMF part of the joint damping is the motor's, not the PD gain's.
        kd = nom["dof_damping"][self.hand_dofs] - HAND_BACK_EMF_NMS
        m.dof_damping[self.hand_dofs] = kd * params.kd_scale + HAND_BACK_EMF_NMS
        if self.object_body is not None and params.object_mass_kg is not None:
            g, b, s = self.object_geoms, self.object_body, params.object_scale
            m.geom_friction[g, 0] = params.object_friction
            m.geom_size[g] = nom["geom_size"][g] * s
            m.geom_pos[g] = nom["geom_pos"][g] * s
            m.geom_rbound[g] = nom["geom_rbound"][g] * s
            m.geom_aabb[g] = nom["geom_aabb"][g] * s
            mass_ratio = params.object_mass_kg / nom["body_mass"][b]
            m.body_mass[b] = params.object_mass_kg
            m.body_inertia[b] = nom["body_inertia"][b] * mass_ratio * s**2
            m.body_ipos[b] = nom["body_ipos"][b] * s
        mujoco.mj_setConst(m, data)


@dataclass
class RandomForce:
    """Decaying random force on the object: re-drawn with probability p each control period."""

    force: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def reset(self) -> None:
        self.force = np.zeros(3)

    def update(self, cfg: RandomizationConfig, rng: np.random.Generator, scale: float, mass_kg: float, dt_s: float) -> np.ndarray:
        """Advance by one control period of `dt_s` and return the force (N) to apply."""
        self.force = self.force * cfg.random_force_decay ** (dt_s / cfg.random_force_interval_s)
        if rng.random() < cfg.random_force_prob:
            self.force = rng.normal(size=3) * scale * (mass_kg if cfg.random_force_mass_scaled else 1.0)
        return self.force
