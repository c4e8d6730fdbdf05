"""Our numpy chains and the MuJoCo backend against MuJoCo's own FK/Jacobians and against pytorch-kinematics."""

import mujoco
import numpy as np
import pytest

from controller.world import HAND_JOINT_NAMES, HAND_Q_LOWER, HAND_Q_UPPER, KEYPOINT_SITE_NAMES, allegro_hand_mjcf
from retarget.kinematics import ChainKinematics, MujocoKinematics

BASE = "allegro/hand_base"


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_string(allegro_hand_mjcf())


def _random_q(n, seed=0):
    return np.random.default_rng(seed).uniform(HAND_Q_LOWER, HAND_Q_UPPER, size=(n, 16))


def test_chains_found_from_the_model(model):
    kin = ChainKinematics(model, BASE, HAND_JOINT_NAMES, KEYPOINT_SITE_NAMES)
    assert kin.n_chains == 4 and kin.depth == 4
    assert kin.info.site_depth == (2, 2, 2, 2, 3, 3, 3, 3)
    np.testing.assert_allclose(kin.q_lower, HAND_Q_LOWER)
    np.testing.assert_allclose(kin.q_upper, HAND_Q_UPPER)


@pytest.mark.parametrize("backend", [ChainKinematics, MujocoKinematics])
def test_fk_and_jacobian_match_mujoco(model, backend):
    kin = backend(model, BASE, HAND_JOINT_NAMES, KEYPOINT_SITE_NAMES)
    data = mujoco.MjData(model)
    sites = [model.site(n).id for n in KEYPOINT_SITE_NAMES]
    for q in _random_q(50):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        X, J = kin.forward_jacobian(q)
        np.testing.assert_allclose(X, data.site_xpos[sites], atol=1e-9)
        np.testing.assert_allclose(kin.forward(q), X, atol=1e-12)
        for i, s in enumerate(sites):
            jp = np.zeros((3, model.nv))
            mujoco.mj_jacSite(model, data, jp, None, s)
            np.testing.assert_allclose(J[i], jp, atol=1e-9)


def test_numpy_site_rotations_match_mujoco(model):
    kin = ChainKinematics(model, BASE, HAND_JOINT_NAMES, KEYPOINT_SITE_NAMES)
    data = mujoco.MjData(model)
    sites = [model.site(n).id for n in KEYPOINT_SITE_NAMES]
    for q in _random_q(10, seed=1):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(kin.site_rotations(q).reshape(-1, 9), data.site_xmat[sites], atol=1e-9)


def test_fk_matches_pytorch_kinematics(model):
    torch = pytest.importorskip("torch")
    from retarget.pk_chain import build_pk_chain

    chain = build_pk_chain(allegro_hand_mjcf()).to(dtype=torch.float64)
    order = [HAND_JOINT_NAMES.index(j) for j in chain.get_joint_parameter_names()]
    kin = ChainKinematics(model, BASE, HAND_JOINT_NAMES, KEYPOINT_SITE_NAMES)
    for q in _random_q(5, seed=2):
        fk = chain.forward_kinematics(torch.tensor(q[order]))
        pk_x = np.stack([fk[n].get_matrix()[0, :3, 3].numpy() for n in KEYPOINT_SITE_NAMES])
        np.testing.assert_allclose(kin.forward(q), pk_x, atol=1e-6)


def test_unknown_names_raise(model):
    with pytest.raises(ValueError, match="no site"):
        ChainKinematics(model, BASE, HAND_JOINT_NAMES, ["allegro/nope"])
    with pytest.raises(ValueError, match="move none"):
        ChainKinematics(model, BASE, HAND_JOINT_NAMES, ["allegro/index_tip"])
