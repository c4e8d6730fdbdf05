"""Grasp physics on the mocap wrist: a power grasp holds a cube; an open hand facing down or sideways drops it.

The mocap wrist (with_arm=False) is used so the palm orientation is exact and the arm's own dynamics stay out of
the test. The wrist turns palm-up -> sideways by rotating 90° about the finger direction, which puts the thumb
and index side underneath the object.
"""

import numpy as np
import pytest

from controller.world import DEFAULT_HAND_Q, PALM_UP_QUAT, World, WorldConfig
from controller.world.transforms import axis_angle_to_quat, quat_multiply, quat_to_matrix

# Fingers curl over the 7 cm cube lying on the palm and press it down; the thumb, fully rotated in, presses
# its index-side face. Measured: the palm, middle and ring fingers and the thumb touch it; it creeps < 1 cm
# in 10 s palm up and < 0.5 cm sideways (thumb underneath); palm down it slips out (0.7 N·m fingers).
POWER_GRASP_Q = np.array([0.0, 1.4, 0.8, 0.6] * 3 + [1.396, 0.6, 1.0, 1.0])
PALM_DOWN_QUAT = quat_multiply(axis_angle_to_quat([1, 0, 0], np.pi), PALM_UP_QUAT)


@pytest.fixture
def world():
    return World(WorldConfig(with_arm=False, object_name="cube_large"))


def grasp(world: World) -> np.ndarray:
    """Close the hand around the cube resting on the upturned palm; returns the object's in-hand position."""
    world.step(0.3)
    world.set_hand_target(POWER_GRASP_Q)
    world.step(1.0)
    assert world.contacts_summary()["palm_contact"]
    assert len(hand_bodies_touching_object(world)) >= 4  # palm + at least three finger links: a grasp
    return world.object_pose_in_hand()[0]


def hand_bodies_touching_object(world: World) -> set[int]:
    m, d, obj, hand = world.model, world.data, world.layout.object_body, world.layout.hand_geoms
    bodies = set()
    for i in range(d.ncon):
        g1, g2 = d.contact.geom1[i], d.contact.geom2[i]
        if m.geom_bodyid[g1] == obj or m.geom_bodyid[g2] == obj:
            other = g2 if m.geom_bodyid[g1] == obj else g1
            if other in hand:
                bodies.add(int(m.geom_bodyid[other]))
    return bodies


def turn_sideways(world: World, seconds: float = 1.0) -> None:
    pos, quat = world.hand_base_pose()
    n = int(round(seconds / world.cfg.control_dt_s))
    for k in range(1, n + 1):
        world.set_wrist_pose(pos, quat_multiply(axis_angle_to_quat([1, 0, 0], np.pi / 2 * k / n), quat), interpolate=True)
        world.step()
    world.step(0.2)  # the weld lets the hand lag the mocap target by ~1° while turning; let it catch up
    palm_normal = quat_to_matrix(world.hand_base_pose()[1])[:, 0]
    assert abs(palm_normal[2]) < 1e-3  # horizontal


def distance_from_palm(world: World) -> float:
    return float(np.linalg.norm(world.object_pose_in_hand()[0]))


def test_power_grasp_palm_up_holds_10s(world):
    start = grasp(world)
    worst = 0.0
    for _ in range(100):  # 10 s
        world.step()
        worst = max(worst, np.linalg.norm(world.object_pose_in_hand()[0] - start))
    assert world.sim_time_s >= 11.0
    assert worst < 0.02, f"object moved {worst * 100:.1f} cm in the hand"
    assert world.contacts_summary()["hand_object_contact"]


def test_grasp_holds_sideways_then_opening_drops(world):
    start = grasp(world)
    turn_sideways(world)
    world.step(2.0)
    assert np.linalg.norm(world.object_pose_in_hand()[0] - start) < 0.02  # the grasp, not the palm, holds it now
    height_before = world.object_pose()[0][2]
    world.set_hand_target(DEFAULT_HAND_Q)
    world.step(1.0)
    assert distance_from_palm(world) > 0.12
    assert world.object_pose()[0][2] < height_before - 0.1
    assert not world.contacts_summary()["hand_object_contact"]


def test_open_hand_palm_down_drops(world):
    pos = np.array([0.45, 0.0, 0.55])
    world.reset(wrist_pose=(pos, PALM_DOWN_QUAT))
    rot = quat_to_matrix(world.hand_base_pose()[1])
    assert rot[2, 0] < -0.999  # palm normal points down
    # The cube starts touching the palm face from below.
    below_palm = pos + rot @ np.array([0.0111 + 0.036, 0.0, -0.0475])
    world.reset(wrist_pose=(pos, PALM_DOWN_QUAT), object_pose=(below_palm, [1, 0, 0, 0]))
    world.step(1.0)
    assert distance_from_palm(world) > 0.15
    summary = world.contacts_summary()
    assert summary["object_on_table"] and not summary["hand_object_contact"]
