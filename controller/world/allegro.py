"""Allegro right hand (16 DoF) written as MJCF from the public kinematic and inertial facts in docs/robot-facts.md."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .transforms import fmt, matrix_to_quat, rpy_to_matrix

PREFIX = "allegro/"
FINGERS = ("index", "middle", "ring", "thumb")
HAND_BASE_BODY = PREFIX + "hand_base"
PALM_GEOM = PREFIX + "palm"

LINK_RADIUS_M = 0.0196 / 2  # link cross-section 0.0196 m
TIP_RADIUS_M = 0.012
TIP_MASS_KG = 0.0168
# Rubber tips: sliding ≈ 1; torsional (m) and rolling (m) friction keep a fingertip
# grasp from spinning/rolling the object about the contact normal.
TIP_FRICTION = (1.0, 0.005, 0.0001)
LINK_FRICTION = (1.0, 0.005, 0.0001)
# Reflected motor inertia (kg·m²), our choice: makes the smallest joint inertia ~1e-4 so
# ω = sqrt(kp/I) stays ≲ 200 rad/s and ω·dt ≪ 2 at the 2 ms physics step (see docs/world.md).
HAND_ARMATURE = 1e-4
# Joint-limit constraint time constant (s): stiffer than MuJoCo's 0.02 default so a finger driven into its
# stop at full speed overshoots by < 0.01 rad; ≥ 2 physics steps as MuJoCo requires for stability.
LIMIT_SOLREF = (0.005, 1.0)
HAND_EFFORT_NM = 0.7  # upper end of the facts' 0.35–0.7 N·m; τ_max/kd = 7 rad/s ≈ the 6.28 rad/s velocity limit
HAND_DEFAULT_KP = 3.0
HAND_DEFAULT_KD = 0.1
# The drive's torque falls with speed (a DC motor's back-EMF): a saturated finger brakes with this extra damping,
# so driven flat out it settles at HAND_EFFORT_NM / (kd + b) = 0.65 × the rated 6.28 rad/s. The margin covers
# the thumb's coupled joints and fingers that strike each other (`dexgen bench limits`: ≤ 1.05 × rated with it,
# 1.08 × at 0.75). Unsaturated, the actuator adds +b q̇ inside its clip and the joint −b q̇ outside it: the PD law
# is unchanged.
HAND_SATURATED_SPEED_RAD_S = 0.65 * 6.28
HAND_BACK_EMF_NMS = HAND_EFFORT_NM / HAND_SATURATED_SPEED_RAD_S - HAND_DEFAULT_KD


@dataclass(frozen=True)
class JointFact:
    """One revolute joint: pose of its frame in the parent link frame, axis and limits."""

    offset: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower: float
    upper: float


@dataclass(frozen=True)
class FingerFact:
    """Four joints, the fixed tip offset in the last link, and link masses (kg) of links 0..3."""

    joints: tuple[JointFact, JointFact, JointFact, JointFact]
    tip_offset: tuple[float, float, float]
    link_masses: tuple[float, float, float, float]


def _long_finger(offset, roll) -> FingerFact:
    return FingerFact(
        joints=(
            JointFact(offset, (roll, 0.0, 0.0), (0, 0, 1), -0.47, 0.47),
            JointFact((0, 0, 0.0164), (0, 0, 0), (0, 1, 0), -0.196, 1.61),
            JointFact((0, 0, 0.054), (0, 0, 0), (0, 1, 0), -0.174, 1.709),
            JointFact((0, 0, 0.0384), (0, 0, 0), (0, 1, 0), -0.227, 1.618),
        ),
        tip_offset=(0, 0, 0.0267),
        link_masses=(0.0119, 0.065, 0.0355, 0.0096),
    )


FINGER_FACTS: dict[str, FingerFact] = {
    "index": _long_finger((0, 0.0435, -0.001542), -0.0873),
    "middle": _long_finger((0, 0, 0.0007), 0.0),
    "ring": _long_finger((0, -0.0435, -0.001542), 0.0873),
    "thumb": FingerFact(
        joints=(
            JointFact((-0.0182, 0.019333, -0.045987), (0, -1.658, -1.571), (-1, 0, 0), 0.263, 1.396),
            JointFact((-0.027, 0.005, 0.0399), (0, 0, 0), (0, 0, 1), -0.105, 1.163),
            JointFact((0, 0, 0.0177), (0, 0, 0), (0, 1, 0), -0.189, 1.644),
            JointFact((0, 0, 0.0514), (0, 0, 0), (0, 1, 0), -0.162, 1.719),
        ),
        tip_offset=(0, 0, 0.0423),
        # Facts give the thumb total 0.1231 kg with the tip 0.0168; our split of the rest.
        link_masses=(0.0176, 0.0119, 0.038, 0.0388),
    ),
}

PALM_SIZE_M = (0.0408, 0.1130, 0.095)  # full extents x, y, z
PALM_CENTER_M = (-0.0093, 0.0, -0.0475)
PALM_MASS_KG = 0.4154

HAND_JOINT_NAMES: tuple[str, ...] = tuple(f"{PREFIX}j{i}" for i in range(16))
HAND_ACTUATOR_NAMES: tuple[str, ...] = tuple(f"{PREFIX}a{i}" for i in range(16))
HAND_Q_LOWER = np.array([j.lower for f in FINGERS for j in FINGER_FACTS[f].joints])
HAND_Q_UPPER = np.array([j.upper for f in FINGERS for j in FINGER_FACTS[f].joints])
HAND_EFFORT_LIMIT = np.full(16, HAND_EFFORT_NM)
HAND_QD_MAX = np.full(16, 6.28)  # rated joint speed (robot-facts: ≈ 6.28 rad/s); the robot node enforces it
# Ours, no published figure: the robot node's hand targets reach the rated speed in 0.1 s at most. A target that
# reversed at once made the under-damped finger servo (ζ ≈ 0.75) overshoot the rated speed by up to 1.4×.
HAND_QDD_MAX = np.full(16, 60.0)
# Keypoint order: the 4 middle-link points (between PIP and DIP; thumb: its third link), then the 4 tips.
KEYPOINT_NAMES: tuple[str, ...] = tuple(f"{f}_mid" for f in FINGERS) + tuple(f"{f}_tip" for f in FINGERS)
KEYPOINT_SITE_NAMES: tuple[str, ...] = tuple(PREFIX + n for n in KEYPOINT_NAMES)
NUM_KEYPOINTS = len(KEYPOINT_NAMES)
FINGERTIP_GEOM_NAMES: tuple[str, ...] = tuple(f"{PREFIX}{f}_tip" for f in FINGERS)


def link_body_name(finger: str, k: int) -> str:
    """Body of link k (0..3) of a finger; link k moves with joint k."""
    return f"{PREFIX}{finger}_link{k}"


def _link_geoms(finger: str, k: int, child_offset: np.ndarray, mass: float) -> list[str]:
    name = f"{PREFIX}{finger}_link{k}_col"
    common = f'mass="{mass:.6g}" friction="{fmt(LINK_FRICTION)}" rgba="0.15 0.15 0.15 1"'
    length = float(np.linalg.norm(child_offset))
    if length < 0.02:  # the short knuckle blocks (links 0 of fingers, link 1 of thumb)
        half = (LINK_RADIUS_M, LINK_RADIUS_M, length / 2)
        return [f'<geom name="{name}" type="box" size="{fmt(half)}" pos="{fmt(child_offset / 2)}" {common}/>']
    return [
        f'<geom name="{name}" type="capsule" size="{LINK_RADIUS_M:.6g}" '
        f'fromto="0 0 0 {fmt(child_offset)}" {common}/>'
    ]


def _finger_xml(finger: str, finger_index: int, indent: str, kd: float) -> str:
    fact = FINGER_FACTS[finger]
    lines: list[str] = []
    depth = indent
    for k, joint in enumerate(fact.joints):
        quat = matrix_to_quat(rpy_to_matrix(*joint.rpy))
        jname = HAND_JOINT_NAMES[4 * finger_index + k]
        lines.append(f'{depth}<body name="{link_body_name(finger, k)}" pos="{fmt(joint.offset)}" quat="{fmt(quat)}">')
        inner = depth + "  "
        lines.append(
            f'{inner}<joint name="{jname}" type="hinge" axis="{fmt(joint.axis)}" '
            f'range="{joint.lower:.6g} {joint.upper:.6g}" limited="true" solreflimit="{fmt(LIMIT_SOLREF)}" '
            f'armature="{HAND_ARMATURE:.6g}" damping="{kd + HAND_BACK_EMF_NMS:.6g}"/>'
        )
        child = np.array(fact.joints[k + 1].offset if k < 3 else fact.tip_offset, dtype=float)
        lines += [inner + g for g in _link_geoms(finger, k, child, fact.link_masses[k])]
        if k == 2:
            lines.append(f'{inner}<site name="{PREFIX}{finger}_mid" pos="{fmt(child / 2)}" size="0.004" rgba="0 0.6 1 1"/>')
        if k == 3:
            lines.append(
                f'{inner}<geom name="{PREFIX}{finger}_tip" type="sphere" size="{TIP_RADIUS_M}" pos="{fmt(child)}" '
                f'mass="{TIP_MASS_KG}" friction="{fmt(TIP_FRICTION)}" condim="6" rgba="0.9 0.9 0.9 1"/>'
            )
            lines.append(f'{inner}<site name="{PREFIX}{finger}_tip" pos="{fmt(child)}" size="0.004" rgba="1 0.3 0 1"/>')
        depth = inner
    for k in reversed(range(4)):
        lines.append(indent + "  " * k + "</body>")
    return "\n".join(lines)


def hand_body_xml(pos=(0, 0, 0), quat=(1, 0, 0, 0), indent: str = "    ", kd: float = HAND_DEFAULT_KD,
                  free_joint: str | None = None) -> str:
    """The hand base body (palm frame = the keypoints' frame) with its four fingers, to nest in any parent.

    `free_joint` names a free joint for the base (a floating hand driven by a weld to a mocap wrist).
    The PD's D term `kd` is joint damping (see hand_actuator_xml for why it sits outside the torque clip); the
    joints' damping is kd + HAND_BACK_EMF_NMS.
    """
    inner = indent + "  "
    parts = [
        f'{indent}<body name="{HAND_BASE_BODY}" pos="{fmt(pos)}" quat="{fmt(quat)}">',
        *([f'{inner}<freejoint name="{free_joint}"/>'] if free_joint else []),
        f'{inner}<site name="{PREFIX}hand_base" size="0.005" rgba="1 1 0 1"/>',
        f'{inner}<geom name="{PALM_GEOM}" type="box" size="{fmt(np.array(PALM_SIZE_M) / 2)}" '
        f'pos="{fmt(PALM_CENTER_M)}" mass="{PALM_MASS_KG}" friction="{fmt(LINK_FRICTION)}" rgba="0.2 0.2 0.2 1"/>',
    ]
    parts += [_finger_xml(f, i, inner, kd) for i, f in enumerate(FINGERS)]
    parts.append(f"{indent}</body>")
    return "\n".join(parts)


def hand_contact_xml() -> str:
    """Excluded pairs: links of one finger, and the palm with the proximal links that sit against it."""
    pairs = []
    for f in FINGERS:
        links = [link_body_name(f, k) for k in range(4)]
        pairs += [(links[a], links[b]) for a in range(4) for b in range(a + 2, 4)]
        # The base is welded to the world in the standalone model, where MuJoCo's parent filter does not apply.
        pairs += [(HAND_BASE_BODY, links[0]), (HAND_BASE_BODY, links[1])]
        if f == "thumb":
            pairs += [(HAND_BASE_BODY, links[2])]
    return "\n".join(f'    <exclude body1="{a}" body2="{b}"/>' for a, b in pairs)


def hand_actuator_xml(kp: float = HAND_DEFAULT_KP) -> str:
    """Position servos with a torque–speed curve: τ = clip(kp(q̃ − q) + b q̇, ±effort) − (kd + b) q̇.

    The −(kd + b) q̇ term is joint damping. With the D term inside the clip (clip(kp e − kd q̇)) a saturated
    finger has no damping at all and was measured at ~40 rad/s when slammed across its range. Outside the clip,
    unsaturated, it is the plain PD law kp e − kd q̇; saturated it is ±effort − (kd + b) q̇, a drive whose torque
    falls with speed, which bounds a finger driven flat out at effort / (kd + b) (HAND_SATURATED_SPEED_RAD_S).
    The +b q̇ inside the clip is written by `set_back_emf` after compiling (see there).
    """
    return "\n".join(
        f'    <position name="{HAND_ACTUATOR_NAMES[i]}" joint="{HAND_JOINT_NAMES[i]}" kp="{kp:.6g}" '
        f'ctrlrange="{HAND_Q_LOWER[i]:.6g} {HAND_Q_UPPER[i]:.6g}" ctrllimited="true" '
        f'forcerange="{-HAND_EFFORT_LIMIT[i]:.6g} {HAND_EFFORT_LIMIT[i]:.6g}" forcelimited="true"/>'
        for i in range(16)
    )


def set_back_emf(model) -> None:
    """Give the compiled hand actuators their +b q̇ term (biasprm[2] = b).

    Not in the MJCF: MuJoCo's compiler reads a positive biasprm[2] on a position actuator as a damping ratio and
    turns it into −kv, which is the opposite of this term.
    """
    for name in HAND_ACTUATOR_NAMES:
        model.actuator(name).biasprm[2] = HAND_BACK_EMF_NMS


def allegro_hand_mjcf(kp: float = HAND_DEFAULT_KP, kd: float = HAND_DEFAULT_KD) -> str:
    """Standalone MJCF of the hand alone, base fixed at the world origin (for kinematic chains and FK)."""
    return f"""<mujoco model="allegro_right">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <worldbody>
{hand_body_xml(kd=kd)}
  </worldbody>
  <contact>
{hand_contact_xml()}
  </contact>
  <actuator>
{hand_actuator_xml(kp)}
  </actuator>
</mujoco>
"""
