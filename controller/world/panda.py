"""Franka Panda (7 DoF) written as MJCF from the modified-DH (Craig) table in docs/robot-facts.md, with a flange mount for the hand."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .transforms import fmt

PREFIX = "panda/"


@dataclass(frozen=True)
class DHRow:
    """Craig modified DH: T = RotX(alpha) · TransX(a) · RotZ(q) · TransZ(d)."""

    a: float
    d: float
    alpha: float
    lower: float
    upper: float
    tau_max: float
    kp: float
    kd: float
    mass: float
    radius: float  # our capsule radius for the link's collision geometry


PANDA_DH: tuple[DHRow, ...] = (
    DHRow(0.0, 0.333, 0.0, -2.8973, 2.8973, 87.0, 4500.0, 450.0, 4.97, 0.06),
    DHRow(0.0, 0.0, -np.pi / 2, -1.7628, 1.7628, 87.0, 4500.0, 450.0, 0.65, 0.06),
    DHRow(0.0, 0.316, np.pi / 2, -2.8973, 2.8973, 87.0, 3500.0, 350.0, 3.23, 0.055),
    DHRow(0.0825, 0.0, np.pi / 2, -3.0718, -0.0698, 87.0, 3500.0, 350.0, 3.59, 0.055),
    DHRow(-0.0825, 0.384, -np.pi / 2, -2.8973, 2.8973, 12.0, 2000.0, 200.0, 1.23, 0.05),
    DHRow(0.0, 0.0, np.pi / 2, -0.0175, 3.7525, 12.0, 2000.0, 200.0, 1.67, 0.045),
    DHRow(0.088, 0.0, np.pi / 2, -2.8973, 2.8973, 12.0, 2000.0, 200.0, 0.74, 0.04),
)
FLANGE_D_M = 0.107
ARM_ARMATURE = 0.1
ARM_DAMPING = 1.0

ARM_JOINT_NAMES: tuple[str, ...] = tuple(f"{PREFIX}joint{i + 1}" for i in range(7))
ARM_ACTUATOR_NAMES: tuple[str, ...] = tuple(f"{PREFIX}a{i + 1}" for i in range(7))
ARM_Q_LOWER = np.array([r.lower for r in PANDA_DH])
ARM_Q_UPPER = np.array([r.upper for r in PANDA_DH])
ARM_EFFORT_LIMIT = np.array([r.tau_max for r in PANDA_DH])
# Rated joint speed and acceleration (Franka's "Robot and interface specifications"); the robot node enforces them.
ARM_QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
ARM_QDD_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
ARM_HOME_Q = np.array([0.0, 0.0, 0.0, -np.pi / 2, 0.0, np.pi / 2, -np.pi / 4])
FLANGE_SITE = PREFIX + "flange"
HAND_MOUNT_BODY = PREFIX + "hand_mount"
# Mount (our choice): the hand is coaxial with the flange (palm base on the flange, fingers along
# flange +z, like a forearm) and turned +π/4 about flange z, so that at ARM_HOME_Q the fingers point
# down and the palm normal (hand +x) faces world +x, away from the robot, over the table.
MOUNT_YAW_RAD = np.pi / 4
MOUNT_PLATE_M = 0.01  # adapter plate between the flange and the palm's wrist face
PALM_DEPTH_M = 0.095  # hand base origin sits at the finger roots, the palm's wrist face is 0.095 m below


def _joint_frame(row: DHRow) -> tuple[np.ndarray, np.ndarray]:
    """Position and quaternion of joint frame i in frame i-1 (RotX·TransX, then TransZ along the new z)."""
    ca, sa = np.cos(row.alpha), np.sin(row.alpha)
    pos = np.array([row.a, -sa * row.d, ca * row.d])
    quat = np.array([np.cos(row.alpha / 2), np.sin(row.alpha / 2), 0.0, 0.0])
    return pos, quat


def arm_body_xml(hand_xml: str, base_pos=(0, 0, 0), indent: str = "    ") -> str:
    """Base, 7 links with gravity compensation, and the hand mount holding `hand_xml` (a body element)."""
    lines = [f'{indent}<body name="{PREFIX}link0" pos="{fmt(base_pos)}">']
    lines.append(
        f'{indent}  <geom name="{PREFIX}link0_col" type="cylinder" size="0.07 0.05" pos="0 0 0.05" '
        f'contype="2" conaffinity="1" rgba="0.95 0.95 0.95 1"/>'
    )
    depth = indent + "  "
    for i, row in enumerate(PANDA_DH):
        pos, quat = _joint_frame(row)
        lines.append(f'{depth}<body name="{PREFIX}link{i + 1}" pos="{fmt(pos)}" quat="{fmt(quat)}" gravcomp="1">')
        inner = depth + "  "
        lines.append(
            f'{inner}<joint name="{ARM_JOINT_NAMES[i]}" type="hinge" axis="0 0 1" range="{row.lower:.6g} {row.upper:.6g}" '
            f'limited="true" armature="{ARM_ARMATURE}" damping="{ARM_DAMPING}"/>'
        )
        # The link spans from this joint to the next joint's origin (or the flange).
        nxt = _joint_frame(PANDA_DH[i + 1])[0] if i < 6 else np.array([0, 0, FLANGE_D_M])
        common = f'mass="{row.mass}" contype="2" conaffinity="1" rgba="0.95 0.95 0.95 1"'
        if i == 6:  # flat-ended, so it stops at the flange instead of poking into the palm
            lines.append(
                f'{inner}<geom name="{PREFIX}link{i + 1}_col" type="cylinder" size="{row.radius}" '
                f'fromto="0 0 0 {fmt(nxt)}" {common}/>'
            )
        elif np.linalg.norm(nxt) < 1e-6:
            lines.append(f'{inner}<geom name="{PREFIX}link{i + 1}_col" type="sphere" size="{row.radius}" {common}/>')
        else:
            lines.append(
                f'{inner}<geom name="{PREFIX}link{i + 1}_col" type="capsule" size="{row.radius}" '
                f'fromto="0 0 0 {fmt(nxt)}" {common}/>'
            )
        depth = inner
    mount_quat = np.array([np.cos(MOUNT_YAW_RAD / 2), 0, 0, np.sin(MOUNT_YAW_RAD / 2)])
    lines += [
        f'{depth}<site name="{FLANGE_SITE}" pos="0 0 {FLANGE_D_M}" size="0.006" rgba="1 0 1 1"/>',
        f'{depth}<body name="{HAND_MOUNT_BODY}" pos="0 0 {FLANGE_D_M}" quat="{fmt(mount_quat)}" gravcomp="1">',
        f'{depth}  <geom name="{PREFIX}mount_plate" type="cylinder" size="0.035 {MOUNT_PLATE_M / 2}" '
        f'pos="0 0 {MOUNT_PLATE_M / 2}" mass="0.05" contype="2" conaffinity="1" rgba="0.4 0.4 0.4 1"/>',
        hand_xml,
        f"{depth}</body>",
    ]
    for k in reversed(range(8)):
        lines.append(indent + "  " * k + "</body>")
    return "\n".join(lines)


def hand_mount_pos() -> tuple[float, float, float]:
    """Hand base position in the mount frame: the palm's wrist face rests on the adapter plate."""
    return (0.0, 0.0, MOUNT_PLATE_M + PALM_DEPTH_M)


def arm_actuator_xml() -> str:
    """Joint position servos with the facts' kp/kd; torque clipped to τ max."""
    return "\n".join(
        f'    <position name="{ARM_ACTUATOR_NAMES[i]}" joint="{ARM_JOINT_NAMES[i]}" kp="{r.kp}" kv="{r.kd}" '
        f'ctrlrange="{r.lower:.6g} {r.upper:.6g}" ctrllimited="true" '
        f'forcerange="{-r.tau_max} {r.tau_max}" forcelimited="true"/>'
        for i, r in enumerate(PANDA_DH)
    )
