"""The physics hold check: generated grasps in the World, and the known power grasp of cube_large palm up."""

import numpy as np
import pytest

from controller.grasps import (
    Grasp,
    GraspCache,
    GraspGenConfig,
    HoldCheckConfig,
    check_hold,
    filter_by_hold,
    generate_grasps,
)
from controller.world import World, WorldConfig

# The same power grasp as tests/controller/test_world_grasp.py: fingers curled over the cube lying on the upturned palm.
POWER_GRASP_Q = np.array([0.0, 1.4, 0.8, 0.6] * 3 + [1.396, 0.6, 1.0, 1.0])


@pytest.fixture(scope="module")
def cache():
    return generate_grasps("cube_large", 8, GraspGenConfig(reach_cloud_size=2000, surface_pool_size=512), seed=2)


def test_hold_check_runs_and_returns_a_fraction(cache):
    result = check_hold(cache, 4, seed=0)
    assert result["n"] == 4 and len(result["held"]) == 4 and len(set(result["indices"])) == 4
    assert 0.0 <= result["fraction"] <= 1.0
    assert result["n_held"] == sum(result["held"])
    assert all(d >= 0 for d in result["drift_m"])


def test_filter_by_hold_keeps_only_holding_grasps(cache):
    kept = filter_by_hold(cache.subset(np.arange(4)), seed=1)
    assert len(kept) <= 4
    assert kept.meta["hold_check"]["n_held"] == len(kept)


def settled_power_grasp() -> Grasp:
    """Close the hand over the cube on the palm (as the world test does) and record where everything settles."""
    world = World(WorldConfig(with_arm=False, object_name="cube_large"))
    world.step(0.3)
    world.set_hand_target(POWER_GRASP_Q)
    world.step(1.0)
    pos, quat = world.object_pose_in_hand()
    nan = np.full((4, 3), np.nan)
    return Grasp(world.hand_q, pos, quat, nan, nan.copy(), np.zeros(4, dtype=bool), 0.0)


def test_known_power_grasp_holds_palm_up():
    cache = GraspCache.from_grasps("cube_large", [settled_power_grasp()])
    # No fingertip assignment: every finger squeezes along its closing direction instead.
    cfg = HoldCheckConfig(wrist_orientation="palm_up", joint_squeeze_rad=0.3)
    result = check_hold(cache, 1, seed=0, cfg=cfg)
    assert result["fraction"] == 1.0, result
    assert result["drift_m"][0] < 0.01
