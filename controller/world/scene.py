"""Assemble the MuJoCo scene: floor, table, object, and the hand either on the Panda or on a mocap wrist."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import mujoco

from . import allegro, panda
from .objects import TableSpec, get_object, object_body_xml, table_body_xml
from .transforms import fmt

log = logging.getLogger(__name__)

WRIST_MOCAP_BODY = "wrist_mocap"
WRIST_FREE_JOINT = "allegro/wrist_free"
# Weld between the mocap wrist and the floating hand base: time constant 2.5 physics steps (MuJoCo wants
# ≥ 2) and impedance 0.99–0.999, measured to leave < 0.01 mm / 0.2 mrad of sag with a 120 g cube in the grasp.
WRIST_WELD_SOLREF = (0.005, 1.0)
WRIST_WELD_SOLIMP = (0.99, 0.999, 0.001)
INTEGRATORS = ("implicitfast", "implicit", "Euler", "RK4")
# 2 ms: 50 substeps per 0.1 s control period. Stable because the PD damping enters implicitly
# (implicitfast) and ω = sqrt(kp / I_min) ≈ 160 rad/s for the hand gives ω·dt ≈ 0.3 ≪ 2; see docs/world.md.
DEFAULT_PHYSICS_DT_S = 0.002


@dataclass
class SceneConfig:
    """What goes into the scene and how it is integrated."""

    with_arm: bool = True
    object_name: str | None = "cube_large"  # None: no object
    physics_dt_s: float = DEFAULT_PHYSICS_DT_S
    integrator: str = "implicitfast"
    hand_kp: float = allegro.HAND_DEFAULT_KP
    hand_kd: float = allegro.HAND_DEFAULT_KD
    # Elliptic cones with impratio > 1 make frictional grasps stiff instead of slowly creeping.
    cone: str = "elliptic"
    impratio: float = 10.0
    table: TableSpec = field(default_factory=TableSpec)
    arm_base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)


def scene_mjcf(cfg: SceneConfig) -> str:
    """The scene as an MJCF string."""
    if cfg.integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {cfg.integrator!r}")
    if not cfg.physics_dt_s > 0:
        raise ValueError("physics_dt_s must be > 0")
    if cfg.with_arm:
        hand = allegro.hand_body_xml(pos=panda.hand_mount_pos(), indent=" " * 20, kd=cfg.hand_kd)
        robot = panda.arm_body_xml(hand, base_pos=cfg.arm_base_pos)
        actuators = panda.arm_actuator_xml() + "\n" + allegro.hand_actuator_xml(cfg.hand_kp)
        excludes = f'    <exclude body1="{panda.HAND_MOUNT_BODY}" body2="{allegro.HAND_BASE_BODY}"/>'
        equality = ""
    else:
        # A floating hand welded to a mocap body: the wrist pose is set directly (pretraining, as in the paper),
        # and because the hand is a dynamic body its velocity enters the contacts (a mocap parent would not
        # have one, so a fast-moving palm would sink into the object instead of pushing it).
        hand = allegro.hand_body_xml(pos=(0.5, 0, 0.6), indent="    ", kd=cfg.hand_kd, free_joint=WRIST_FREE_JOINT)
        robot = f'    <body name="{WRIST_MOCAP_BODY}" mocap="true" pos="0.5 0 0.6"/>\n{hand}'
        actuators = allegro.hand_actuator_xml(cfg.hand_kp)
        excludes = ""
        equality = (
            f'  <equality>\n    <weld name="wrist_weld" body1="{WRIST_MOCAP_BODY}" body2="{allegro.HAND_BASE_BODY}" '
            f'relpose="0 0 0 1 0 0 0" solref="{fmt(WRIST_WELD_SOLREF)}" solimp="{fmt(WRIST_WELD_SOLIMP)}"/>\n  </equality>'
        )
    obj = object_body_xml(get_object(cfg.object_name)) if cfg.object_name else ""
    return f"""<mujoco model="dexgen_world">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.physics_dt_s:.6g}" integrator="{cfg.integrator}" cone="{cfg.cone}" impratio="{cfg.impratio:.6g}"/>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <worldbody>
    <light name="top" pos="0.5 0 2.0" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="3 3 0.05" rgba="0.85 0.85 0.85 1"/>
{table_body_xml(cfg.table)}
{robot}
{obj}
  </worldbody>
  <contact>
{allegro.hand_contact_xml()}
{excludes}
  </contact>
{equality}
  <actuator>
{actuators}
  </actuator>
</mujoco>
"""


def build_scene(cfg: SceneConfig | None = None) -> mujoco.MjModel:
    """Compile the scene for `cfg` (defaults: hand on the Panda, `cube_large`, 2 ms implicitfast)."""
    cfg = cfg or SceneConfig()
    model = mujoco.MjModel.from_xml_string(scene_mjcf(cfg))
    allegro.set_back_emf(model)
    log.debug("built scene: nq=%d nu=%d ngeom=%d dt=%.4g", model.nq, model.nu, model.ngeom, model.opt.timestep)
    return model
