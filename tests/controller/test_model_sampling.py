"""Guided sampling on a toy conditional mixture with known modes: coverage, monotone guidance, magnetic behaviour."""

import copy
import dataclasses

import numpy as np
import pytest
import torch

from controller.model.toy import train_toy_policy
from controller.world import HAND_Q_LOWER, HAND_Q_UPPER

B = 200


@pytest.fixture(scope="module")
def toy_setup():
    torch.set_num_threads(1)
    policy, toy, result = train_toy_policy()
    rng = np.random.default_rng(123)
    state = toy.sample(1, rng)["state"]
    state[0, 0] = 0.5
    states = np.repeat(state, B, 0)
    centres = toy.centres(state)[0]                      # (M, T, K, 3)
    noise = rng.standard_normal((B, policy.config.offset_dim)).astype(np.float32)
    return policy, toy, states, centres, noise


def _nearest(dx: np.ndarray, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.linalg.norm(dx.reshape(len(dx), 1, -1) - centres.reshape(1, len(centres), -1), axis=-1)
    return d.argmin(1), d.min(1)


def _separation(centres: np.ndarray) -> float:
    flat = centres.reshape(len(centres), -1)
    return min(np.linalg.norm(a - b) for i, a in enumerate(flat) for b in flat[i + 1:])


def test_prior_samples_cover_all_modes(toy_setup):
    policy, toy, states, centres, noise = toy_setup
    _, dx = policy.sample(states, "default", noise=noise)
    which, dist = _nearest(dx, centres)
    counts = np.bincount(which, minlength=toy.num_modes)
    assert counts.min() >= 0.15 * B, counts
    assert np.median(dist) < 0.25 * _separation(centres)


def test_prior_follows_the_state(toy_setup):
    policy, toy, states, centres, noise = toy_setup
    moved = states.copy()
    moved[:, 0] = -1.5
    _, dx = policy.sample(moved, "default", noise=noise)
    _, dist = _nearest(dx, toy.centres(moved[:1])[0])
    _, dist_old = _nearest(dx, centres)
    assert np.median(dist) < 0.5 * np.median(dist_old)


def test_mode_conditioning_selects_its_mode(toy_setup):
    policy, toy, states, centres, noise = toy_setup
    _, dx = policy.sample(states, "precision_rotation", noise=noise)
    which, _ = _nearest(dx, centres)
    assert np.mean(which == 0) > 0.6  # the toy's precision_rotation rows only use centre 0 (default: 1/3)


def test_guidance_moves_toward_command_monotonically(toy_setup):
    policy, toy, states, centres, noise = toy_setup
    command = np.repeat(centres[1][None], B, 0)
    mean_dist = []
    for alpha in (0.0, 0.05, 0.1, 0.2, 0.5, 2.0):
        _, dx = policy.sample(states, "default", command, guidance_strength=alpha, noise=noise)
        mean_dist.append(np.linalg.norm((dx - command).reshape(B, -1), axis=1).mean())
    assert all(b <= a + 1e-4 for a, b in zip(mean_dist, mean_dist[1:])), mean_dist
    assert mean_dist[-1] < 0.1 * mean_dist[0]


def test_constant_schedule_ends_nearer_the_command_than_the_variance_one(toy_setup):
    """The "constant" guidance schedule keeps pulling in the last DDIM steps, where α Σ_t has faded: at the same α
    its samples end nearer a command between the modes (less of the prior's say)."""
    policy, toy, states, centres, noise = toy_setup
    command = np.repeat(((centres[0] + centres[1]) / 2)[None], B, 0)
    dist = {}
    try:
        for schedule in ("variance", "constant"):
            policy.guidance_schedule = schedule
            _, dx = policy.sample(states, "default", command, guidance_strength=0.2, noise=noise)
            dist[schedule] = np.linalg.norm((dx - command).reshape(B, -1), axis=1).mean()
    finally:
        policy.guidance_schedule = "variance"
    assert dist["constant"] < 0.8 * dist["variance"], dist


def test_far_command_lands_near_closest_mode(toy_setup):
    """The paper's protective ("magnetic") behaviour in miniature: a command far off the data is not followed."""
    policy, toy, states, centres, noise = toy_setup
    flat = centres.reshape(len(centres), -1)
    outward = flat[0] - flat.mean(0)
    rng = np.random.default_rng(7)
    basis, _ = np.linalg.qr((flat - flat.mean(0)).T)  # the plane of the modes: leave it, so mode 0 stays closest
    sideways = rng.standard_normal(flat.shape[1])
    sideways -= basis @ (basis.T @ sideways)
    for far in (flat[0] + 3.0 * outward, flat[0] + 0.6 * sideways / np.linalg.norm(sideways)):
        command = np.repeat(far.reshape(centres.shape[1:])[None], B, 0)
        _, dx = policy.sample(states, "default", command, guidance_strength=0.2, noise=noise)
        which, _ = _nearest(dx, centres)
        to_mode = np.linalg.norm(dx.reshape(B, -1) - flat[0], axis=1)
        to_command = np.linalg.norm(dx.reshape(B, -1) - far, axis=1)
        assert np.all(which == 0)
        assert np.median(to_mode) < np.median(to_command)


def test_joint_targets_within_limits_and_match_inverse_dynamics(toy_setup):
    policy, toy, states, centres, noise = toy_setup
    q, dx = policy.sample(states, "default", noise=noise)
    assert np.all(q >= HAND_Q_LOWER) and np.all(q <= HAND_Q_UPPER)
    expected = toy.hand_q(states, dx)
    assert np.abs(q - expected).mean() < 0.25 * np.abs(expected - expected.mean(0)).mean() + 0.05


def test_act_single_and_alpha_zero_ignores_command(toy_setup):
    policy, toy, states, centres, noise = toy_setup
    policy.reseed(5)
    q0, dx0 = policy.act(states[0], "default")
    policy.reseed(5)
    q1, dx1 = policy.act(states[0], "default", centres[2], guidance_strength=0.0, ddim_steps=policy.config.ddim_steps)
    assert q0.shape == (16,) and dx0.shape == (2, 8, 3)
    np.testing.assert_array_equal(dx0, dx1)
    np.testing.assert_array_equal(q0, q1)


@pytest.mark.parametrize("precision", ["bf16", "int8"])
def test_reduced_precision_close_to_fp32(toy_setup, precision):
    from controller.model import DexGenPolicy

    policy, toy, states, centres, noise = toy_setup
    low = DexGenPolicy(policy.net, policy.normalizer, precision=precision)
    _, dx = policy.sample(states[:50], "default", noise=noise[:50])
    _, dx_low = low.sample(states[:50], "default", noise=noise[:50])
    err = np.linalg.norm((dx - dx_low).reshape(50, -1), axis=1)
    assert np.median(err) < 0.1 * _separation(centres)


def test_motion_for_targets_is_the_motion_whose_inverse_dynamics_is_the_command(toy_setup):
    policy, toy, states, centres, noise = toy_setup
    q, dx = policy.sample(states[:8], "default", noise=noise[:8])
    spread = np.abs(q - q.mean(0)).mean()
    norm = policy.normalizer
    for i in range(8):
        motion = policy.motion_for_targets(states[i], q[i])
        assert motion.shape == (2, 8, 3)
        with torch.no_grad():
            s = norm.normalize("state", torch.as_tensor(states[i:i + 1]))
            x = norm.normalize("keypoint_offsets", torch.as_tensor(motion.reshape(1, -1), dtype=torch.float32))
            q_back = norm.unnormalize("hand_q_target", policy.net.inverse_dynamics.mean(s, x)).numpy()[0]
        assert np.abs(q_back - q[i]).mean() < 0.05 * spread
        # Guided hard toward that motion, DexGen gives back (close to) the command's targets.
        q_guided, _ = policy.act(states[i], "default", motion, guidance_strength=50.0)
        assert np.abs(q_guided - q[i]).mean() < 0.25 * spread


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_inverse_dynamics_jacobian_written_out_is_autograds(toy_setup, precision):
    """The chain rule written out (what motion_for_targets steps with) gives autograd's Jacobian of the inverse
    dynamics' mean, and the very mean the module gives; bf16 weights are differentiated in fp32."""
    from controller.model import DexGenPolicy
    from controller.model.inverse_dynamics import mean_and_offset_jacobian

    policy, toy, states, centres, noise = toy_setup
    policy = DexGenPolicy(policy.net, policy.normalizer, precision=precision)
    inverse = policy.net.inverse_dynamics
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    fp32 = copy.deepcopy(inverse).float()
    rng = np.random.default_rng(5)
    for i in range(4):
        s = policy.normalizer.normalize("state", torch.as_tensor(states[i:i + 1])).to(dtype)
        x = torch.as_tensor(rng.standard_normal((1, policy.config.offset_dim)), dtype=torch.float32)
        mean, jac = mean_and_offset_jacobian(inverse, s, x)
        assert torch.equal(mean, inverse.mean(s, x.to(dtype))[0])
        # autograd on an fp32 copy (the bf16 one's weights, exactly): what the written-out fp32 backward computes
        reference = torch.autograd.functional.jacobian(lambda v, s=s: fp32.mean(s.float(), v[None])[0], x[0],
                                                       vectorize=True)
        assert jac.shape == (policy.config.action_dim, policy.config.offset_dim)
        tol = 2e-2 if precision == "bf16" else 1e-5
        assert float((jac - reference).abs().max()) <= tol * float(reference.abs().max())


def test_motion_for_targets_refuses_bad_input(toy_setup):
    from controller.model import DexGenPolicy

    policy, toy, states, centres, noise = toy_setup
    with pytest.raises(ValueError, match="q_target"):
        policy.motion_for_targets(states[0], np.zeros(15))
    with pytest.raises(ValueError, match="non-finite"):
        policy.motion_for_targets(states[0], np.full(16, np.nan))
    with pytest.raises(ValueError, match="int8"):
        DexGenPolicy(policy.net, policy.normalizer, precision="int8").motion_for_targets(states[0], np.zeros(16))


def test_unit_norm_guidance_moves_a_fixed_length_and_never_past_the_command():
    """guidance_norm="unit": one step moves x̂₀ α Σ_t metres toward the command however far it is, and stops at the
    command when nearer than that; "none" moves a fixed fraction of the distance (far commands pull harder)."""
    from controller.model.sampling import guidance_step

    command = torch.zeros(3, 6)
    x0 = torch.zeros(3, 6)
    x0[0, 0], x0[1, 0], x0[2, 0] = 0.01, 0.10, 0.002  # 1 cm, 10 cm, 2 mm from the command
    out = guidance_step(x0, command, 0.01, 0.5, "variance", "unit")  # a 5 mm step
    moved = torch.linalg.vector_norm(x0 - out, dim=1)
    assert torch.allclose(moved, torch.tensor([0.005, 0.005, 0.002]), atol=1e-7)
    assert torch.allclose(out[2], command[2])  # nearer than one step: lands on it, no overshoot
    plain = torch.linalg.vector_norm(x0 - guidance_step(x0, command, 0.2, 0.5, "variance", "none"), dim=1)
    assert torch.allclose(plain / x0[:, 0], torch.full((3,), 0.2), atol=1e-6)  # 2 α Σ_t of the distance
    constant = torch.linalg.vector_norm(x0 - guidance_step(x0, command, 0.004, 0.5, "constant", "unit"), dim=1)
    assert torch.allclose(constant[:2], torch.tensor([0.004, 0.004]), atol=1e-7)  # α a step, Σ_t not applied


def test_guided_dims_leave_the_later_steps_to_the_prior():
    from controller.model.sampling import check_guidance, guidance_step

    x0, command = torch.ones(2, 6), torch.zeros(2, 6)
    for norm in ("none", "unit"):
        out = guidance_step(x0, command, 0.2, 1.0, "variance", norm, guided_dims=3)
        assert torch.all(out[:, :3] < 1.0) and torch.equal(out[:, 3:], x0[:, 3:])
    for bad in (dict(norm="l2"), dict(schedule="late"), dict(guided_steps=3, horizon=2), dict(guided_steps=-1)):
        with pytest.raises(ValueError, match="guid"):
            check_guidance(**bad)


def test_command_horizon_one_guides_only_the_first_future_step(toy_setup):
    """command_horizon=1: Δx₁ is pulled to the command as with all steps guided; Δx₂ is not pulled directly."""
    policy, toy, states, centres, noise = toy_setup
    command = np.repeat(((centres[0] + centres[1]) / 2)[None], B, 0)  # between two modes: the prior does not go there
    dist = {}
    try:
        for horizon in (0, 1):
            policy.command_horizon = horizon
            _, dx = policy.sample(states, "default", command, guidance_strength=0.5, noise=noise)
            d = np.linalg.norm((dx - command).reshape(B, policy.config.horizon, -1), axis=2).mean(0)
            dist[horizon] = d
    finally:
        policy.command_horizon = 0
    assert dist[1][0] < 1.5 * dist[0][0], dist
    assert dist[1][1] > 1.2 * dist[0][1], dist


@pytest.mark.parametrize("precision", ["fp32", "bf16", "int8"])
def test_traced_calls_give_the_python_paths_actions_to_the_bit(monkeypatch, precision):
    """The U-Net and the Gauss-Newton solve are replayed from traces (controller.model.traced): every action of the
    shipped checkpoint's default pipeline must be the Python path's, bit for bit, on inputs the traces were not made
    from, at every precision (a trace that differs is not used; int8's packed layers may not trace at all)."""
    from controller.model import traced
    from controller.model.command import current_keypoints_from_state
    from controller.model.guidance import CommandShaper, GuidanceSettings, guided_action, load_guidance_policy

    settings = GuidanceSettings(precision=precision)
    if precision == "int8":  # int8 has no gradient for the inverse-dynamics target
        settings = dataclasses.replace(settings.with_command_target("fk"), precision="int8")
    replayed, python = load_guidance_policy(settings, 0), load_guidance_policy(settings, 0)
    rng = np.random.default_rng(5)
    mean, std = replayed.normalizer.mean["state"].numpy(), replayed.normalizer.std["state"].numpy()
    calls = []
    for _ in range(12):
        state = (mean + 0.3 * rng.standard_normal(mean.size) * std).astype(np.float32)
        command = 0.05 * rng.standard_normal(replayed.config.action_dim)
        calls.append((state, current_keypoints_from_state(state), np.zeros(replayed.config.action_dim), command))
    got = [guided_action(replayed, CommandShaper(), settings, *c) for c in calls]
    monkeypatch.setattr(traced.TracedCall, "__call__", lambda self, *args: self.fn(*args))  # the Python path only
    want = [guided_action(python, CommandShaper(), settings, *c) for c in calls]
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g.hand_q_target, w.hand_q_target)
        np.testing.assert_array_equal(g.keypoint_offsets, w.keypoint_offsets)
    if precision == "fp32":  # the traces were made and used (else this test could not fail)
        assert any(replayed.fast_unet.traced.made().values())


def test_warm_up_makes_the_traces_and_draws_no_noise():
    """The guidance node warms the policy at load: the first real action must not pay for tracing (~0.3 s, beyond
    the robot's 200 ms stale limit) and must be the action an unwarmed policy gives (the generator untouched)."""
    from controller.model.command import current_keypoints_from_state
    from controller.model.guidance import CommandShaper, GuidanceSettings, guided_action, load_guidance_policy

    settings = GuidanceSettings()
    warm, cold = load_guidance_policy(settings, 0), load_guidance_policy(settings, 0)
    warm.warm_up()
    calls = warm.traced_calls()
    assert len(calls) == 2 and all(any(c.made().values()) for c in calls)  # U-Net and Gauss-Newton
    state = warm.normalizer.mean["state"].numpy().astype(np.float32)
    args = (settings, state, current_keypoints_from_state(state), np.zeros(16), np.full(16, 0.05))
    made = [c.made() for c in calls]
    a = guided_action(warm, CommandShaper(), *args)
    assert [c.made() for c in warm.traced_calls()] == made  # the first action traced nothing new
    b = guided_action(cold, CommandShaper(), *args)
    np.testing.assert_array_equal(a.hand_q_target, b.hand_q_target)
