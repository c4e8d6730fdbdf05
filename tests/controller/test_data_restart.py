"""A tree whose nodes all died restarts from another seed with the same model; failed nodes take smaller steps."""

import numpy as np
import pytest

from controller.data.exploration import ExplorationConfig, Explorer
from controller.data.seeds import build_fallback_seeds
from controller.world import RandomizationConfig, World, WorldConfig


def _model_params(model) -> dict[str, np.ndarray]:
    return {k: getattr(model, k).copy() for k in ("geom_friction", "body_mass", "actuator_gainprm", "dof_damping")}


def test_reset_without_randomize_keeps_the_episode_model():
    w = World(WorldConfig(with_arm=False, randomization=RandomizationConfig(enabled=True)))
    w.reset(seed=3)
    episode, before = w.episode, _model_params(w.model)
    w.data.qpos[:] += 0.01
    w.reset(seed=4, randomize=False)
    assert w.episode is episode
    for k, v in _model_params(w.model).items():
        np.testing.assert_array_equal(v, before[k], err_msg=k)
    w.reset(seed=4)  # the default draws a new episode
    assert not np.array_equal(w.model.geom_friction, before["geom_friction"])


@pytest.fixture(scope="module")
def explorer():
    ex = Explorer("cube_large", ExplorationConfig(p_grasp_bias=0.0))
    ex.set_seeds(build_fallback_seeds(ex.world, 3, np.random.default_rng(0)))
    return ex


def test_a_dead_tree_restarts_from_a_new_root_with_the_same_model(explorer):
    ex = explorer
    tree = ex.start_tree(seed=2, orientation="up", capacity=100)
    assert tree is not None
    ex.grow(tree, max_nodes=10)
    params = _model_params(ex.model)
    tree.alive[: tree.n] = False  # every node retired
    first_n = tree.n
    ex.grow(tree, max_nodes=30)
    assert tree.stats["roots"] == 2
    assert tree.n == 30
    roots = np.flatnonzero(tree.parent[: tree.n] == -1)
    assert list(roots) == [0, first_n]
    for k, v in _model_params(ex.model).items():
        np.testing.assert_array_equal(v, params[k], err_msg=k)
    # The new root's subtree replays like any other (same model as the one that grew it).
    for child in range(first_n + 1, tree.n, 6):
        np.testing.assert_allclose(ex.replay(tree, child), tree.state[child], rtol=0, atol=1e-9)
    # Rows never span the two roots: every row's grandparent lies in the same subtree as the row's node, and the
    # second subtree gives rows (its nodes chain back to the new root, not into the first tree).
    rows = ex.samples(tree, tree_id=0, object_id=0)
    c = rows["node_id"].astype(int)
    g = tree.parent[tree.parent[c]]
    assert np.all((c >= first_n) == (g >= first_n))
    assert np.count_nonzero(c > first_n) >= 30 - first_n - 2


def test_restarts_are_bounded(explorer):
    ex = explorer
    ex.cfg.max_roots = 1
    try:
        tree = ex.start_tree(seed=5, orientation="up", capacity=50)
        tree.alive[: tree.n] = False
        ex.grow(tree, max_nodes=20)
        assert tree.stats["roots"] == 1 and tree.n == 1
    finally:
        ex.cfg.max_roots = ExplorationConfig().max_roots


def test_failed_nodes_take_smaller_actions(explorer):
    ex = explorer
    tree = ex.start_tree(seed=7, orientation="up", capacity=10)
    base = tree.target[0]
    scale = ex.cfg.action_scale_rad
    for failures, bound in [(0, scale), (1, scale / 2), (3, scale / 8)]:
        tree.failures[0] = failures
        steps = np.array([ex.sample_action(tree, 0) - base for _ in range(200)])
        assert np.abs(steps).max() <= bound + 1e-12
        assert np.abs(steps).max() > 0.8 * bound  # the whole (shrunk) range is used, bar the joint limits
