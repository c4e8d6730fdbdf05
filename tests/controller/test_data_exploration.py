"""Exploration keeps only held steps (replayed from saved states), labels are keypoint differences in the hand frame."""

import mujoco
import numpy as np
import pytest

from controller.data.exploration import STATE_SPEC, ExplorationConfig, Explorer
from controller.data.held import HeldTestConfig, Verdict, check_held, grasp_ok
from controller.data.seeds import build_fallback_seeds
from controller.world import HAND_Q_LOWER, PROPRIO_STEP_DIM


@pytest.fixture(scope="module")
def grown():
    ex = Explorer("cube_large", ExplorationConfig())
    ex.set_seeds(build_fallback_seeds(ex.world, 3, np.random.default_rng(0)))
    tree = ex.start_tree(seed=1, orientation="side", capacity=200)
    assert tree is not None
    ex.grow(tree, max_nodes=120)
    return ex, tree


def test_tree_grows_with_strict_rejections(grown):
    ex, tree = grown
    assert tree.n == 120
    assert tree.stats["attempts"] > tree.stats["kept"]  # the test does reject some steps
    assert tree.stats["kept"] == tree.n - 1


def test_kept_transitions_replay_to_the_saved_state_and_are_held(grown):
    ex, tree = grown
    cfg = ex.cfg.held
    for child in np.linspace(1, tree.n - 1, 6).astype(int):
        replayed = ex.replay(tree, child)
        np.testing.assert_allclose(replayed, tree.state[child], rtol=0, atol=1e-9)
        mujoco.mj_setState(ex.model, ex.data, replayed, STATE_SPEC)
        bits, touching = ex.probe.contact_bits()
        assert touching and grasp_ok(bits, cfg)
        pos, _ = ex.probe.object_in_hand()
        assert np.linalg.norm(pos - tree.obj_pos[tree.parent[child]]) <= cfg.max_step_translation_m


def test_open_hand_is_rejected_during_the_step(grown, monkeypatch):
    ex, tree = grown
    monkeypatch.setattr(ex, "sample_action", lambda t, node: HAND_Q_LOWER.copy())  # fling the fingers open
    n_before = tree.n
    child, verdict = ex.expand(tree, 0)  # no fingertip holds the cube
    assert child == -1 and verdict != Verdict.HELD
    assert tree.n == n_before


def test_check_held_flags_drift():
    cfg = HeldTestConfig()

    class FakeProbe:
        def object_in_hand(self):
            return np.array([0.05, 0.0, -0.04]), np.array([1.0, 0, 0, 0])

        def contact_bits(self):
            return 1 | 2 | 4, True  # palm and two fingertips

        def palm_distance(self, pos):
            return 0.06

    q = np.array([1.0, 0, 0, 0])
    verdict, *_ = check_held(FakeProbe(), cfg, np.array([0.05, 0.0, -0.055]), q, np.array([0.05, 0, -0.04]), q, 0.02, False)
    assert verdict == Verdict.DRIFT  # 1.5 cm from where the step began
    verdict, *_ = check_held(FakeProbe(), cfg, np.array([0.05, 0.0, -0.041]), q, np.array([0.05, 0, -0.04]), q, 0.02, True)
    assert verdict == Verdict.HELD


def test_samples_are_keypoint_differences_in_the_hand_frame(grown):
    ex, tree = grown
    rows = ex.samples(tree, tree_id=7, object_id=0)
    n = len(rows["mode"])
    assert n > 50
    assert rows["state"].shape == (n, 288) and rows["keypoint_offsets"].shape == (n, 2, 8, 3)
    assert rows["hand_q_target"].shape == (n, 2, 16)
    for k in range(0, n, 17):
        c = int(rows["node_id"][k])
        p = int(tree.parent[c])
        g = int(tree.parent[p])
        # Keypoints straight from the simulated sites of the saved states, in the hand base frame.
        kp = {}
        for node in (g, p, c):
            mujoco.mj_setState(ex.model, ex.data, tree.state[node], STATE_SPEC)
            mujoco.mj_forward(ex.model, ex.data)
            kp[node] = ex.world.keypoints()
        np.testing.assert_allclose(rows["keypoint_offsets"][k, 0], kp[p] - kp[g], atol=1e-6)
        np.testing.assert_allclose(rows["keypoint_offsets"][k, 1], kp[c] - kp[g], atol=1e-6)
        np.testing.assert_allclose(rows["hand_q_target"][k], np.stack([tree.target[p], tree.target[c]]), atol=1e-6)
        np.testing.assert_array_equal(rows["state"][k], tree.hist[g])
        # The newest history step of the child carries the target that produced it.
        newest = tree.hist[c, -PROPRIO_STEP_DIM:]
        np.testing.assert_allclose(newest[40:56], tree.target[c], atol=1e-6)
    assert set(np.unique(rows["tree_id"])) == {7}


def test_drop_flag_covers_rows_touching_flagged_nodes(grown):
    ex, tree = grown
    saved = tree.drop_flag.copy()
    try:
        tree.drop_flag[:] = False
        tree.drop_flag[5] = True
        rows = ex.samples(tree, 0, 0)
        flagged = set(rows["node_id"][rows["drop_flag"] == 1].tolist())
        expected = {c for c in rows["node_id"].tolist()
                    if 5 in (c, tree.parent[c], tree.parent[tree.parent[c]])}
        assert flagged == expected and flagged
    finally:
        tree.drop_flag[:] = saved


def test_hold_check_reports_a_fraction(grown):
    ex, tree = grown
    out = ex.hold_check(tree, np.arange(1, tree.n, 30), seconds=0.5)
    assert 0.0 <= out["still_held_strict"] <= out["still_in_hand"] <= 1.0
