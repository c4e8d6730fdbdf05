"""Joint limits, torque limits, target validation, arm hold at home, and seeded domain randomization."""

import dataclasses

import mujoco
import numpy as np
import pytest

from controller.world import (
    ARM_HOME_Q,
    HAND_EFFORT_LIMIT,
    HAND_Q_LOWER,
    HAND_Q_UPPER,
    HAND_QD_MAX,
    RandomizationConfig,
    World,
    WorldConfig,
)
from controller.world.allegro import HAND_BACK_EMF_NMS, HAND_DEFAULT_KD, HAND_DEFAULT_KP, HAND_SATURATED_SPEED_RAD_S

DR_ON = RandomizationConfig(enabled=True)


@pytest.fixture(scope="module")
def arm_world():
    return World(WorldConfig(with_arm=True, object_name="cube_large"))


def test_saturated_targets_respect_limits_and_torque(arm_world):
    """±10 rad square-wave targets: joints stay in range, torque within effort, nothing blows up."""
    w = arm_world
    w.reset()
    hand_act = w.layout.hand_actuators
    lim_tol = 0.01  # rad: MuJoCo joint limits are soft constraints
    for k in range(10):
        sign = 1.0 if k % 2 == 0 else -1.0
        applied = w.set_hand_target(np.full(16, 10.0 * sign))
        np.testing.assert_array_equal(applied, HAND_Q_UPPER if sign > 0 else HAND_Q_LOWER)
        for _ in range(25):  # one physics step at a time, so every step's torque is checked
            w.step(w.model.opt.timestep)
            assert np.all(np.abs(w.data.actuator_force[hand_act]) <= HAND_EFFORT_LIMIT + 1e-9)
            q = w.hand_q
            assert np.all(q >= HAND_Q_LOWER - lim_tol) and np.all(q <= HAND_Q_UPPER + lim_tol)
        w.step(0.25)
        assert np.all(np.isfinite(w.data.qvel)) and np.abs(w.hand_qd).max() < 30.0
    # After the last (negative) command the hand settles at its lower limits.
    w.step(0.5)
    np.testing.assert_allclose(w.hand_q, HAND_Q_LOWER, atol=0.05)


def test_non_finite_target_rejected(arm_world):
    w = arm_world
    w.reset()
    good = w.set_hand_target(np.full(16, 0.5))
    for bad in (np.full(16, np.nan), np.r_[np.zeros(15), np.inf]):
        with pytest.raises(ValueError):
            w.set_hand_target(bad)
        np.testing.assert_array_equal(w.hand_target, good)
        np.testing.assert_array_equal(w.data.ctrl[w.layout.hand_actuators], good)
    with pytest.raises(ValueError):
        w.set_hand_target(np.zeros(15))
    arm_good = w.set_arm_target(ARM_HOME_Q + 10.0)
    assert np.all(arm_good <= w.model.jnt_range[[w.model.joint(f"panda/joint{i}").id for i in range(1, 8)], 1])
    with pytest.raises(ValueError):
        w.set_arm_target(np.full(7, np.nan))
    np.testing.assert_array_equal(w.arm_target, arm_good)


def test_arm_holds_still_at_home(arm_world):
    w = arm_world
    w.reset()
    flange0, base0 = w.flange_pose()[0], w.hand_base_pose()[0]
    worst = 0.0
    for _ in range(20):  # 2 s
        w.step()
        worst = max(worst, np.linalg.norm(w.flange_pose()[0] - flange0), np.linalg.norm(w.hand_base_pose()[0] - base0))
    assert worst < 1e-3, f"drift {worst * 1e3:.3f} mm"
    assert np.abs(w.arm_q - ARM_HOME_Q).max() < 1e-3


def _dr_fields(world: World) -> dict:
    m = world.model
    return {n: getattr(m, n).copy() for n in ("geom_friction", "geom_size", "body_mass", "body_inertia",
                                              "actuator_gainprm", "actuator_biasprm", "dof_damping")}


def test_randomization_is_seeded_and_restores_nominal():
    nominal_world = World(WorldConfig(with_arm=False, object_name="syringe"))
    nominal = _dr_fields(nominal_world)
    cfg = WorldConfig(with_arm=False, object_name="syringe", seed=7, randomization=DR_ON)
    a, b = World(cfg), World(cfg)
    for _ in range(3):  # several episodes: same seed -> same draws, episode after episode
        for name, value in _dr_fields(a).items():
            np.testing.assert_array_equal(value, _dr_fields(b)[name], err_msg=name)
        np.testing.assert_array_equal(a.hand_q, b.hand_q)
        a.step(), b.step()
        np.testing.assert_array_equal(a.observation()["hand_q"], b.observation()["hand_q"])
        a.reset(), b.reset()
    c = World(dataclasses.replace(cfg, seed=8))
    assert not np.array_equal(_dr_fields(c)["body_mass"], _dr_fields(a)["body_mass"])

    # Values stay within the table's ranges around nominal, however many resets (no accumulation).
    obj, geoms = a.layout.object_body, a.layout.object_geoms
    act, dof = a.layout.hand_actuators, a.layout.hand_dof
    for _ in range(20):
        a.reset()
        ep = a.episode
        assert 0.03 <= a.model.body_mass[obj] <= 0.25
        assert 0.5 <= a.model.geom_friction[geoms[0], 0] <= 1.2
        np.testing.assert_allclose(a.model.geom_size[geoms], nominal["geom_size"][geoms] * ep.object_scale)
        assert 0.95 <= ep.object_scale <= 1.05
        kp = a.model.actuator_gainprm[act, 0] / nominal["actuator_gainprm"][act, 0]
        b = HAND_BACK_EMF_NMS  # the drive's back-EMF part of the damping is not randomized, the PD's kd is
        kd = (a.model.dof_damping[dof] - b) / (nominal["dof_damping"][dof] - b)
        assert np.all((kp >= 0.8) & (kp <= 1.1)) and np.all((kd >= 0.7) & (kd <= 1.2))
        np.testing.assert_allclose(a.model.actuator_biasprm[act, 1], -a.model.actuator_gainprm[act, 0])

    # Turning randomization off restores the nominal model exactly.
    a.cfg.randomization.enabled = False
    a.reset()
    for name, value in _dr_fields(a).items():
        np.testing.assert_array_equal(value, nominal[name], err_msg=name)
    assert a.episode is None


def test_random_force_and_noise_only_when_enabled():
    quiet = World(WorldConfig(with_arm=False, object_name="ball"))
    quiet.step()
    assert not np.any(quiet.data.xfrc_applied)
    np.testing.assert_array_equal(quiet.observation()["hand_q"], quiet.hand_q)

    noisy = World(WorldConfig(with_arm=False, object_name="ball", seed=1, randomization=RandomizationConfig(enabled=True)))
    forces = []
    for _ in range(30):
        noisy.step()
        forces.append(np.linalg.norm(noisy.data.xfrc_applied[noisy.layout.object_body, :3]))
    assert max(forces) > 0.0
    assert max(forces) < 10 * 2.0 * 0.25  # scale ≤ 2, mass ≤ 0.25 kg, |N(0, I3)| < 10
    err = np.stack([noisy.observation()["hand_q"] - noisy.hand_q for _ in range(200)])
    assert 0.015 < err.std() < 0.035  # white N(0, 0.025) + episode N(0, 0.005)


def test_stable_under_extreme_dr_gains():
    """Lowest kd, highest kp from the DR ranges at 2 ms: a full-range step settles without oscillating."""
    w = World(WorldConfig(with_arm=False, object_name=None, hand_kp=3.0 * 1.1, hand_kd=0.1 * 0.7))
    w.set_hand_target(HAND_Q_UPPER)
    w.step(0.5)
    w.set_hand_target(HAND_Q_LOWER)
    w.step(1.0)
    assert np.abs(w.hand_qd).max() < 0.05
    # Gravity sag with a soft kp is a few hundredths of a radian at most.
    assert np.abs(w.hand_q - HAND_Q_LOWER).max() < 0.05


def test_a_finger_driven_flat_out_stays_within_its_rated_speed():
    """Full-range target steps of one joint saturate its drive; the drive's torque falls with speed, so the joint
    runs near HAND_SATURATED_SPEED_RAD_S instead of effort / kd = 7 rad/s (above the rated 6.28). One joint at a
    time: fingers that strike each other are the robot node's to prevent (tests/faults/test_fault_limits.py)."""
    w = World(WorldConfig(with_arm=False, object_name=None))
    for j in (1, 2, 9, 13):  # proximal and middle flexion, the ring's, the thumb's
        w.reset()
        peak = 0.0
        for side in (HAND_Q_UPPER, HAND_Q_LOWER, HAND_Q_UPPER):
            target = w.hand_target
            target[j] = side[j]
            w.set_hand_target(target)
            for _ in range(200):
                w.step(w.model.opt.timestep)
                peak = max(peak, abs(w.hand_qd[j]))
        assert peak <= HAND_QD_MAX[j] * 1.05, f"joint {j} at {peak / HAND_QD_MAX[j]:.2f}x the rated speed"
        assert peak >= 0.8 * HAND_SATURATED_SPEED_RAD_S  # it does run flat out


def test_the_drive_is_the_plain_pd_law_when_not_saturated():
    """Unsaturated, actuator force minus the joint's back-EMF damping is kp (q̃ − q) − kd q̇, as before."""
    w = World(WorldConfig(with_arm=False, object_name=None))
    m, d = w.model, w.data
    j, act = w.layout.hand_dof[1], w.layout.hand_actuators[1]
    w.set_hand_target(np.clip(w.hand_q + 0.05, HAND_Q_LOWER, HAND_Q_UPPER))
    d.qvel[j] = 0.8
    mujoco.mj_forward(m, d)
    e = d.ctrl[act] - d.qpos[w.layout.hand_qpos[1]]
    drive = d.actuator_force[act] - m.dof_damping[j] * d.qvel[j]
    assert abs(e * HAND_DEFAULT_KP) + abs(HAND_BACK_EMF_NMS * 0.8) < HAND_EFFORT_LIMIT[1]  # not saturated
    np.testing.assert_allclose(drive, HAND_DEFAULT_KP * e - HAND_DEFAULT_KD * d.qvel[j], atol=1e-6)


def test_hand_clearance_is_the_height_of_the_hands_lowest_point_above_the_table():
    """Lowered onto the table, the hand first touches it where its clearance reaches zero."""
    w = World(WorldConfig(with_arm=False, object_name=None))
    pos, quat = w.hand_base_pose()
    top = w.hand_clearance_m(w.hand_q)
    assert top > 0.05
    for z in np.linspace(pos[2] - top + 0.004, pos[2] - top - 0.004, 9):
        w.set_wrist_pose(np.array([pos[0], pos[1], z]), quat)
        mujoco.mj_forward(w.model, w.data)
        clearance = w.hand_clearance_m(w.hand_q)
        np.testing.assert_allclose(clearance, z - (pos[2] - top), atol=1e-6)  # the hand is rigid here
        touching = w.contacts_summary()["hand_on_table"]
        if abs(clearance) > 1e-3:
            assert touching == (clearance < 0), f"clearance {clearance * 1e3:.1f} mm, touching {touching}"
