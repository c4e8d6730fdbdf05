"""Anygrasp-to-Anygrasp task: shapes, reward signs, goal updates, drops, styles."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.experts import (
    ACTOR_OBS_DIM,
    AnygraspConfig,
    AnygraspEnv,
    AnygraspTask,
    RewardConfig,
    WristConfig,
    goal_reward,
    regularization_reward,
    style_reward,
)
from controller.experts.anygrasp_env import GoalConfig
from controller.experts.styles import STYLES, apply_style, get_style
from controller.grasps import filter_by_hold, generate_grasps


@pytest.fixture(scope="module")
def cache():
    return filter_by_hold(generate_grasps("cube_large", 40, seed=0), seed=0)


def test_reset_and_step_shapes(cache):
    env = AnygraspEnv(AnygraspConfig(), cache, n_envs=2)
    actor, critic = env.reset()
    assert actor.shape == (2, ACTOR_OBS_DIM) and actor.dtype == np.float32
    assert critic.shape[0] == 2 and critic.shape[1] > ACTOR_OBS_DIM
    np.testing.assert_array_equal(critic[:, :ACTOR_OBS_DIM], actor)
    out = env.step(np.zeros((2, 16)))
    assert out.actor_obs.shape == actor.shape and out.critic_obs.shape == critic.shape
    assert out.reward.shape == (2,) and np.all(np.isfinite(out.reward))
    assert set(out.reward_terms) >= {"goal", "style", "reg", "drop", "total"}


def test_action_moves_targets_by_at_most_the_scale(cache):
    task = AnygraspTask(AnygraspConfig(wrist=WristConfig(moving=False), domain_randomization=False), cache, seed=1)
    task.reset()
    before = task.world.hand_target
    task.step(np.full(16, 5.0))  # clipped to 1
    delta = task.world.hand_target - before
    assert np.all(delta <= task.cfg.action_scale_rad + 1e-9)


def test_goal_reward_rises_toward_the_goal():
    cfg = RewardConfig()
    far = goal_reward(0.03, 0.6, np.full(16, 0.2), False, cfg)
    near = goal_reward(0.01, 0.2, np.full(16, 0.05), False, cfg)
    assert near > far
    assert goal_reward(0.01, 0.2, np.full(16, 0.05), True, cfg) == pytest.approx(near + cfg.alpha_bonus)


def test_style_and_regularization_are_penalties():
    cfg = RewardConfig()
    slow, fast = np.full((4, 3), 0.01), np.full((4, 3), 0.2)
    assert style_reward(fast, cfg) < style_reward(slow, cfg) < 0.0
    assert regularization_reward(np.ones(16), np.full(16, 0.3), np.ones(16), cfg) < \
        regularization_reward(np.zeros(16), np.zeros(16), np.zeros(16), cfg) == 0.0


def test_new_goal_when_reached(cache):
    # every state reaches every goal: the refusal of goals already met is off (margin 0), else no goal is left
    reach_all = GoalConfig(reach_pos_m=1.0, reach_rot_rad=10.0, reach_hand_q_rad=100.0, unreached_margin=0.0)
    task = AnygraspTask(AnygraspConfig(goal=reach_all, wrist=WristConfig(moving=False)), cache, seed=2)
    task.reset()
    first = task.goal_index
    info = task.step(np.zeros(16))
    assert info.goal_reached and task.goals_reached == 1
    assert info.reward_terms["goal"] >= RewardConfig().alpha_bonus - 100.0 * 0.5  # the bonus was paid
    task.step(np.zeros(16))
    assert task.goals_reached == 2
    assert first != task.goal_index or len(cache) <= 2  # goals move on (never the grasp it came from)


def test_goal_is_a_nearby_grasp(cache):
    task = AnygraspTask(AnygraspConfig(), cache, seed=3)
    d = []
    for i in range(10):
        j = task.next_goal(i)
        assert j != i
        d.append(np.linalg.norm(cache.hand_q[j] - cache.hand_q[i]))
    others = np.linalg.norm(cache.hand_q - cache.hand_q[0], axis=1)
    assert np.median(d) <= np.median(others) + 1e-9


def test_drop_ends_the_episode(cache):
    task = AnygraspTask(AnygraspConfig(wrist=WristConfig(moving=False)), cache, seed=4)
    task.reset()
    pos, quat = task.world.hand_base_pose()
    task.world.set_wrist_pose(pos + np.array([0.0, 0.0, 0.5]), quat)  # yank the hand away from the object
    info = task.step(np.zeros(16))
    assert info.dropped and not info.timeout
    assert info.reward_terms["drop"] == -RewardConfig().drop_penalty


def test_env_resets_finished_episodes(cache):
    env = AnygraspEnv(dataclasses.replace(AnygraspConfig(), episode_len_s=0.2), cache, n_envs=2)
    env.reset()
    env.step(np.zeros((2, 16)))
    out = env.step(np.zeros((2, 16)))
    assert len(out.episodes) >= 1 and all(t.steps == 0 for t in env.tasks)
    assert np.all(out.truncated | out.terminated)


def test_styles_fast_and_slow_differ():
    fast, slow = get_style("fast"), get_style("slow")
    assert fast.w_style < slow.w_style and fast.w_reg < slow.w_reg
    assert fast.action_scale_rad > slow.action_scale_rad
    assert apply_style(RewardConfig(), "slow").w_style == slow.w_style
    assert set(STYLES) >= {"fast", "slow"}
    with pytest.raises(ValueError, match="unknown style"):
        get_style("medium")


def test_history_holds_the_squeezed_targets_after_reset(cache):
    """Experts act relative to the newest hand target in the history: after reset it must be the squeezed target."""
    from controller.experts.anygrasp_env import LAST_HAND_TARGET

    task = AnygraspTask(AnygraspConfig(), cache, seed=3)
    for _ in range(3):
        task.reset()
        np.testing.assert_allclose(task.world.history.flat()[LAST_HAND_TARGET], task.world.hand_target, atol=1e-6)
        np.testing.assert_allclose(task.actor_obs()[LAST_HAND_TARGET], task.world.hand_target, atol=1e-6)
