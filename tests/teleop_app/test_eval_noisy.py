"""The noisy-expert evaluation runs raw and assisted episodes with shared seeds and reports durations and a ratio."""
import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from controller.grasps import generate_grasps
from controller.model import GuidanceSettings
from helpers import save_toy_checkpoint
from teleop_app.evaluation.noisy import NoisyEvalConfig, run_noisy_eval
from teleop_app.evaluation.records import ratio_ci

GUIDANCE_KEYS = {f.name for f in dataclasses.fields(GuidanceSettings)}


def _split(kw: dict) -> tuple[dict, dict]:
    """(the GuidanceSettings fields of kw, the rest)."""
    return {k: v for k, v in kw.items() if k in GUIDANCE_KEYS}, {k: v for k, v in kw.items() if k not in GUIDANCE_KEYS}


def noisy_config(**kw) -> NoisyEvalConfig:
    """NoisyEvalConfig with the guidance fields of kw in its `guidance`."""
    guidance, rest = _split(kw)
    return NoisyEvalConfig(guidance=GuidanceSettings(**guidance), **rest)


def fk_settings(**overrides):
    """RolloutSettings with the paper's FK offset and no filter or squeeze (the switches' tests start from it)."""
    from teleop_app.evaluation.anygrasp_trial import RolloutSettings

    guidance, rest = _split(overrides)
    return RolloutSettings(guidance=GuidanceSettings(**{"ddim_steps": 2, "command_motion": "fk", "command_filter": 0.0,
                                                        "command_squeeze": 0.0, **guidance}), **rest)


def test_noisy_eval_small(tmp_path):
    save_toy_checkpoint(tmp_path / "ckpt")
    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    cfg = noisy_config(episodes=2, episode_len_s=1.0, workers=1, guidance_strengths=(0.05,),
                          checkpoint=str(tmp_path / "ckpt"), grasp_cache_dir=str(tmp_path / "grasps"), ddim_steps=4)
    result = run_noisy_eval(cfg, progress=False)
    assert len(result["episodes"]) == 10  # noisy, expert, hold, filtered raw + assisted, 2 episodes each
    assert set(result["references"]) == {"expert", "noisy", "hold", "filtered"}
    g = result["config"]["guidance"]  # the full guidance settings of the run
    assert (g["command_motion"], g["command_filter"], g["command_squeeze"]) == ("inverse_dynamics", 0.8, 0.75)  # the chosen guidance target
    for ref in result["references"].values():
        assert set(ref) >= {"duration_s", "median_duration_s", "goals_per_episode"}
    assert np.isclose(result["references"]["noisy"]["duration_s"], result["raw_duration_s"])
    assert result["assisted_goals_per_episode"] == result["per_alpha"]["0.05"]["goals_per_episode"]
    assert result["ratio_ci95"] == result["per_alpha"]["0.05"]["ratio_ci95"]
    assert np.isclose(result["vs_hold"], result["assisted_duration_s"] / result["references"]["hold"]["duration_s"])
    assert 0 < result["raw_duration_s"] <= 1.0 + 1e-9
    assert 0 < result["assisted_duration_s"] <= 1.0 + 1e-9
    assert np.isclose(result["ratio"], result["assisted_duration_s"] / result["raw_duration_s"])
    assisted = [r for r in result["episodes"] if r["alpha"] is not None]
    assert all(r["correction_m"] >= 0 for r in assisted)
    assert all(r["id_error_m"] > 0 and r["sampled_motion_m"] > 0 for r in assisted)  # measured every step
    assert all(r["id_error_m"] == 0 for r in result["episodes"] if r["alpha"] is None)
    lo, hi = result["per_alpha"]["0.05"]["ratio_ci95"]
    assert lo <= result["ratio"] * (1 + 1e-9) and hi >= result["ratio"] * (1 - 1e-9)
    import hashlib  # the result names the grasp cache its episodes started from
    digest = hashlib.sha256((tmp_path / "grasps" / "cube_large.npz").read_bytes()).hexdigest()[:16]
    assert result["grasp_caches"] == {"cube_large": digest}


def test_hold_reference_keeps_the_targets_and_headline_alpha_is_the_one_asked_for(tmp_path):
    from teleop_app.evaluation.suboptimal import HoldStill

    current = np.linspace(0.0, 0.5, 16)
    assert np.array_equal(HoldStill().act(np.zeros(288), np.zeros(25), current), current)
    save_toy_checkpoint(tmp_path / "ckpt")
    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    cfg = noisy_config(episodes=1, episode_len_s=0.5, workers=1, guidance_strengths=(0.0, 0.05),
                          headline_alpha=0.0, references=("hold",), checkpoint=str(tmp_path / "ckpt"),
                          grasp_cache_dir=str(tmp_path / "grasps"), ddim_steps=2)
    result = run_noisy_eval(cfg, progress=False)
    assert result["best_guidance_strength"] == 0.0
    assert result["headline_alpha_chosen_on"] == "other seeds"
    assert set(result["references"]) == {"noisy", "hold"}
    with pytest.raises(ValueError, match="headline_alpha"):
        run_noisy_eval(NoisyEvalConfig(guidance_strengths=(0.05,), headline_alpha=0.1), progress=False)


def test_references_only_run_without_an_alpha_from_the_command_line(tmp_path, capsys):
    """`guidance_strengths=[]`: only the raw references run (a physics or expert check), the headline is None."""
    from teleop_app.commands.eval import main_noisy

    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    args = SimpleNamespace(set=["episodes=2", "episode_len_s=0.5", "workers=1", "guidance_strengths=[]",
                                'references=["expert","hold"]', f"grasp_cache_dir={tmp_path / 'grasps'}"],
                           json=False, out=str(tmp_path / "refs.json"), engine=None, address=None)
    assert main_noisy(args) == 0
    printed = capsys.readouterr().out
    assert "hold" in printed and "DexGen" not in printed and "headline" not in printed
    import json

    result = json.loads((tmp_path / "refs.json").read_text())
    assert set(result["references"]) == {"noisy", "expert", "hold"}
    assert result["per_alpha"] == {} and result["ratio"] is None and result["best_guidance_strength"] is None
    assert {r["condition"] for r in result["episodes"]} == {"noisy", "expert", "hold"}


def test_precision_reaches_the_policy_and_int8_is_refused_where_it_has_no_gradients(tmp_path):
    import teleop_app.evaluation.noisy as noisy

    save_toy_checkpoint(tmp_path / "ckpt")
    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    cfg = NoisyEvalConfig(episodes=1, episode_len_s=0.3, guidance_strengths=(0.05,), references=(),
                          **vars(fk_settings(precision="int8", checkpoint=str(tmp_path / "ckpt"), workers=1,
                                             grasp_cache_dir=str(tmp_path / "grasps"))))
    noisy.init_worker(cfg)  # what each worker process runs first
    try:
        assert noisy.WORKER.value["policy"].precision == "int8"
        row = noisy.run_episode(0, 0.05)
        assert row["condition"] == "assisted" and row["sampled_motion_m"] > 0
    finally:
        noisy.WORKER.clear()
    assert run_noisy_eval(cfg, progress=False)["config"]["guidance"]["precision"] == "int8"
    with pytest.raises(ValueError, match="int8"):  # the chosen target needs gradients through the policy
        run_noisy_eval(noisy_config(precision="int8"), progress=False)
    with pytest.raises(ValueError, match="precision"):
        run_noisy_eval(noisy_config(precision="fp8"), progress=False)


def test_ratio_ci_brackets_the_ratio_and_narrows_with_episodes():
    rng = np.random.default_rng(1)
    raw = rng.exponential(3.0, size=400)
    assisted = raw * 3.0 + rng.exponential(1.0, size=400)
    lo20, hi20 = ratio_ci(assisted[:20], raw[:20])
    lo400, hi400 = ratio_ci(assisted, raw)
    assert lo400 < assisted.mean() / raw.mean() < hi400
    assert hi400 - lo400 < hi20 - lo20
    with pytest.raises(ValueError):
        ratio_ci(assisted[:5], raw[:6])


def test_prior_diagnostics_follow_a_perfect_command_closer_as_alpha_grows(tmp_path):
    """Guided by each row's own recorded Δx, the sample lands nearer to it at large α than the prior alone."""
    from controller.data.shards import build_manifest, shard_name, write_shard
    from helpers import fake_rows
    from teleop_app.evaluation.prior import DiagnosticsConfig, run_diagnostics

    save_toy_checkpoint(tmp_path / "ckpt")
    (tmp_path / "d").mkdir()
    rows = fake_rows(64, 0)
    rows["keypoint_offsets"] = np.random.default_rng(0).normal(0, 0.5, rows["keypoint_offsets"].shape).astype(np.float32)
    write_shard(tmp_path / "d" / shard_name("t", 0, 0), rows, {})
    build_manifest(tmp_path / "d", "t")
    out = run_diagnostics(DiagnosticsConfig(data=str(tmp_path / "d"), checkpoint=str(tmp_path / "ckpt"), rows=32,
                                            guidance_strengths=(0.0, 5.0), ddim_steps=4, batch=16))
    assert out["rows"] == 32 and out["data_motion_mm"] > 0
    assert out["per_alpha"]["5.0"]["to_command_mm"] < 0.5 * out["per_alpha"]["0.0"]["to_command_mm"]
    assert "expert_closed_loop" not in out
    # The inverse dynamics on the clean expert's own closed-loop motion (toy weights: only shapes and counts).
    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    out = run_diagnostics(DiagnosticsConfig(data=str(tmp_path / "d"), checkpoint=str(tmp_path / "ckpt"), rows=16,
                                            guidance_strengths=(0.0,), ddim_steps=2, batch=16, expert_episodes=1,
                                            episode_len_s=0.5, grasp_cache_dir=str(tmp_path / "grasps")))
    loop = out["expert_closed_loop"]
    assert 0 < loop["steps"] <= 5 and loop["q_error_rad"] > 0 and loop["realized_motion_mm"] >= 0


def test_command_step_limit_guides_by_what_the_hand_would_execute(tmp_path):
    """With command_step_limit_rad the guidance target is FK of the command clipped to the step the raw hand takes."""
    from controller.experts.anygrasp_env import AnygraspTask
    from controller.experts.loading import grasp_cache, task_config
    from controller.model import command_keypoint_offsets
    from teleop_app.evaluation.anygrasp_trial import run_trial

    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    task = AnygraspTask(task_config("cube_large", 0.3, False, "palm_up", 0),
                        grasp_cache("cube_large", tmp_path / "grasps", 0), seed=0)

    class Far:  # commands every joint 1 rad past its current target
        def act(self, obs, goal, current):
            return current + 1.0

    class Spy:  # records the guidance target, returns the current targets
        config = SimpleNamespace(horizon=2)  # the policy's T, which the command motion reads

        def __init__(self):
            self.seen = []

        def act(self, obs, mode, dx_in, guidance_strength, ddim_steps):
            world = task.world
            self.seen.append((dx_in, world.hand_target.copy(), world.keypoints()))
            return world.hand_target.copy(), np.zeros((2, 8, 3))

    for limit in (False, True):
        spy = Spy()
        run_trial(task, Far(), spy, 0.1, fk_settings(command_step_limit_rad=0.1 if limit else 0.0), max_steps=2)
        dx_in, target, kp = spy.seen[0]
        q = np.clip(target + 1.0, target - 0.1, target + 0.1) if limit else target + 1.0
        assert np.allclose(dx_in, command_keypoint_offsets(q, kp))
    # measured from FK of the targets: a command equal to the current targets asks for no motion at all
    class Stay:
        def act(self, obs, goal, current):
            return current.copy()

    for reference, still in (("keypoints", False), ("targets", True)):
        spy = Spy()
        run_trial(task, Stay(), spy, 0.1, fk_settings(command_reference=reference), max_steps=2)
        assert np.allclose(spy.seen[0][0], 0.0, atol=1e-9) == still  # the squeezed grasp: targets past the keypoints
    with pytest.raises(ValueError, match="command_reference"):
        run_trial(task, Stay(), spy, 0.1, fk_settings(command_reference="elsewhere"), max_steps=1)


def test_command_filter_and_max_offset_shape_the_guidance_target(tmp_path):
    """command_filter: the guidance target follows an exponential filter of the command, started from the targets
    the hand holds (not from the first, noisy, command); command_max_offset_m: each keypoint offset is at most that long, its direction kept."""
    from controller.experts.anygrasp_env import AnygraspTask
    from controller.experts.loading import grasp_cache, task_config
    from controller.model import command_keypoint_offsets
    from controller.model.guidance import clip_offsets
    from teleop_app.evaluation.anygrasp_trial import run_trial

    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    task = AnygraspTask(task_config("cube_large", 0.3, False, "palm_up", 0),
                        grasp_cache("cube_large", tmp_path / "grasps", 0), seed=0)

    class Alternate:  # +0.3 rad, then -0.3 rad, ... around fixed targets
        def __init__(self):
            self.k, self.base = 0, None

        def act(self, obs, goal, current):
            self.base = current.copy() if self.base is None else self.base
            self.k += 1
            return self.base + (0.3 if self.k % 2 else -0.3)

    class Spy:
        config = SimpleNamespace(horizon=2)

        def __init__(self):
            self.seen = []

        def act(self, obs, mode, dx_in, guidance_strength, ddim_steps):
            self.seen.append((dx_in, task.world.keypoints()))
            return task.world.hand_target.copy(), np.zeros((2, 8, 3))

    spy, expert = Spy(), Alternate()
    run_trial(task, expert, spy, 0.1, fk_settings(command_filter=0.5), max_steps=2)
    base = expert.base  # the targets the hand held at the reset (the Spy keeps them)
    first = 0.5 * base + 0.5 * (base + 0.3)
    second = 0.5 * first + 0.5 * (base - 0.3)
    assert np.allclose(spy.seen[0][0], command_keypoint_offsets(first, spy.seen[0][1]))
    assert np.allclose(spy.seen[1][0], command_keypoint_offsets(second, spy.seen[1][1]))
    with pytest.raises(ValueError, match="command_filter"):
        run_trial(task, expert, spy, 0.1, fk_settings(command_filter=1.0), max_steps=1)

    dx = np.array([[[0.03, 0.04, 0.0], [0.001, 0.0, 0.0]]])
    out = clip_offsets(dx, 0.005)
    assert np.allclose(np.linalg.norm(out[0, 0]), 0.005) and np.allclose(out[0, 0] / 0.005, [0.6, 0.8, 0.0])
    assert np.allclose(out[0, 1], dx[0, 1])  # shorter than the bound: unchanged
    spy = Spy()
    run_trial(task, Alternate(), spy, 0.1, fk_settings(command_max_offset_m=0.002), max_steps=1)
    assert np.linalg.norm(spy.seen[0][0], axis=-1).max() <= 0.002 + 1e-12
    # command_max_intent_m: the standing gap FK(targets) - keypoints stays whole, only the intent is bounded.
    spy, alt = Spy(), Alternate()
    run_trial(task, alt, spy, 0.1, fk_settings(command_max_intent_m=0.002), max_steps=1)
    dx_in, kp = spy.seen[0]
    squeeze = command_keypoint_offsets(alt.base, kp)  # alt.base: the targets applied at that step
    assert np.linalg.norm(squeeze, axis=-1).max() > 0.002  # the squeezed grasp: a gap longer than the bound
    assert np.linalg.norm(dx_in - squeeze, axis=-1).max() <= 0.002 + 1e-12


def test_the_filtered_reference_runs_the_filter_on_the_raw_command(tmp_path):
    from controller.experts.anygrasp_env import AnygraspTask
    from controller.experts.loading import grasp_cache, task_config
    from teleop_app.evaluation.anygrasp_trial import run_trial

    save_toy_checkpoint(tmp_path / "ckpt")
    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    common = dict(episodes=2, episode_len_s=2.0, workers=1, guidance_strengths=(0.05,), ddim_steps=2,
                  references=("noisy", "filtered"), checkpoint=str(tmp_path / "ckpt"),
                  grasp_cache_dir=str(tmp_path / "grasps"))
    off = run_noisy_eval(noisy_config(command_filter=0.0, **common), progress=False)
    # Without a filter the filtered reference is the noisy command itself.
    assert off["references"]["filtered"] == off["references"]["noisy"]

    # With one, the raw targets sent are the filter's output, started from the targets the hand holds.
    task = AnygraspTask(task_config("cube_large", 0.3, False, "palm_up", 0),
                        grasp_cache("cube_large", tmp_path / "grasps", 0), seed=0)
    sent, step = [], task.step_targets
    task.step_targets = lambda q: (sent.append(np.array(q)), step(q))[1]
    held = []

    class Jump:  # always asks for the held targets + 0.2 rad
        def act(self, obs, goal, current):
            held.append(current.copy())
            return held[0] + 0.2

    run_trial(task, Jump(), None, None, fk_settings(command_filter=0.5), max_steps=2,
              filter_raw=True)
    assert np.allclose(sent[0], held[0] + 0.1) and np.allclose(sent[1], held[0] + 0.15)


def test_inverse_dynamics_command_motion_guides_by_the_policy_motion_plus_the_squeeze(tmp_path):
    """command_motion="inverse_dynamics": DexGen is guided by policy.motion_for_targets(obs, command) (the command
    clipped to the joint limits), plus command_squeeze × the standing gap FK(targets) − keypoints; mismatched
    switches are refused."""
    from controller.experts.anygrasp_env import AnygraspTask
    from controller.experts.loading import grasp_cache, task_config
    from controller.model import command_keypoint_offsets
    from controller.world import HAND_Q_UPPER
    from teleop_app.evaluation.anygrasp_trial import run_trial

    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    task = AnygraspTask(task_config("cube_large", 0.3, False, "palm_up", 0),
                        grasp_cache("cube_large", tmp_path / "grasps", 0), seed=0)
    motion = np.full((2, 8, 3), 0.001)

    class Over:  # asks past the upper joint limits
        def act(self, obs, goal, current):
            return HAND_Q_UPPER + 1.0

    class Spy:
        config = SimpleNamespace(horizon=2)

        def __init__(self):
            self.asked, self.seen = [], []

        def motion_for_targets(self, obs, q):
            self.asked.append(np.array(q))
            return motion

        def act(self, obs, mode, dx_in, guidance_strength, ddim_steps):
            self.seen.append((dx_in, task.world.keypoints(), task.world.hand_target.copy()))
            return task.world.hand_target.copy(), np.zeros((2, 8, 3))

    spy = Spy()
    run_trial(task, Over(), spy, 0.2, fk_settings(command_motion="inverse_dynamics"), max_steps=1)
    np.testing.assert_allclose(spy.asked[0], HAND_Q_UPPER)
    np.testing.assert_allclose(spy.seen[0][0], motion)
    spy = Spy()
    run_trial(task, Over(), spy, 0.2, fk_settings(command_motion="inverse_dynamics",
                                                      command_squeeze=0.5), max_steps=1)
    dx_in, kp, held = spy.seen[0]
    np.testing.assert_allclose(dx_in, motion + 0.5 * command_keypoint_offsets(held, kp))
    for bad in (dict(command_motion="joints"), dict(command_squeeze=0.5),
                dict(command_motion="inverse_dynamics", command_reference="targets")):
        with pytest.raises(ValueError, match="command_"):
            run_trial(task, Over(), spy, 0.2, fk_settings(**bad), max_steps=1)


def test_mode_and_guidance_settings_reach_the_policy(tmp_path):
    """RolloutSettings.mode is the mode the policy samples in; guidance_norm / command_horizon load into the policy;
    bad values are refused with the setting's name before any episode runs."""
    from controller.experts.anygrasp_env import AnygraspTask
    from controller.experts.loading import grasp_cache, task_config
    from teleop_app.evaluation.anygrasp_trial import rollout_policy, run_trial

    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    task = AnygraspTask(task_config("cube_large", 0.3, False, "palm_up", 0),
                        grasp_cache("cube_large", tmp_path / "grasps", 0), seed=0)

    class Stay:
        def act(self, obs, goal, current):
            return current.copy()

    class Spy:
        config = SimpleNamespace(horizon=2)

        def __init__(self):
            self.modes = []

        def act(self, obs, mode, dx_in, guidance_strength, ddim_steps):
            self.modes.append(mode)
            return task.world.hand_target.copy(), np.zeros((2, 8, 3))

    spy = Spy()
    run_trial(task, Stay(), spy, 0.1, fk_settings(mode="precision_rotation"), max_steps=2)
    assert spy.modes == ["precision_rotation", "precision_rotation"]
    for bad, name in ((dict(mode="fast"), "mode"), (dict(guidance_norm="l1"), "norm"),
                      (dict(command_horizon=-1), "command_horizon")):
        with pytest.raises(ValueError, match=name):
            run_trial(task, Stay(), spy, 0.1, fk_settings(**bad), max_steps=1)

    save_toy_checkpoint(tmp_path / "ckpt")
    policy = rollout_policy(fk_settings(checkpoint=str(tmp_path / "ckpt"), guidance_norm="unit", command_horizon=1), 0)
    assert (policy.guidance_norm, policy.command_horizon) == ("unit", 1)
    with pytest.raises(ValueError, match="command horizon"):  # the toy checkpoint predicts T = 2 steps
        rollout_policy(fk_settings(checkpoint=str(tmp_path / "ckpt"), command_horizon=3), 0)


def test_a_bad_checkpoint_ends_the_run_at_once_with_its_reason(tmp_path):
    """`dexgen eval noisy --set guidance.checkpoint=/nonexistent` used to respawn its pool workers forever (a
    traceback each): it is checked before any worker starts, and exits 2 with one line saying why."""
    import os
    import subprocess
    import sys
    import time
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(repo)}
    for setting, reason in (("guidance.checkpoint=/nonexistent", "checkpoint '/nonexistent': no checkpoint.json"),
                            ("checkpoint=/nonexistent", "unknown config key 'checkpoint'"),
                            ("guidance.command_filter=1.5", "command_filter must be in [0, 1)")):
        t0 = time.monotonic()
        out = subprocess.run([sys.executable, "-m", "teleop_app.cli", "eval", "noisy", "--json", "--set", setting,
                              "--set", "workers=2"], capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
        took = time.monotonic() - t0
        lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
        assert out.returncode == 2 and lines == [f"dexgen eval noisy: {lines[0].split(': ', 1)[1]}"], out.stderr
        assert reason in lines[0] and "Traceback" not in out.stderr and not out.stdout
        assert took < 60, took  # a few seconds of imports, not a pool respawning workers


def test_a_worker_that_cannot_start_ends_the_pool_with_its_reason(tmp_path):
    """Past the checks (here skipped on purpose), a worker whose set-up raises ends the run with WorkerStartError
    naming why, instead of the pool starting a new worker for ever."""
    import time

    from teleop_app.evaluation import noisy
    from teleop_app.evaluation.pool import WorkerStartError, run_pool

    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    cfg = noisy_config(episodes=1, checkpoint=str(tmp_path / "missing"), grasp_cache_dir=str(tmp_path / "grasps"))
    t0 = time.monotonic()
    with pytest.raises(WorkerStartError, match="a worker could not start: ValueError: no checkpoint.json"):
        run_pool(noisy.init_worker, (cfg,), noisy.run_job, [(0, None, "noisy"), (0, 0.2, "assisted")], 2,
                 "test", progress=False)
    assert time.monotonic() - t0 < 60


def test_the_yardstick_randomization_is_set_from_the_command_line(tmp_path, capsys):
    """`--set 'task=["randomization.action_noise_std=0.005"]'` reaches every episode's task; a wrong key is refused
    before any episode runs."""
    from teleop_app.commands.eval import main_noisy
    from teleop_app.evaluation.noisy import _task_config

    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    common = ["episodes=1", "episode_len_s=0.3", "workers=1", "guidance_strengths=[]", 'references=["hold"]',
              f"grasp_cache_dir={tmp_path / 'grasps'}"]
    args = SimpleNamespace(set=common + ['task=["randomization.action_noise_std=0.005"]'], json=False,
                           out=str(tmp_path / "r.json"), engine=None, address=None)
    assert main_noisy(args) == 0
    import json

    cfg = json.loads((tmp_path / "r.json").read_text())["config"]
    assert cfg["task"] == ["randomization.action_noise_std=0.005"]
    task_cfg = _task_config(NoisyEvalConfig(task=tuple(cfg["task"])), 3)
    assert task_cfg.randomization.action_noise_std == 0.005 and task_cfg.domain_randomization
    assert _task_config(NoisyEvalConfig(), 3).randomization.action_noise_std == 0.05  # the default stays
    with pytest.raises(ValueError, match="task override.*nosuch"):
        run_noisy_eval(NoisyEvalConfig(task=("randomization.nosuch=1",), episodes=1, workers=1), progress=False)
