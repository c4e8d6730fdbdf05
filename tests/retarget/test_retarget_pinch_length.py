"""Open pinches matched by length (pinch.open_length_only): the residual, its exact gradient, the weight hand-over
between a pinch vector and its length twin, and what it buys: fingers that stay on their targets while the
low-mounted thumb cannot reach the human thumb's place."""

import dataclasses

import numpy as np
import pytest

from retarget import RetargetConfig, Retargeter
from retarget.config import VectorSpec
from retarget.solver import residuals, solve, vector_loss, vector_loss_grad
from teleop_app.glove.synthetic import GloveScript, SyntheticGloveConfig, SyntheticSource


@pytest.fixture(scope="module")
def config():
    return RetargetConfig.load("allegro_right")


def _frame(gesture: str) -> np.ndarray:
    src = SyntheticSource(GloveScript(((gesture, 2.0),), blend_s=0.1), SyntheticGloveConfig(seed=0))
    return [f.keypoints.astype(np.float64) for _, f in src.frames(1.0)][-1]


def test_a_length_row_compares_lengths_only():
    y = np.array([[0.03, 0.0, 0.04], [0.0, 0.02, 0.0]])  # lengths 0.05 and 0.02
    t = np.array([[0.0, 0.06, 0.0], [0.0, 0.0, 0.03]])  # lengths 0.06 and 0.03, other directions
    r = residuals(y, t, np.array([True, False]))
    np.testing.assert_allclose(np.linalg.norm(r[0]), 0.01)  # |0.05 − 0.06|, whatever the direction
    np.testing.assert_allclose(r[0] / np.linalg.norm(r[0]), -y[0] / 0.05)  # too short: grow along y
    np.testing.assert_allclose(r[1], y[1] - t[1])  # a vector row as before
    np.testing.assert_allclose(residuals(y, t), y - t)


def test_the_bundled_config_gives_every_pinch_a_length_twin(config):
    rt = Retargeter(config)
    terms = rt.terms
    assert config.pinch.open_length_only
    pinches = [v.name for v in config.vectors if v.pinch]
    assert terms.names[len(config.vectors):] == tuple(f"{n}/length" for n in pinches)
    np.testing.assert_array_equal(terms.A[terms.twin_rows], terms.A[terms.pinch_rows])
    assert terms.length_rows.sum() == len(pinches) and terms.length_rows[terms.twin_rows].all()


def test_open_weight_goes_to_the_twin_and_a_pinch_weight_to_the_vector(config):
    rt = Retargeter(config)
    terms, p = rt.terms, config.pinch
    base = np.array([v.weight for v in config.vectors if v.pinch])
    kp = _frame("open")
    _, w = rt.targets(kp)
    np.testing.assert_allclose(w[terms.twin_rows], base)
    np.testing.assert_allclose(w[terms.pinch_rows], 0.0)
    # Move the thumb tip onto the index tip, then halfway through the switch band: the weights blend linearly.
    for d, u in ((0.001, 1.0), ((p.near_m + p.far_m) / 2, 0.5)):
        k = kp.copy()
        k[4] = k[8] + np.array([d, 0.0, 0.0])
        t, w = rt.targets(k)
        i, twin = terms.pinch_rows[0], terms.twin_rows[0]
        assert w[i] == pytest.approx(u * p.near_weight) and w[twin] == pytest.approx((1 - u) * base[0])
        assert np.linalg.norm(t[twin]) == pytest.approx(config.scale * d)  # the twin wants the scaled distance


def test_gradient_with_length_rows_is_exact(config):
    rt = Retargeter(config)
    rng = np.random.default_rng(3)
    t, w = rt.targets(_frame("open"))
    q = rng.uniform(rt.q_lower, rt.q_upper)
    q_prev = np.clip(q + rng.normal(0, 0.05, 16), rt.q_lower, rt.q_upper)
    args = (rt.kinematics, rt.terms.A, t, w)
    _, g = vector_loss_grad(*args, q, q_prev, config.solver, rt.terms.length_rows)
    eps = 1e-6
    fd = np.array([(vector_loss(*args, q + e, q_prev, config.solver, rt.terms.length_rows)
                    - vector_loss(*args, q - e, q_prev, config.solver, rt.terms.length_rows)) / (2 * eps)
                   for e in np.eye(16) * eps])
    np.testing.assert_allclose(g, fd, atol=1e-9)


def test_pinch_vectors_with_a_wrist_end_cannot_be_length_rows(config):
    wrist_pinch = VectorSpec("wrist_pinch", "wrist", "allegro/index_tip", (0,), (8,), 0.5, pinch=True)
    cfg = config.replace(vectors=(*config.vectors, wrist_pinch))
    with pytest.raises(ValueError, match="length"):
        Retargeter(cfg)
    Retargeter(cfg.replace(pinch={"open_length_only": False}))  # a vector pinch may end at the wrist


def test_matching_open_pinches_by_length_keeps_the_fingers_on_their_targets(config):
    """A held cube grasp (thumb ~6 cm from the finger tips, an open pinch): the robot thumb cannot reach the scaled
    human thumb tip; matched as vectors, the thumb → finger pinches pull the fingers after it, matched by length
    less so (on a real hand much less: tests/teleop_app/test_real_hand_recording.py)."""
    kp = _frame("cube_grasp")
    assert np.linalg.norm(kp[[8, 12, 16]] - kp[4], axis=1).min() > config.pinch.far_m
    raw = config.replace(lowpass_alpha=1.0)
    by_length, by_vector = Retargeter(raw), Retargeter(raw.replace(pinch={"open_length_only": False}))
    for _ in range(20):
        a, b = by_length.retarget(kp), by_vector.retarget(kp)
    assert a.tip_error_m[3] > 0.02 and b.tip_error_m[3] > 0.02  # the thumb is out of reach either way
    # Measured 2.5 / 5.4 / 2.2 mm by length, 3.3 / 5.6 / 3.6 mm as vectors.
    assert np.all(a.tip_error_m[:3] < b.tip_error_m[:3]), (a.tip_error_m, b.tip_error_m)
    assert a.tip_error_m[:3].mean() < 0.85 * b.tip_error_m[:3].mean()


def test_the_vector_form_is_unchanged_without_the_option(config):
    cfg = config.replace(pinch={"open_length_only": False})
    rt = Retargeter(cfg)
    assert len(rt.terms.names) == len(cfg.vectors) and not rt.terms.length_rows.any()
    pinch = dataclasses.replace(cfg.pinch)
    t, w = rt.targets(_frame("open"))
    np.testing.assert_allclose(w[rt.terms.pinch_rows], [v.weight for v in cfg.vectors if v.pinch])
    assert pinch == cfg.pinch


def test_the_solver_stops_at_a_stationary_point_of_the_length_objective(config):
    """solve() handles length rows its own (cheaper) way; its answer must be a minimum of vector_loss as written."""
    cfg = config.replace(solver={"max_iterations": 200, "rtol": 0.0, "tol_rad": 1e-10})
    rt = Retargeter(cfg)
    kp = _frame("power_grasp")
    t, w = rt.targets(kp)
    q_prev = rt.q_default
    q, _ = solve(rt.kinematics, rt.terms.A, t, w, q_prev, q_prev, cfg.solver, rt.q_lower, rt.q_upper,
                 rt.terms.length_rows)
    loss, g = vector_loss_grad(rt.kinematics, rt.terms.A, t, w, q, q_prev, cfg.solver, rt.terms.length_rows)
    free = (q > rt.q_lower + 1e-6) & (q < rt.q_upper - 1e-6)
    assert np.abs(g[free]).max() < 1e-8, g
    for e in np.eye(16)[free] * 1e-4:  # nothing nearby is lower
        assert vector_loss(rt.kinematics, rt.terms.A, t, w, q + e, q_prev, cfg.solver, rt.terms.length_rows) >= loss
