"""The datagen speed-ups keep the data's meaning: the lean held test decides exactly as the straightforward one, and
the sparse constraint Jacobian gives the same physics (to round-off) and the same kept/rejected decisions."""

import mujoco
import numpy as np
import pytest

from controller.data.exploration import STATE_SPEC, ExplorationConfig, Explorer
from controller.data.held import PALM_BIT, HeldTestConfig, Verdict, check_held
from controller.data.seeds import build_fallback_seeds
from controller.world.allegro import PALM_CENTER_M

_TIP_BITS = np.array([2 << i for i in range(4)])


# ---- the held test as first written (numpy throughout), the reference for the lean version ----------------------
def _ref_object_in_hand(probe):
    qp = probe.data.qpos
    hp, hq = qp[probe.wrist_qadr : probe.wrist_qadr + 3], qp[probe.wrist_qadr + 3 : probe.wrist_qadr + 7]
    op, oq = qp[probe.obj_qadr : probe.obj_qadr + 3], qp[probe.obj_qadr + 3 : probe.obj_qadr + 7]
    mat, conj, out = np.empty(9), np.empty(4), np.empty(4)
    mujoco.mju_quat2Mat(mat, hq)
    pos = mat.reshape(3, 3).T @ (op - hp) / float(np.dot(hq, hq))
    mujoco.mju_negQuat(conj, hq)
    mujoco.mju_mulQuat(out, conj, oq)
    return pos, out / np.linalg.norm(out)


def _ref_contact_bits(probe):
    d = probe.data
    if d.ncon == 0:
        return 0, False
    g1, g2 = d.contact.geom[:, 0], d.contact.geom[:, 1]
    o1, o2 = probe.is_obj[g1], probe.is_obj[g2]
    other = np.where(o1, g2, g1)[o1 ^ o2]
    if other.size == 0:
        return 0, False
    return int(np.bitwise_or.reduce(probe.role[other])), bool(probe.is_hand[other].any())


def _ref_grasp_ok(bits, cfg):
    n_tips = int(np.count_nonzero(bits & _TIP_BITS))
    return n_tips >= cfg.min_fingertips or (cfg.allow_fingertip_and_palm and n_tips >= 1 and bool(bits & PALM_BIT))


def _ref_angle(q0, q1):
    return 2.0 * float(np.arccos(min(1.0, abs(float(np.dot(q0, q1))))))


def _ref_check_held(probe, cfg, start_pos, start_quat, prev_pos, prev_quat, dt_s, final):
    pos, quat = _ref_object_in_hand(probe)
    bits, touching = _ref_contact_bits(probe)
    if not touching or float(np.linalg.norm(pos - np.asarray(PALM_CENTER_M))) > cfg.max_palm_distance_m:
        return Verdict.DROPPED, pos, quat, bits
    moved = float(np.linalg.norm(pos - start_pos))
    if moved > cfg.max_step_translation_m or _ref_angle(quat, start_quat) > cfg.max_step_rotation_rad:
        return (Verdict.DROPPED if moved > cfg.drop_translation_m else Verdict.DRIFT), pos, quat, bits
    if not _ref_grasp_ok(bits, cfg):
        return Verdict.CONTACTS, pos, quat, bits
    speed = float(np.linalg.norm(pos - prev_pos)) / dt_s
    spin = _ref_angle(quat, prev_quat) / dt_s
    if speed > (cfg.max_final_speed_mps if final else cfg.max_speed_mps) or spin > (
            cfg.max_final_angular_speed_rps if final else cfg.max_angular_speed_rps):
        return Verdict.SPEED, pos, quat, bits
    return Verdict.HELD, pos, quat, bits


@pytest.fixture(scope="module")
def explorers():
    dense = Explorer("cube_large", ExplorationConfig(sparse_jacobian=False))
    seeds = build_fallback_seeds(dense.world, 3, np.random.default_rng(0))
    dense.set_seeds(seeds)
    sparse = Explorer("cube_large", ExplorationConfig())
    sparse.set_seeds(seeds)
    assert sparse.model.opt.jacobian == mujoco.mjtJacobian.mjJAC_SPARSE
    assert dense.model.opt.jacobian == mujoco.mjtJacobian.mjJAC_AUTO
    return dense, sparse


def test_lean_held_check_decides_exactly_as_the_reference(explorers):
    _, ex = explorers
    tree = ex.start_tree(seed=3, orientation="side", capacity=100)
    assert tree is not None
    ex.grow(tree, max_nodes=40)
    m, d, p = ex.model, ex.data, ex.probe
    rng = np.random.default_rng(5)
    # Loose thresholds too, so that every branch (incl. SPEED and HELD) is reached with real states.
    cfgs = [ex.cfg.held, HeldTestConfig(max_speed_mps=0.02, max_final_speed_mps=0.01), HeldTestConfig(min_fingertips=3)]
    seen = set()
    for node in range(tree.n):
        mujoco.mj_setState(m, d, tree.state[node], STATE_SPEC)
        d.ctrl[p.hand_act] = tree.target[node] + rng.uniform(-0.6, 0.6, size=16)  # large moves: rejections too
        prev_pos, prev_quat = tree.obj_pos[node], tree.obj_quat[node]
        for k in range(5):
            mujoco.mj_step(m, d, nstep=10)
            assert p.contact_bits() == _ref_contact_bits(p)
            for cfg in cfgs:
                args = (cfg, tree.obj_pos[node], tree.obj_quat[node], prev_pos, prev_quat, 0.02, k == 4)
                got, ref = check_held(p, *args), _ref_check_held(p, *args)
                assert got[0] == ref[0] and got[3] == ref[3]
                np.testing.assert_array_equal(got[1], ref[1])
                np.testing.assert_array_equal(got[2], ref[2])
                seen.add(got[0])
            prev_pos, prev_quat = got[1], got[2]
    assert {Verdict.HELD, Verdict.CONTACTS, Verdict.SPEED} <= seen


def test_sparse_jacobian_gives_the_same_steps_and_decisions(explorers):
    dense, sparse = explorers
    trees = [ex.start_tree(seed=11, orientation="up", capacity=200) for ex in (dense, sparse)]
    assert trees[0] is not None and trees[1] is not None
    np.testing.assert_allclose(trees[1].state[0], trees[0].state[0], rtol=0, atol=1e-9)
    # The same candidate expansions (same random draws) from the same saved states: the same verdicts, the same
    # resulting states to round-off.
    verdicts = {0: [], 1: []}
    for k in range(30):
        node = k % trees[0].n
        for i, ex in enumerate((dense, sparse)):
            ex.rng = np.random.default_rng(100 + k)
            child, verdict = ex.expand(trees[i], node)
            verdicts[i].append((child, verdict))
        assert verdicts[0][-1] == verdicts[1][-1]
        if verdicts[0][-1][0] >= 0:
            c = verdicts[0][-1][0]
            np.testing.assert_allclose(trees[1].state[c], trees[0].state[c], rtol=0, atol=1e-9)
    kept = sum(c >= 0 for c, _ in verdicts[0])
    assert 0 < kept < 30 or kept == 30  # some kept; rejections are allowed but need not occur
    # A whole tree grown with either Jacobian keeps the same nodes (chains are short enough not to diverge).
    for i, ex in enumerate((dense, sparse)):
        ex.grow(trees[i], max_nodes=60)
    assert trees[0].stats == trees[1].stats
    np.testing.assert_allclose(trees[1].state[: trees[1].n], trees[0].state[: trees[0].n], rtol=0, atol=1e-6)


def test_sparse_explorer_replays_kept_steps(explorers):
    _, ex = explorers
    tree = ex.start_tree(seed=4, orientation="down", capacity=60)
    assert tree is not None
    ex.grow(tree, max_nodes=20)
    for child in range(1, tree.n, 4):
        np.testing.assert_allclose(ex.replay(tree, child), tree.state[child], rtol=0, atol=1e-9)
