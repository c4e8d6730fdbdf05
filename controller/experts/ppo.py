"""PPO with an asymmetric actor-critic (actor: proprioception + goal, critic: full state), GAE and ratio clipping."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch
from torch import nn

from .anygrasp_env import LAST_HAND_TARGET, PROPRIO_DIM, AnygraspEnv

log = logging.getLogger(__name__)


@dataclass
class PPOConfig:
    """PPO hyper-parameters; batch = n_envs x rollout_steps transitions per iteration."""

    actor_hidden: tuple[int, ...] = (1024, 512, 512, 256, 256)
    critic_hidden: tuple[int, ...] = (1024, 512, 512, 256, 256)
    lr: float = 5e-4
    n_envs: int = 8192
    rollout_steps: int = 8
    minibatch_size: int = 8192
    epochs: int = 5
    clip: float = 0.2
    gamma: float = 0.99
    gae_lambda: float = 0.95
    value_coef: float = 1.0
    entropy_coef: float = 0.0
    max_grad_norm: float = 1.0
    init_log_std: float = -1.0  # std e^-1 = 0.37 of the action range: explores without throwing the object
    obs_clip: float = 5.0  # normalized observations are clipped to +-this
    critic_warmup_iterations: int = 0  # the first this-many iterations update only the critic (actor, log std frozen)
    seed: int = 0

    @property
    def batch_size(self) -> int:
        return self.n_envs * self.rollout_steps


def paper_config() -> PPOConfig:
    """The paper's settings: MLP [1024, 512, 512, 256, 256], lr 5e-4, batch 8192, clip 0.2, gamma 0.99, GAE 0.95."""
    return PPOConfig()


def cpu_config() -> PPOConfig:
    """Small enough to learn something on a CPU in minutes: [256, 128], 8 envs x 128 steps = batch 1024."""
    return PPOConfig(actor_hidden=(256, 128), critic_hidden=(256, 128), lr=5e-4, n_envs=8, rollout_steps=128,
                     minibatch_size=256, epochs=5)


PPO_CONFIGS: dict[str, Callable[[], PPOConfig]] = {"paper": paper_config, "cpu": cpu_config}


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.Sequential:
    """Linear + ELU layers, then a linear head."""
    layers: list[nn.Module] = []
    last = in_dim
    for h in hidden:
        layers += [nn.Linear(last, h), nn.ELU()]
        last = h
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


class RunningNorm(nn.Module):
    """Running mean/variance of observations (parallel-variance update), stored as buffers so they save with the net."""

    def __init__(self, dim: int, clip: float = 5.0) -> None:
        super().__init__()
        self.clip = clip
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).to(torch.float64)
        b_mean, b_var, b_n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta, total = b_mean - self.mean, self.count + b_n
        self.mean += delta * b_n / total
        self.var = (self.var * self.count + b_var * b_n + delta**2 * self.count * b_n / total) / total
        self.count = total

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = (x - self.mean.to(x.dtype)) / torch.sqrt(self.var.to(x.dtype) + 1e-8)
        return z.clamp(-self.clip, self.clip)


class ActorCritic(nn.Module):
    """Gaussian actor on the actor obs (state-independent log std), value critic on the full-state obs."""

    def __init__(self, actor_dim: int, critic_dim: int, action_dim: int, cfg: PPOConfig) -> None:
        super().__init__()
        self.actor_norm = RunningNorm(actor_dim, cfg.obs_clip)
        self.critic_norm = RunningNorm(critic_dim, cfg.obs_clip)
        self.actor = mlp(actor_dim, tuple(cfg.actor_hidden), action_dim)
        self.critic = mlp(critic_dim, tuple(cfg.critic_hidden), 1)
        self.log_std = nn.Parameter(torch.full((action_dim,), float(cfg.init_log_std)))
        # A small last layer: the initial policy is "keep the squeezed targets", which holds the object.
        nn.init.uniform_(self.actor[-1].weight, -1e-3, 1e-3)
        nn.init.zeros_(self.actor[-1].bias)

    def distribution(self, actor_obs_n: torch.Tensor) -> torch.distributions.Normal:
        mean = self.actor(actor_obs_n)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def value(self, critic_obs_n: torch.Tensor) -> torch.Tensor:
        return self.critic(critic_obs_n).squeeze(-1)


@dataclass
class Rollout:
    """One iteration's transitions, (T, N, ...) tensors; observations already normalized as the actor saw them."""

    actor_obs: torch.Tensor
    critic_obs: torch.Tensor
    actions: torch.Tensor
    log_probs: torch.Tensor
    values: torch.Tensor
    rewards: torch.Tensor
    dones: torch.Tensor
    last_value: torch.Tensor
    episodes: list[dict] = field(default_factory=list)
    goals_reached: int = 0
    reward_terms: dict[str, float] = field(default_factory=dict)


def gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, last_value: torch.Tensor, gamma: float,
        lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalized advantage estimation over (T, N); `dones[t]` cuts the bootstrap after step t. (advantages, returns)"""
    adv = torch.zeros_like(rewards)
    next_adv = torch.zeros_like(last_value)
    next_value = last_value
    for t in reversed(range(rewards.shape[0])):
        keep = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_value * keep - values[t]
        next_adv = delta + gamma * lam * keep * next_adv
        adv[t] = next_adv
        next_value = values[t]
    return adv, adv + values


class PPO:
    """Owns the actor-critic and its optimizer; `collect` a rollout from an AnygraspEnv, then `update` on it."""

    def __init__(self, actor_dim: int, critic_dim: int, cfg: PPOConfig, action_dim: int = 16) -> None:
        self.cfg = cfg
        torch.manual_seed(cfg.seed)
        self.generator = torch.Generator().manual_seed(cfg.seed)  # sampling and minibatch order: reproducible
        self.model = ActorCritic(actor_dim, critic_dim, action_dim, cfg)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.lr)
        self._obs: tuple[np.ndarray, np.ndarray] | None = None

    # ---- rollout -------------------------------------------------------------------------------
    def continue_from(self, observations: tuple[np.ndarray, np.ndarray]) -> None:
        """Start the next `collect` from these (actor, critic) observations of an env already reset, not a new reset."""
        self._obs = observations

    @torch.no_grad()
    def collect(self, env: AnygraspEnv, steps: int | None = None) -> Rollout:
        """Run `steps` (default cfg.rollout_steps) batched steps; time-limit ends bootstrap with gamma V(s_final)."""
        steps = self.cfg.rollout_steps if steps is None else steps
        if self._obs is None:
            self._obs = env.reset()
        m, gamma = self.model, self.cfg.gamma
        buf: dict[str, list[torch.Tensor]] = {k: [] for k in ("a", "c", "act", "logp", "v", "r", "d")}
        episodes: list[dict] = []
        goals = 0
        term_sums: dict[str, float] = {}
        raw_actor, raw_critic = [], []
        for _ in range(steps):
            actor_raw, critic_raw = (torch.as_tensor(x, dtype=torch.float32) for x in self._obs)
            raw_actor.append(actor_raw)
            raw_critic.append(critic_raw)
            a_n, c_n = m.actor_norm(actor_raw), m.critic_norm(critic_raw)
            dist = m.distribution(a_n)
            action = dist.mean + dist.stddev * torch.randn(dist.mean.shape, generator=self.generator)
            value = m.value(c_n)
            out = env.step(action.numpy())
            reward = torch.as_tensor(out.reward, dtype=torch.float32)
            if out.truncated.any():
                final = m.value(m.critic_norm(torch.as_tensor(out.final_critic_obs, dtype=torch.float32)))
                reward = reward + gamma * final * torch.as_tensor(out.truncated, dtype=torch.float32)
            done = torch.as_tensor(out.terminated | out.truncated, dtype=torch.float32)
            for key, val in zip(buf, (a_n, c_n, action, dist.log_prob(action).sum(-1), value, reward, done)):
                buf[key].append(val)
            episodes += out.episodes
            goals += int(out.goal_reached.sum())
            for name, val in out.reward_terms.items():
                term_sums[name] = term_sums.get(name, 0.0) + float(np.sum(val))
            self._obs = (out.actor_obs, out.critic_obs)
        last_value = m.value(m.critic_norm(torch.as_tensor(self._obs[1], dtype=torch.float32)))
        # Statistics move after the rollout, so the stored (normalized) inputs match what produced log_probs.
        m.actor_norm.update(torch.stack(raw_actor))
        m.critic_norm.update(torch.stack(raw_critic))
        n = steps * env.n_envs
        st = {k: torch.stack(v) for k, v in buf.items()}
        return Rollout(st["a"], st["c"], st["act"], st["logp"], st["v"], st["r"], st["d"], last_value, episodes,
                       goals, {k: v / n for k, v in term_sums.items()})

    # ---- update --------------------------------------------------------------------------------
    def loss(self, actor_obs: torch.Tensor, critic_obs: torch.Tensor, actions: torch.Tensor, old_log_probs: torch.Tensor,
             advantages: torch.Tensor, returns: torch.Tensor,
             critic_only: bool = False) -> tuple[torch.Tensor, dict[str, float]]:
        """Clipped surrogate + value_coef x squared value error - entropy_coef x entropy, with diagnostics.

        `critic_only`: the loss is the value term alone (the actor and log std get no gradient).
        """
        cfg, m = self.cfg, self.model
        dist = m.distribution(actor_obs)
        log_probs = dist.log_prob(actions).sum(-1)
        ratio = torch.exp(log_probs - old_log_probs)
        surrogate = torch.min(ratio * advantages, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * advantages)
        policy_loss = -surrogate.mean()
        value_loss = 0.5 * (m.value(critic_obs) - returns).pow(2).mean()
        entropy = dist.entropy().sum(-1).mean()
        if critic_only:
            loss = cfg.value_coef * value_loss
        else:
            loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
        with torch.no_grad():
            stats = {"loss": float(loss), "policy_loss": float(policy_loss), "value_loss": float(value_loss),
                     "entropy": float(entropy), "approx_kl": float((old_log_probs - log_probs).mean()),
                     "clip_fraction": float(((ratio - 1).abs() > cfg.clip).float().mean())}
        return loss, stats

    def update(self, rollout: Rollout, critic_only: bool = False) -> dict[str, float]:
        """cfg.epochs passes of minibatch Adam steps on the rollout; returns the mean diagnostics.

        `critic_only`: fit the value function only (a warm-up, so the first policy updates after behaviour cloning
        are not driven by the advantages of an untrained critic).
        """
        cfg = self.cfg
        adv, ret = gae(rollout.rewards, rollout.values, rollout.dones, rollout.last_value, cfg.gamma, cfg.gae_lambda)
        flat = {
            "actor_obs": rollout.actor_obs.flatten(0, 1), "critic_obs": rollout.critic_obs.flatten(0, 1),
            "actions": rollout.actions.flatten(0, 1), "old_log_probs": rollout.log_probs.flatten(0, 1),
            "advantages": adv.flatten(), "returns": ret.flatten(),
        }
        a = flat["advantages"]
        flat["advantages"] = (a - a.mean()) / (a.std() + 1e-8)
        n = a.shape[0]
        mb = min(cfg.minibatch_size, n)
        totals: dict[str, float] = {}
        count = 0
        for _ in range(cfg.epochs):
            order = torch.randperm(n, generator=self.generator)
            for start in range(0, n - mb + 1, mb):
                idx = order[start : start + mb]
                loss, stats = self.loss(**{k: v[idx] for k, v in flat.items()}, critic_only=critic_only)
                self.optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self.model.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
                for k, v in stats.items():
                    totals[k] = totals.get(k, 0.0) + v
                count += 1
        out = {k: v / max(count, 1) for k, v in totals.items()}
        out["critic_only"] = float(critic_only)
        return out


def behavior_clone(ppo: PPO, env: AnygraspEnv, expert, steps: int, epochs: int = 30, lr: float = 1e-3) -> Rollout:
    """Warm start: run `expert` (anything with act(obs, goal) -> targets) for `steps` batched steps, fit the actor mean
    to its normalized actions and the critic to the discounted returns; returns the expert's rollout (for the curve).

    Why: 5 minutes of CPU PPO (~5e4 steps) barely moves a policy from scratch; starting from a scripted expert
    lets PPO fine-tune something that already reaches goals.
    """
    if ppo._obs is None:
        ppo._obs = env.reset()
    scale = env.cfg.action_scale_rad
    obs_a, obs_c, acts, rewards, dones, episodes, goals = [], [], [], [], [], [], 0
    term_sums: dict[str, float] = {}
    for _ in range(steps):
        actor_obs, critic_obs = ppo._obs
        proprio, goal = actor_obs[:, :PROPRIO_DIM], actor_obs[:, PROPRIO_DIM:]
        action = np.clip((expert.act(proprio, goal) - proprio[:, LAST_HAND_TARGET]) / scale, -1.0, 1.0)
        out = env.step(action)
        obs_a.append(actor_obs)
        obs_c.append(critic_obs)
        acts.append(action)
        rewards.append(out.reward)
        dones.append(out.terminated | out.truncated)
        episodes += out.episodes
        goals += int(out.goal_reached.sum())
        for name, val in out.reward_terms.items():
            term_sums[name] = term_sums.get(name, 0.0) + float(np.sum(val))
        ppo._obs = (out.actor_obs, out.critic_obs)
    m, cfg = ppo.model, ppo.cfg
    ta, tc = torch.as_tensor(np.stack(obs_a), dtype=torch.float32), torch.as_tensor(np.stack(obs_c), dtype=torch.float32)
    m.actor_norm.update(ta)
    m.critic_norm.update(tc)
    r = torch.as_tensor(np.stack(rewards), dtype=torch.float32)
    d = torch.as_tensor(np.stack(dones), dtype=torch.float32)
    zeros = torch.zeros_like(r)
    _, returns = gae(r, zeros, d, torch.zeros(r.shape[1]), cfg.gamma, 1.0)  # Monte Carlo returns within the rollout
    xa, xc = m.actor_norm(ta).flatten(0, 1), m.critic_norm(tc).flatten(0, 1)
    ya, yv = torch.as_tensor(np.stack(acts), dtype=torch.float32).flatten(0, 1), returns.flatten()
    opt = torch.optim.Adam(list(m.actor.parameters()) + list(m.critic.parameters()), lr=lr)
    n, mb = xa.shape[0], min(cfg.minibatch_size, xa.shape[0])
    for _epoch in range(epochs):
        order = torch.randperm(n, generator=ppo.generator)
        for start in range(0, n - mb + 1, mb):
            idx = order[start : start + mb]
            actor_loss = (m.actor(xa[idx]) - ya[idx]).pow(2).mean()
            value_loss = 0.5 * (m.value(xc[idx]) - yv[idx]).pow(2).mean()
            opt.zero_grad()
            (actor_loss + value_loss).backward()
            opt.step()
    log.info("behaviour cloning: %d transitions, action MSE %.4f, value loss %.3f", n, actor_loss.item(), value_loss.item())
    with torch.no_grad():
        logp = m.distribution(xa).log_prob(ya).sum(-1)
    return Rollout(xa, xc, ya, logp, zeros.flatten(), r, d, torch.zeros(r.shape[1]), episodes, goals,
                   {k: v / r.numel() for k, v in term_sums.items()})


def curve_row(iteration: int, env_steps: int, wall_s: float, rollout: Rollout, stats: dict[str, float],
              n_envs: int) -> dict[str, float]:
    """One learning-curve row: rollout reward, goals and episode statistics, and the update's diagnostics."""
    eps = rollout.episodes
    steps = rollout.rewards.numel()
    row = {
        "iteration": iteration,
        "env_steps": env_steps,
        "wall_s": round(wall_s, 2),
        "reward_per_step": float(np.mean([rollout.reward_terms.get("total", 0.0)])),
        "goals_per_100_steps": 100.0 * rollout.goals_reached / steps,
        "episodes": len(eps),
        "episode_return": float(np.mean([e["return"] for e in eps])) if eps else float("nan"),
        "goals_per_episode": float(np.mean([e["goals"] for e in eps])) if eps else float("nan"),
        "episode_duration_s": float(np.mean([e["duration_s"] for e in eps])) if eps else float("nan"),
        "drop_fraction": float(np.mean([e["dropped"] for e in eps])) if eps else float("nan"),
    }
    for name in ("goal", "style", "reg", "drop"):
        row[f"r_{name}"] = rollout.reward_terms.get(name, 0.0)
    row.update({k: stats.get(k, float("nan")) for k in ("policy_loss", "value_loss", "entropy", "approx_kl",
                                                        "critic_only")})
    return row


def train(env: AnygraspEnv, cfg: PPOConfig, minutes: float | None = None, iterations: int | None = None,
          on_iteration: Callable[[dict], None] | None = None, warm_start=None,
          warm_start_steps: int = 0) -> tuple[PPO, list[dict]]:
    """Train until `minutes` of wall time or `iterations` pass (whichever first); returns the trainer and the curve.

    With `warm_start` (an expert), the actor is first cloned from `warm_start_steps` batched steps of it; that time
    counts in the budget and the curve's row 0 is the expert's own rollout. The first `cfg.critic_warmup_iterations`
    iterations update only the critic (their rows have critic_only = 1).
    """
    if minutes is None and iterations is None:
        raise ValueError("give minutes or iterations")
    actor_obs, critic_obs = env.reset()
    ppo = PPO(actor_obs.shape[1], critic_obs.shape[1], cfg)
    ppo._obs = (actor_obs, critic_obs)
    curve: list[dict] = []
    t0 = time.perf_counter()
    if warm_start is not None and warm_start_steps > 0:
        bc = behavior_clone(ppo, env, warm_start, warm_start_steps)
        curve.append(curve_row(0, warm_start_steps * env.n_envs, time.perf_counter() - t0, bc, {}, env.n_envs))
    it = 0
    while True:
        rollout = ppo.collect(env)
        stats = ppo.update(rollout, critic_only=it < cfg.critic_warmup_iterations)
        it += 1
        steps_done = (curve[-1]["env_steps"] if curve else 0) + cfg.rollout_steps * env.n_envs
        row = curve_row(it, steps_done, time.perf_counter() - t0, rollout, stats, env.n_envs)
        curve.append(row)
        log.info("it %d  steps %d  %.0fs  r/step %.3f  goals/100 %.2f  ep %d ret %.1f goals %.2f dur %.1fs drop %.2f",
                 it, row["env_steps"], row["wall_s"], row["reward_per_step"], row["goals_per_100_steps"],
                 row["episodes"], row["episode_return"], row["goals_per_episode"], row["episode_duration_s"],
                 row["drop_fraction"])
        if on_iteration is not None:
            on_iteration(row)
        if iterations is not None and it >= iterations:
            break
        if minutes is not None and time.perf_counter() - t0 >= 60.0 * minutes:
            break
    return ppo, curve
