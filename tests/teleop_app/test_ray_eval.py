"""Evaluations with engine "ray" (teleop_app.evaluation.pool.run_pool): the same episode records as the local
process pool for the same seeds, and a dead cluster address is a clear error that writes nothing."""

import subprocess
import sys
import time

import pytest

from controller.grasps import GraspGenConfig, generate_grasps
from controller.model import GuidanceSettings
from helpers import save_toy_checkpoint
from teleop_app.evaluation.noisy import NoisyEvalConfig, run_noisy_eval
from teleop_app.evaluation.operator_episodes import TasksEvalConfig
from teleop_app.evaluation.sim import SimEvalConfig, run_sim_eval
from teleop_app.evaluation.tasks import run_tasks_eval

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    root = tmp_path_factory.mktemp("rayeval")
    save_toy_checkpoint(root / "ckpt")
    generate_grasps("cube_large", 12, seed=0).save(root / "grasps" / "cube_large.npz")
    generate_grasps("ball", 30, GraspGenConfig(heuristic_fraction=0.1), seed=0, progress=False).save(
        root / "grasps" / "ball.npz")
    return root


def _without_wall(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


def test_noisy_eval_records_match_the_local_pool(ray_session, assets):
    common = dict(episodes=1, episode_len_s=0.5, workers=2, guidance_strengths=(0.05,), references=("noisy",),
                  grasp_cache_dir=str(assets / "grasps"),
                  guidance=GuidanceSettings(checkpoint=str(assets / "ckpt"), ddim_steps=2))
    local = run_noisy_eval(NoisyEvalConfig(**common), progress=False)
    on_ray = run_noisy_eval(NoisyEvalConfig(**common, engine="ray"), progress=False)
    assert len(local["episodes"]) == 2
    assert _without_wall(on_ray["episodes"]) == _without_wall(local["episodes"])
    assert on_ray["per_alpha"] == local["per_alpha"]


def test_sim_eval_rows_match_the_local_pool(ray_session, assets, tmp_path):
    common = dict(objects=("cube_large",), noisy_levels=(0.2,), slow_levels=(), guidance_strengths=(0.05,),
                  budget_s=0.6, workers=2, guidance=GuidanceSettings(checkpoint=str(assets / "ckpt"), ddim_steps=2),
                  grasp_cache_dir=str(assets / "grasps"))
    local = run_sim_eval(SimEvalConfig(**common), progress=False)
    on_ray = run_sim_eval(SimEvalConfig(**common, engine="ray"), progress=False)
    assert len(local["rows"]) >= 2
    assert _without_wall(on_ray["rows"]) == _without_wall(local["rows"])


def test_tasks_eval_episodes_match_the_local_pool(ray_session, assets, tmp_path):
    common = dict(tasks=("regrasp_ball",), trials=1, episode_s=0.6, hold_start_s=0.2, warmup_s=0.2, workers=2,
                  grasp_cache_dir=str(assets / "grasps"),
                  guidance=GuidanceSettings(ddim_steps=2, checkpoint=str(assets / "ckpt")))
    local = run_tasks_eval(TasksEvalConfig(**common), tmp_path / "local", progress=False)
    on_ray = run_tasks_eval(TasksEvalConfig(**common, engine="ray"), tmp_path / "ray", progress=False)
    assert len(local["episodes"]) == 2
    assert _without_wall(on_ray["episodes"]) == _without_wall(local["episodes"])
    assert on_ray["rows"] == local["rows"]


def test_an_unknown_engine_is_refused(assets):
    with pytest.raises(ValueError, match="engine must be one of"):
        run_noisy_eval(NoisyEvalConfig(engine="dask"), progress=False)


def test_eval_tasks_with_no_cluster_at_the_address_fails_fast_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "teleop_app.cli", "eval", "tasks", "--engine", "ray", "--address",
                           "127.0.0.1:9", "--out", str(out), "--tasks", "regrasp_ball", "--trials", "1",
                           "--set", f"grasp_cache_dir={tmp_path / 'grasps'}"],
                          capture_output=True, text=True, timeout=60)
    assert time.monotonic() - t0 < 30
    assert proc.returncode == 2, proc.stderr
    assert "no Ray cluster at address '127.0.0.1:9'" in proc.stderr
    assert not out.exists() and not (tmp_path / "grasps").exists()
