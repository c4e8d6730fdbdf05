"""PPO: GAE, a tiny update that lowers the loss and changes the policy, and seed determinism."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from controller.experts import PPO, AnygraspConfig, AnygraspEnv, WristConfig, cpu_config, gae, paper_config
from controller.grasps import filter_by_hold, generate_grasps

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cache():
    return filter_by_hold(generate_grasps("cube_large", 30, seed=1), seed=0)


def tiny_config():
    return dataclasses.replace(cpu_config(), actor_hidden=(32,), critic_hidden=(32,), n_envs=2, rollout_steps=8,
                               minibatch_size=8, epochs=4, lr=1e-3, seed=7)


def test_configs():
    p = paper_config()
    assert p.actor_hidden == (1024, 512, 512, 256, 256) == p.critic_hidden
    assert (p.lr, p.minibatch_size, p.clip, p.gamma, p.gae_lambda) == (5e-4, 8192, 0.2, 0.99, 0.95)
    assert cpu_config().batch_size == 1024


def test_gae_single_steps():
    rewards = torch.tensor([[1.0], [2.0]])
    values = torch.tensor([[0.5], [0.5]])
    dones = torch.tensor([[0.0], [1.0]])
    adv, ret = gae(rewards, values, dones, torch.tensor([10.0]), gamma=0.9, lam=1.0)
    assert adv[1, 0] == pytest.approx(2.0 - 0.5)  # terminal: no bootstrap from last_value
    assert adv[0, 0] == pytest.approx(1.0 + 0.9 * 0.5 - 0.5 + 0.9 * 1.5)
    torch.testing.assert_close(ret, adv + values)


def _run(cache, seed_env: int = 0):
    env = AnygraspEnv(AnygraspConfig(seed=seed_env, wrist=WristConfig(moving=False)), cache, n_envs=2)
    actor, critic = env.reset()
    ppo = PPO(actor.shape[1], critic.shape[1], tiny_config())
    ppo.continue_from((actor, critic))
    rollout = ppo.collect(env)
    return ppo, rollout


def _batch_loss(ppo, rollout):
    adv, ret = gae(rollout.rewards, rollout.values, rollout.dones, rollout.last_value, 0.99, 0.95)
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    with torch.no_grad():
        _, stats = ppo.loss(rollout.actor_obs.flatten(0, 1), rollout.critic_obs.flatten(0, 1),
                            rollout.actions.flatten(0, 1), rollout.log_probs.flatten(0, 1), adv.flatten(), ret.flatten())
    return stats


def test_update_lowers_loss_and_changes_policy(cache):
    ppo, rollout = _run(cache)
    assert rollout.actor_obs.shape[:2] == (8, 2) and rollout.actions.shape == (8, 2, 16)
    before = _batch_loss(ppo, rollout)
    weights = [p.detach().clone() for p in ppo.model.actor.parameters()]
    ppo.update(rollout)
    after = _batch_loss(ppo, rollout)
    assert after["value_loss"] < before["value_loss"]
    assert after["policy_loss"] < before["policy_loss"]
    assert any(not torch.equal(w, p) for w, p in zip(weights, ppo.model.actor.parameters()))


def test_deterministic_for_a_seed(cache):
    results = []
    for _ in range(2):
        ppo, rollout = _run(cache)
        ppo.update(rollout)
        results.append((rollout.rewards.clone(), [p.detach().clone() for p in ppo.model.parameters()]))
    torch.testing.assert_close(results[0][0], results[1][0])
    for a, b in zip(results[0][1], results[1][1]):
        torch.testing.assert_close(a, b)


def test_critic_only_update_keeps_the_actor(cache):
    ppo, rollout = _run(cache)
    actor = [p.detach().clone() for p in ppo.model.actor.parameters()] + [ppo.model.log_std.detach().clone()]
    critic = [p.detach().clone() for p in ppo.model.critic.parameters()]
    before = _batch_loss(ppo, rollout)
    stats = ppo.update(rollout, critic_only=True)
    assert stats["critic_only"] == 1.0
    assert all(torch.equal(w, p) for w, p in zip(actor, list(ppo.model.actor.parameters()) + [ppo.model.log_std]))
    assert any(not torch.equal(w, p) for w, p in zip(critic, ppo.model.critic.parameters()))
    assert _batch_loss(ppo, rollout)["value_loss"] < before["value_loss"]


def test_train_critic_warmup_iterations(cache):
    from controller.experts import train

    env = AnygraspEnv(AnygraspConfig(seed=0, wrist=WristConfig(moving=False)), cache, n_envs=2)
    cfg = dataclasses.replace(tiny_config(), critic_warmup_iterations=2)
    ppo, curve = train(env, cfg, iterations=3)
    assert [row["critic_only"] for row in curve] == [1.0, 1.0, 0.0]
    # Two critic-only iterations leave the actor at its (seeded) initial weights.
    ppo, curve = train(env, cfg, iterations=2)
    fresh = PPO(env.actor_dim, env.critic_dim, cfg).model
    for a, b in zip(ppo.model.actor.parameters(), fresh.actor.parameters()):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(ppo.model.log_std, fresh.log_std)
    assert cpu_config().critic_warmup_iterations == 0 == paper_config().critic_warmup_iterations
