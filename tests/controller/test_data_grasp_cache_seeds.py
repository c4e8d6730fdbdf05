"""Exploration seeds load from a `dexgen grasps` cache (the grasps package's own format)."""
import numpy as np

from controller.data.seeds import load_grasp_cache
from controller.grasps import generate_grasps


def test_seeds_from_grasp_cache(tmp_path):
    cache = generate_grasps("cube_large", 5, seed=1)
    seeds = load_grasp_cache(cache.save(tmp_path / "cube_large.npz"))
    assert len(seeds) == len(cache)
    for i, seed in enumerate(seeds):
        g = cache.grasp(i)
        assert np.allclose(seed.hand_q, g.hand_q)
        assert np.allclose(seed.object_pos_in_hand, g.object_pos)
        assert np.isclose(np.linalg.norm(seed.object_quat_in_hand), 1.0)
