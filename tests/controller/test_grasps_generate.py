"""HeuristicSample + Assign + NoCollision, and GraspRRTExpand: grasps touch their contacts, nothing overlaps."""

import numpy as np
import pytest

from controller.grasps import (
    SOURCE_HEURISTIC,
    SOURCE_RRT,
    GraspGenConfig,
    GraspGenerator,
    grasp_analysis,
    grasp_distance,
)
from controller.world import HAND_Q_LOWER, HAND_Q_UPPER
from controller.world.transforms import quat_to_matrix

CFG = GraspGenConfig(reach_cloud_size=3000, surface_pool_size=1024)


@pytest.fixture(scope="module")
def generator():
    return GraspGenerator("cube_large", CFG, seed=3)


@pytest.fixture(scope="module")
def cache(generator):
    return generator.generate(24)


def check_grasp_valid(generator: GraspGenerator, g) -> None:
    kin, cfg = generator.kin, generator.cfg
    assert np.all(g.hand_q >= HAND_Q_LOWER - 1e-12) and np.all(g.hand_q <= HAND_Q_UPPER + 1e-12)
    assert 2 <= g.finger_mask.sum() <= 4 and g.finger_mask[3]  # the thumb always takes part
    rot = quat_to_matrix(g.object_quat)
    tips_obj = (kin.tip_positions(g.hand_q) - g.object_pos) @ rot
    wanted = g.contact_points + kin.tip_radius_m * g.contact_normals
    err = np.linalg.norm(tips_obj - wanted, axis=1)[g.finger_mask]
    assert err.max() <= cfg.ik_tol_m
    # Contacts are on the surface with unit normals, and pass GraspAnalysis.
    pts, nrm = g.contact_points[g.finger_mask], g.contact_normals[g.finger_mask]
    assert np.abs(generator.surface.sdf(pts)).max() < 1e-6
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-9)
    assert grasp_analysis(nrm, cfg.nfo_threshold)
    # The tip spheres touch the object: their signed distance from it is about their radius.
    tip_sdf = generator.surface.sdf(tips_obj[g.finger_mask])
    assert np.abs(tip_sdf - kin.tip_radius_m).max() <= cfg.ik_tol_m + 1e-9
    assert kin.deepest_penetration(g.hand_q, g.object_pos, g.object_quat) <= cfg.penetration_tol_m


def test_generated_grasps_touch_their_contacts_and_are_collision_free(generator, cache):
    assert len(cache) == 24
    n_heur = int(np.count_nonzero(cache.source == SOURCE_HEURISTIC))
    assert n_heur == round(24 * CFG.heuristic_fraction)
    assert int(np.count_nonzero(cache.source == SOURCE_RRT)) == 24 - n_heur
    for i in range(len(cache)):
        check_grasp_valid(generator, cache.grasp(i))
    # Unassigned fingers carry no contact.
    assert np.all(np.isnan(cache.contact_points[~cache.finger_mask]))


def test_collision_check_sees_an_object_inside_the_palm(generator):
    kin = generator.kin
    q = np.clip(np.zeros(16), HAND_Q_LOWER, HAND_Q_UPPER)
    assert kin.deepest_penetration(q, np.array([0.0, 0.0, -0.05]), np.array([1.0, 0, 0, 0])) > 0.02
    assert kin.deepest_penetration(q, np.array([0.2, 0.0, 0.0]), np.array([1.0, 0, 0, 0])) == 0.0


def test_ik_reaches_a_reachable_target(generator):
    kin = generator.kin
    rng = np.random.default_rng(0)
    q_true = rng.uniform(HAND_Q_LOWER, HAND_Q_UPPER)
    targets = kin.tip_positions(q_true)
    mask = np.ones(4, dtype=bool)
    seed = q_true + rng.normal(0, 0.15, size=16)
    q, residual = kin.solve_ik(seed, targets, mask, iters=100, tol_m=1e-5)
    assert residual.max() < 1e-4
    assert np.all(q >= HAND_Q_LOWER) and np.all(q <= HAND_Q_UPPER)


def test_rrt_adds_valid_neighbours(generator, cache):
    seeds = [cache.grasp(i) for i in range(len(cache)) if cache.source[i] == SOURCE_HEURISTIC]
    before = [(g.hand_q, g.object_pos, g.object_quat) for g in seeds]
    grown = generator.rrt_expand(seeds, 6)
    assert len(grown) == len(seeds) + 6
    q = np.array([b[0] for b in before])
    pos = np.array([b[1] for b in before])
    quat = np.array([b[2] for b in before])
    for g in grown[len(seeds):]:
        assert g.source == SOURCE_RRT
        check_grasp_valid(generator, g)
        # A neighbour: within one RRT step (plus the IK/projection fix-up) of some earlier grasp.
        nearest = grasp_distance(q, pos, quat, g.hand_q, g.object_pos, g.object_quat, generator.cfg).min()
        assert nearest < 3 * generator.cfg.rrt_step
        q, pos, quat = np.vstack([q, g.hand_q]), np.vstack([pos, g.object_pos]), np.vstack([quat, g.object_quat])


def test_same_seed_same_grasps():
    a = GraspGenerator("ball", CFG, seed=5).generate(4)
    b = GraspGenerator("ball", CFG, seed=5).generate(4)
    np.testing.assert_array_equal(a.hand_q, b.hand_q)
    np.testing.assert_array_equal(a.object_quat, b.object_quat)
