"""`dexgen eval diagnose NAME`: each diagnostic behind a figure of docs/dexgen-diagnostics.md runs at tiny settings,
and its figure moves the right way on a toy case (a looser goal draw gives hold still goals, a firmer squeeze
presses harder, a strong random force drops the object and spoils the MPC's prediction)."""
import json
import subprocess
import sys

import pytest

from teleop_app.evaluation.diagnostics import (
    DIAGNOSTICS,
    margin,
    module,
    mpc_screen,
    perturbations,
    prediction,
    squeeze,
)
from teleop_app.evaluation.diagnostics.episodes import PERTURBATIONS, Setup, episode_config

CALM = list(PERTURBATIONS["none"])  # every perturbation off (palm up, wrist still, no forces, no noise)
STRONG_FORCE = ["randomization.random_force_scales=[40.0]", "randomization.random_force_prob=1.0"]


def test_each_perturbation_switch_reaches_the_world_and_the_rest_stay_as_the_paper_has_them():
    from controller.experts.anygrasp_env import AnygraspTask
    from controller.experts.loading import grasp_cache

    s = Setup()
    cache = grasp_cache(s.object_name, s.grasp_cache_dir, 0)
    world = AnygraspTask(episode_config(s, 0, PERTURBATIONS["no_action_noise"]), cache).world
    dr = world.cfg.randomization
    assert dr.enabled and dr.action_noise_std == 0.0 and dr.random_force_scales == (1.0, 2.0)
    cfg = episode_config(s, 0, PERTURBATIONS["none"])
    assert cfg.wrist.orientation == "palm_up" and not cfg.wrist.moving
    assert cfg.randomization.random_force_scales == (0.0,) and cfg.randomization.joint_obs_noise_white_std == 0.0
    assert episode_config(s, 0).randomization.action_noise_std == 0.05  # the default is the paper's table


def test_perturbations_a_strong_force_drops_what_a_calm_task_holds():
    cfg = perturbations.Config(seed=0, episodes=2, episode_len_s=2.0, controllers=("hold",), conditions=(),
                               extra={"calm": CALM, "strong_force": CALM + STRONG_FORCE + ["validate_start_s=0"]})
    r = perturbations.run(cfg)["results"]["hold"]
    assert r["calm"]["drop_rate"] == 0.0 and r["calm"]["mean_hold_s"] == pytest.approx(2.0)
    assert r["strong_force"]["drop_rate"] == 1.0 and r["strong_force"]["mean_hold_s"] < 2.0


def test_perturbations_observation_noise_cannot_move_hold_still_and_the_largest_effect_is_named():
    cfg = perturbations.Config(seed=3, episodes=1, episode_len_s=1.0, controllers=("hold",),
                               conditions=("all", "no_obs_noise"))
    out = perturbations.run(cfg)
    r = out["results"]["hold"]
    assert r["all"] == r["no_obs_noise"]  # hold still reads no observation; the world's draws stay in step
    assert out["largest_effect"]["hold"] is None  # no switch lowered the drop rate
    with pytest.raises(ValueError, match="nosuch"):
        perturbations.run(perturbations.Config(conditions=("nosuch",)))
    with pytest.raises(ValueError, match="'bad'"):
        perturbations.run(perturbations.Config(conditions=(), extra={"bad": ["randomization.no_such=1"]}))


def test_margin_a_goal_met_at_the_draw_is_refused_only_with_a_margin():
    r = margin.run(margin.Config(seed=100, episodes=8, episode_len_s=0.2, margins=(0.0, 2.0),
                                 controllers=("hold",)))["margins"]
    assert r["2.0"]["first_goal"]["first_goal_met_at_draw"] == 0.0
    assert r["0.0"]["first_goal"]["first_goal_met_at_draw"] > 0.2  # the old draw: goals where the hand already is
    assert r["0.0"]["hold"]["goals_per_episode"] > r["2.0"]["hold"]["goals_per_episode"] == 0.0
    assert r["2.0"]["first_goal"]["pos_mm_median"] > r["0.0"]["first_goal"]["pos_mm_median"]


def test_squeeze_presses_harder():
    r = squeeze.run(squeeze.Config(seed=1000, episodes=1, episode_len_s=1.0, squeeze_rad=(0.0, 0.2)))["squeeze"]
    assert r["0.2"]["mean_grip_rad"] > r["0.0"]["mean_grip_rad"] + 0.2


def test_mpc_screen_runs_variants_beside_hold_still_and_names_a_bad_one():
    cfg = mpc_screen.Config(seed=1000, episodes=1, episode_len_s=0.3, mpc=("rollouts=4", "horizon_steps=1"),
                            variants={"no_grip": ["w_grip=0"], "shipped": []})
    r = mpc_screen.run(cfg)
    assert set(r["variants"]) == {"no_grip", "shipped"} and r["variants"]["shipped"]["plan_ms_median"] > 0
    assert r["hold"]["plan_ms_median"] is None and r["hold"]["episodes"] == 1
    with pytest.raises(ValueError, match="'typo'"):
        mpc_screen.run(mpc_screen.Config(variants={"typo": ["w_gripp=0"]}))


def test_prediction_error_is_small_without_randomization_and_large_under_a_strong_force():
    cfg = prediction.Config(seed=0, episodes=1, episode_len_s=1.0,
                            conditions={"no_dr": ["domain_randomization=false"] + CALM,
                                        "strong_force": CALM + STRONG_FORCE + ["validate_start_s=0"]})
    r = prediction.run(cfg)["conditions"]
    assert r["no_dr"]["error_mm_median"] < 1.0 and r["no_dr"]["predictions"] == 10
    assert r["strong_force"]["error_mm_median"] > 5 * r["no_dr"]["error_mm_median"]


def test_the_cli_prints_json_and_a_bad_setting_exits_2():
    run = [sys.executable, "-m", "teleop_app.cli", "--log-level", "WARNING", "eval", "diagnose", "squeeze", "--json",
           "--set", "episodes=1", "--set", "episode_len_s=0.3", "--set", "squeeze_rad=[0.1]"]
    out = subprocess.run(run, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["squeeze"]["0.1"]["episodes"] == 1
    bad = subprocess.run(run[:-2] + ["--set", "workers=1"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "workers" in bad.stderr
    assert set(DIAGNOSTICS) == {"margin", "perturbations", "squeeze", "mpc-screen", "prediction"}
    assert all(callable(module(n).run) and callable(module(n).format_text) for n in DIAGNOSTICS)


def test_bench_mpc_physics_rolls_out_each_option_against_the_shipped_one():
    from teleop_app.benchmarks import UsageError
    from teleop_app.benchmarks.mpc_physics import Config, run

    r = run(Config(states=1, repeats=1, rollouts=2, variants={"dt_4ms": ["timestep=0.004"],
                                                              "pyramidal": ["cone=pyramidal"]}))
    v = r["variants"]
    assert v["shipped"]["physics_steps"] == 100 and v["dt_4ms"]["physics_steps"] == 50
    assert v["shipped"]["object_deviation_mm_median"] == 0.0 and v["pyramidal"]["object_deviation_mm_median"] > 0
    assert r["ok"] and all(x["ms_per_rollout_p50"] > 0 for x in v.values())
    with pytest.raises(UsageError, match="no_such"):
        run(Config(states=1, variants={"x": ["no_such=1"]}))


def test_task_overrides_apply_to_every_episode_of_any_diagnostic():
    s = Setup(task=("randomization.action_noise_std=0.005",))
    assert episode_config(s, 3, PERTURBATIONS["palm_up"]).randomization.action_noise_std == 0.005
    assert episode_config(s, 3, PERTURBATIONS["palm_up"]).wrist.orientation == "palm_up"
    with pytest.raises(ValueError, match="no_such"):
        squeeze.run(squeeze.Config(task=("no_such=1",)))
