"""pi_exp save/load (safetensors + JSON), the scripted expert holding palm up, evaluate(), and the CLI."""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import pytest
import torch

from controller.experts import (
    PPO,
    AnygraspConfig,
    AnygraspTask,
    ExpertPolicy,
    ScriptedExpert,
    WristConfig,
    cpu_config,
    evaluate,
    goal_features,
)
from controller.grasps import filter_by_hold, generate_grasps

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    c = filter_by_hold(generate_grasps("cube_large", 40, seed=2), seed=0)
    c.path = c.save(tmp_path_factory.mktemp("grasps") / "cube_large.npz")
    return c


def _policy() -> ExpertPolicy:
    cfg = dataclasses.replace(cpu_config(), actor_hidden=(32, 16), critic_hidden=(32,))
    ppo = PPO(313, 376, cfg)
    torch.nn.init.normal_(ppo.model.actor[-1].weight, std=0.1)  # a non-trivial policy for the round trip
    ppo.model.actor_norm.update(torch.randn(64, 313))
    return ExpertPolicy.from_actor_critic(ppo.model, AnygraspConfig())


def test_save_load_round_trip(tmp_path, cache):
    policy = _policy()
    policy.save(tmp_path / "pi")
    assert sorted(p.name for p in (tmp_path / "pi").iterdir()) == ["policy.json", "policy.safetensors"]
    loaded = ExpertPolicy.load(tmp_path / "pi")
    assert json.loads((tmp_path / "pi" / "policy.json").read_text())["object_name"] == "cube_large"
    task = AnygraspTask(AnygraspConfig(), cache, seed=0)
    task.reset()
    obs = task.world.history.flat()
    goal = goal_features(obs, *task.world.object_pose_in_hand(), *task.goal)
    np.testing.assert_allclose(loaded.act(obs, goal), policy.act(obs, goal), atol=1e-6)
    assert policy.act(obs, goal).shape == (16,)
    assert policy.act(np.stack([obs] * 3), np.stack([goal] * 3)).shape == (3, 16)
    assert loaded.task_config() == policy.task_config()


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="policy.json"):
        ExpertPolicy.load(tmp_path)


def test_scripted_expert_holds_palm_up(cache):
    cfg = AnygraspConfig(episode_len_s=3.0, domain_randomization=False,
                         wrist=WristConfig(orientation="palm_up", moving=False))
    result = evaluate(ScriptedExpert("cube_large"), n_episodes=3, seed=0, cache=cache, cfg=cfg)
    assert result["mean_hold_duration_s"] >= 2.5
    assert set(result) >= {"goal_success_rate", "mean_hold_duration_s", "goals_per_episode"}
    assert 0.0 <= result["goal_success_rate"] <= 1.0


def test_cli_train_then_eval(tmp_path, cache, capsys):
    from teleop_app.commands import expert

    parser = argparse.ArgumentParser()
    expert.add_arguments(parser)
    small = ["--set", "ppo.n_envs=2", "--set", "ppo.rollout_steps=4", "--set", "ppo.minibatch_size=8",
             "--set", "ppo.actor_hidden=[16]", "--set", "ppo.critic_hidden=[16]", "--set", "task.episode_len_s=0.5"]
    out = tmp_path / "run"
    args = parser.parse_args(["train", "--iterations", "2", "--out", str(out), "--grasps", str(cache.path),
                              "--eval-episodes", "1", "--style", "slow", "--json", *small])
    assert expert.main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["iterations"] == 2 and (out / "curve.csv").is_file() and (out / "policy.safetensors").is_file()
    assert ExpertPolicy.load(out).config["style"] == "slow"
    args = parser.parse_args(["eval", "--policy", str(out), "--episodes", "1", "--grasps", str(cache.path), "--json"])
    assert expert.main(args) == 0
    assert "goal_success_rate" in json.loads(capsys.readouterr().out)
    args = parser.parse_args(["train", "--out", str(out), "--grasps", str(cache.path), "--set", "ppo.nope=1"])
    assert expert.main(args) == 2
