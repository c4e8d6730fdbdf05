"""Unit tests of the DexGen model pieces: configs, schedule, normalizer, guidance maths, input checks, FK command."""

import numpy as np
import pytest
import torch

from controller.model import (
    DexGenNetwork,
    DexGenPolicy,
    InMemoryDataset,
    NoiseSchedule,
    Normalizer,
    batch_to_tensors,
    command_keypoint_offsets,
    config_by_name,
    count_parameters,
    current_keypoints_from_state,
    keypoint_distance,
    keypoint_distance_grad,
)
from controller.model.sampling import guidance_fraction
from controller.model.toy import ToyMixture
from controller.world import HAND_Q_LOWER, HAND_Q_UPPER, HandKinematics


def _random_policy(seed: int = 0, precision: str = "fp32") -> DexGenPolicy:
    torch.manual_seed(seed)
    cfg = config_by_name("toy")
    toy = ToyMixture(cfg)
    norm = Normalizer.fit(InMemoryDataset({k: v for k, v in toy.sample(512, np.random.default_rng(0)).items()
                                           if k != "which"}, batch_size=128))
    return DexGenPolicy(DexGenNetwork(cfg), norm, precision=precision, seed=seed)


def test_presets_have_the_paper_sizes():
    paper = config_by_name("paper")
    assert (paper.unet_hidden, paper.unet_blocks, paper.state_layers, paper.state_hidden) == (768, 3, 6, 1024)
    net = DexGenNetwork(paper)
    norms = [m for m in net.state_encoder.modules() if isinstance(m, torch.nn.GroupNorm)]
    assert len(norms) == 6 and all(m.num_channels // m.num_groups == 8 for m in norms)
    assert count_parameters(DexGenNetwork(config_by_name("default"))) < count_parameters(net)
    assert config_by_name("default").state_dim == 288 and config_by_name("default").offset_dim == 48
    with pytest.raises(ValueError):
        config_by_name("huge")


def test_schedule_and_ddim_steps():
    sched = NoiseSchedule(100, "cosine")
    ab = sched.alphas_cumprod
    assert torch.all(ab[1:] < ab[:-1]) and 0.99 < ab[0] <= 1 and ab[-1] < 1e-3
    assert sched.ddim_timesteps(10) == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
    ts = sched.ddim_timesteps(8)
    assert len(ts) == 8 and ts[-1] == 0 and ts == sorted(ts, reverse=True)
    with pytest.raises(ValueError):
        sched.ddim_timesteps(0)


def test_normalizer_fit_and_roundtrip():
    rng = np.random.default_rng(0)
    data = {"state": rng.normal(3.0, 2.0, (4000, 288)), "mode": np.zeros(4000, int),
            "keypoint_offsets": rng.normal(0.01, 0.005, (4000, 2, 8, 3)), "hand_q_target": np.full((4000, 16), 0.5)}
    norm = Normalizer.fit(InMemoryDataset(data, batch_size=500))
    assert np.allclose(norm.mean["state"].numpy(), 3.0, atol=0.15)
    assert np.allclose(norm.std["state"].numpy(), 2.0, atol=0.15)
    assert np.allclose(norm.std["hand_q_target"].numpy(), 1e-3)  # constant dimension: floored, not zero
    x = torch.randn(5, 48)
    torch.testing.assert_close(norm.unnormalize("keypoint_offsets", norm.normalize("keypoint_offsets", x)), x)
    again = Normalizer.from_json(norm.to_json())
    for f in ("state", "keypoint_offsets", "hand_q_target"):
        assert torch.equal(again.mean[f], norm.mean[f]) and torch.equal(again.std[f], norm.std[f])
        assert torch.equal(again.min[f], norm.min[f]) and torch.equal(again.max[f], norm.max[f])


def test_distance_gradient_is_analytic():
    x = torch.randn(4, 48, dtype=torch.float64, requires_grad=True)
    c = torch.randn(4, 48, dtype=torch.float64)
    keypoint_distance(x, c).sum().backward()
    torch.testing.assert_close(keypoint_distance_grad(x.detach(), c), x.grad)
    assert guidance_fraction(0.0, 1.0) == 0.0 and guidance_fraction(100.0, 0.5) == 1.0
    # "constant" ignores the step's variance (the last steps are pulled as hard as the first); unknown is refused.
    assert guidance_fraction(0.1, 0.01) == pytest.approx(0.002)
    assert guidance_fraction(0.1, 0.01, "constant") == pytest.approx(0.2)
    with pytest.raises(ValueError, match="schedule"):
        guidance_fraction(0.1, 0.5, "cosine")


def test_policy_input_checks():
    policy = _random_policy()
    state = np.zeros(288, np.float32)
    bad = state.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError):
        policy.act(bad)
    offsets = np.zeros((2, 8, 3))
    offsets[1, 2, 0] = np.inf
    with pytest.raises(ValueError):
        policy.act(state, "default", offsets, guidance_strength=1.0)
    with pytest.raises(ValueError):
        policy.act(state[:100])
    with pytest.raises(ValueError):
        policy.act(state, "juggling")
    with pytest.raises(ValueError):
        policy.act(state, "default", np.zeros((3, 8, 3)), guidance_strength=1.0)
    with pytest.raises(ValueError):
        policy.act(state, "default", np.zeros((2, 8, 3)), guidance_strength=-1.0)


def test_random_policy_outputs_within_limits_and_kx3_command_broadcasts():
    policy = _random_policy()
    state = np.random.default_rng(1).standard_normal(288).astype(np.float32) * 10
    for precision in ("fp32", "bf16", "int8"):
        p = _random_policy(precision=precision)
        q, dx = p.act(state, "precision_rotation", np.full((8, 3), 0.05), guidance_strength=1.0, ddim_steps=8)
        assert q.shape == (16,) and dx.shape == (2, 8, 3)
        assert np.all(np.isfinite(dx)) and np.all(q >= HAND_Q_LOWER) and np.all(q <= HAND_Q_UPPER)
    policy.reseed(3)
    _, a = policy.act(state, "default", np.full((8, 3), 0.01), guidance_strength=0.5)
    policy.reseed(3)
    _, b = policy.act(state, "default", np.full((2, 8, 3), 0.01), guidance_strength=0.5)
    np.testing.assert_array_equal(a, b)


def test_batch_contract():
    cfg = config_by_name("toy")
    batch = {k: v for k, v in ToyMixture(cfg).sample(4, np.random.default_rng(0)).items() if k != "which"}
    t = batch_to_tensors(batch, cfg)
    assert t["keypoint_offsets"].shape == (4, 48) and t["mode"].dtype == torch.long
    with pytest.raises(ValueError):
        batch_to_tensors({**batch, "hand_q_target": batch["hand_q_target"][:, :15]}, cfg)
    with pytest.raises(ValueError):
        batch_to_tensors({**batch, "mode": np.full(4, 7)}, cfg)


def test_command_offsets_from_forward_kinematics():
    kin = HandKinematics()
    q_now = 0.5 * (HAND_Q_LOWER + HAND_Q_UPPER)
    x_now = kin.keypoints(q_now)
    zero = command_keypoint_offsets(q_now, x_now, kinematics=kin)
    assert zero.shape == (2, 8, 3) and np.allclose(zero, 0.0)
    q_cmd = q_now + 0.2
    full = command_keypoint_offsets(q_cmd, x_now, kinematics=kin)
    np.testing.assert_allclose(full[0], kin.keypoints(q_cmd) - x_now)
    np.testing.assert_allclose(full[0], full[1])
    ramp = command_keypoint_offsets(q_cmd, x_now, kinematics=kin, profile="interpolate")
    np.testing.assert_allclose(ramp[0], 0.5 * full[0])
    np.testing.assert_allclose(ramp[1], full[1])
    state = np.zeros(288)
    state[-72:-48] = np.arange(24)
    np.testing.assert_array_equal(current_keypoints_from_state(state), np.arange(24).reshape(8, 3))


def test_fast_unet_matches_module_path():
    from controller.model.sampling import guided_ddim, reference_denoiser

    policy = _random_policy(seed=4)
    for blk in policy.net.unet.blocks():  # non-trivial FiLM (it starts at zero)
        torch.nn.init.normal_(blk.film_cond.weight, std=0.05)
        torch.nn.init.normal_(blk.film_time.weight, std=0.05)
    fresh = DexGenPolicy(policy.net, policy.normalizer, seed=0)
    rng = np.random.default_rng(0)
    state = torch.from_numpy(rng.standard_normal((3, 288)).astype(np.float32))
    mode = torch.tensor([0, 1, 0])
    x = torch.randn(3, 48)
    plan, table = fresh.plan(10)
    with torch.inference_mode():
        cond = fresh.net.encode_condition(fresh.normalizer.normalize("state", state), mode)
        mods = fresh.fast_unet.modulation(cond, table)
        kw = dict(offset_mean=fresh.normalizer.mean["keypoint_offsets"], offset_std=fresh.normalizer.std["keypoint_offsets"],
                  clip_lo=fresh.offset_clip_bounds[0], clip_hi=fresh.offset_clip_bounds[1], input_offsets=torch.full((3, 48), 0.01),
                  guidance_strength=0.7)
        fast = guided_ddim(lambda xk, k: fresh.fast_unet(xk, mods[k]), plan, x, **kw)
        ref = guided_ddim(reference_denoiser(fresh.net.unet, cond, plan), plan, x, **kw)
    torch.testing.assert_close(fast, ref, atol=1e-4, rtol=1e-4)
