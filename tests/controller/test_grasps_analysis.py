"""GraspAnalysis: the NNLS solver and the paper's net force optimization."""

import numpy as np

from controller.grasps import grasp_analysis, net_force_residual, nnls


def test_nnls_matches_brute_force_over_active_sets():
    rng = np.random.default_rng(0)
    for _ in range(300):
        a = rng.normal(size=(int(rng.integers(2, 7)), int(rng.integers(1, 4))))
        b = rng.normal(size=a.shape[0])
        x, res = nnls(a, b)
        assert np.all(x >= 0)
        best = np.linalg.norm(b)
        for subset in range(1, 2 ** a.shape[1]):
            cols = [j for j in range(a.shape[1]) if subset >> j & 1]
            sol = np.linalg.lstsq(a[:, cols], b, rcond=None)[0]
            if np.all(sol >= 0):
                best = min(best, np.linalg.norm(a[:, cols] @ sol - b))
        assert res <= best + 1e-9


def test_antipodal_pair_is_accepted():
    normals = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    residual, f = net_force_residual(normals)
    assert residual < 1e-12 and np.allclose(f, [1, 1])
    assert grasp_analysis(normals, threshold=0.02)
    slightly_off = np.array([[1.0, 0, 0], [-np.cos(0.1), np.sin(0.1), 0]])
    assert grasp_analysis(slightly_off, threshold=0.02)


def test_same_face_is_rejected():
    normals = np.array([[0, 0, 1.0], [0, 0, 1.0]])
    assert net_force_residual(normals)[0] == 1.0
    assert not grasp_analysis(normals, threshold=0.02)
    assert not grasp_analysis(np.array([[0, 0, 1.0], [1.0, 0, 0]]), threshold=0.02)  # adjacent faces: 0.5
    assert not grasp_analysis(np.array([[1.0, 0, 0]]), threshold=0.02)


def test_three_fingers_at_120_degrees_balance():
    ang = np.deg2rad([0, 120, 240])
    normals = np.stack([np.cos(ang), np.sin(ang), np.zeros(3)], axis=1)
    assert net_force_residual(normals)[0] < 1e-12
    assert not grasp_analysis(normals[:2], threshold=0.02)  # two of them do not


def test_torque_term_rejects_offset_antipodal_pair():
    normals = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    offset = np.array([[0.035, 0.02, 0], [-0.035, -0.02, 0]])  # opposite faces but a couple about z
    assert grasp_analysis(normals, 0.02, offset)  # the paper's net force alone accepts it
    assert not grasp_analysis(normals, 0.02, offset, torque_weight=1.0, length_scale_m=0.06)
