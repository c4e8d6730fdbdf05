"""`dexgen eval sim`: the sweep runs end to end into a CSV and a PNG, the slow expert at a = 0 holds the targets,
seeds make runs identical, and a bad object name is a clear error."""
import csv

import numpy as np
import pytest

from controller.experts.anygrasp_env import LAST_HAND_TARGET
from controller.experts.loading import grasp_cache, load_expert, task_config
from controller.grasps import generate_grasps
from controller.model import GuidanceSettings
from helpers import save_toy_checkpoint
from teleop_app.cli import main as cli_main
from teleop_app.evaluation import sim
from teleop_app.evaluation.anygrasp_trial import RolloutSettings, run_trial
from teleop_app.evaluation.sim import SimEvalConfig, run_sim_eval
from teleop_app.evaluation.suboptimal import SlowExpert

OBJECTS = ("cube_large", "cube_medium")  # one training, one held-out object


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    root = tmp_path_factory.mktemp("evalsim")
    save_toy_checkpoint(root / "ckpt")
    for name in OBJECTS:
        generate_grasps(name, 12, seed=0).save(root / "grasps" / f"{name}.npz")
    return root


def tiny_config(assets, **changes) -> SimEvalConfig:
    base = dict(objects=OBJECTS, noisy_levels=(0.2,), slow_levels=(0.5,), guidance_strengths=(0.0, 0.05),
                budget_s=1.0, workers=1, guidance=GuidanceSettings(ddim_steps=4, checkpoint=str(assets / "ckpt")),
                grasp_cache_dir=str(assets / "grasps"))
    return SimEvalConfig(**{**base, **changes})


def test_tiny_sweep_writes_csv_and_png(assets, tmp_path):
    cfg = tiny_config(assets)
    result = run_sim_eval(cfg, tmp_path / "out", progress=False)
    with open(tmp_path / "out" / "eval_sim.csv") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == sim.CSV_FIELDS
    # kinds 2 x levels 1 x objects 2 x (raw + 2 alphas), + the expert and hold references per object
    assert len(rows) == 2 * 2 * 3 + 2 * 2
    refs = [r for r in rows if r["condition"] == "reference"]
    assert {(r["expert_kind"], r["object"]) for r in refs} == {(k, o) for k in ("expert", "hold")
                                                               for o in ("cube_large", "cube_medium")}
    assert set(result["references"]) == {"expert", "hold"}
    hold = {r["object"]: float(r["mean_duration_s"]) for r in refs if r["expert_kind"] == "hold"}
    dex = [r for r in result["rows"] if r["condition"] == "dexgen" and r["alpha"] == 0.05]
    assert np.isclose(result["per_alpha"]["0.05"]["vs_hold_geomean"],
                      np.exp(np.mean(np.log([r["mean_duration_s"] / hold[r["object"]] for r in dex]))))
    rows = [r for r in rows if r["condition"] != "reference"]
    keys = {(r["expert_kind"], float(r["a"]), r["condition"], r["alpha"], r["object"]) for r in rows}
    assert ("noisy", 0.2, "raw", "", "cube_large") in keys and ("slow", 0.5, "dexgen", "0.05", "cube_medium") in keys
    assert {r["split"] for r in rows if r["object"] == "cube_medium"} == {"held_out"}
    assert {r["split"] for r in rows if r["object"] == "cube_large"} == {"train"}
    for r in rows + refs:  # every setting spends exactly its budget
        assert np.isclose(float(r["sim_time_s"]), 1.0) and int(r["episodes"]) >= 1
        assert 0 < float(r["mean_duration_s"]) <= 1.0 + 1e-9 and float(r["goals_per_trial"]) >= 0
    # α = 0 ignores the command: one run per object, the same row for every kind and a
    prior = [r for r in result["rows"] if r["alpha"] == 0.0 and r["object"] == "cube_large"]
    assert len({(r["episodes"], r["mean_duration_s"], r["goals_per_trial"]) for r in prior}) == 1
    png = (tmp_path / "out" / "eval_sim.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert result["best_alpha"] == 0.05 and result["headline_ratio"] > 0
    assert (tmp_path / "out" / "eval_sim.json").is_file()
    assert set(result["grasp_caches"]) == {"cube_large", "cube_medium"} and all(result["grasp_caches"].values())


def test_slow_expert_at_zero_never_moves_targets(assets):
    from controller.experts.anygrasp_env import AnygraspTask

    name = "cube_large"
    task = AnygraspTask(task_config(name, 1.5, True, "random", 3), grasp_cache(name, assets / "grasps", 0), seed=3)
    slow = SlowExpert(load_expert("scripted", name), 0.0, np.random.default_rng(0))
    seen = []

    class Spy:
        def act(self, obs, goal, current):
            seen.append(task.world.hand_target)
            out = slow.act(obs, goal, current)
            assert np.array_equal(out, current)
            return out

    r = run_trial(task, Spy(), None, None, RolloutSettings(guidance=GuidanceSettings(ddim_steps=4)))
    assert r["steps"] >= 2 and len(seen) == r["steps"]
    assert all(np.array_equal(q, seen[0]) for q in seen)
    # a > 0 does move them
    moving = SlowExpert(load_expert("scripted", name), 1.0, np.random.default_rng(0))
    obs = task.world.history.flat()
    assert not np.array_equal(moving.act(obs, np.ones(25), obs[LAST_HAND_TARGET] + 0.3), obs[LAST_HAND_TARGET] + 0.3)


def test_seeds_make_runs_identical(assets):
    cfg = tiny_config(assets, objects=("cube_medium",), budget_s=1.5)
    sim.init_worker(cfg)
    try:
        runs = [sim.run_lane("cube_medium", kind, a, alpha, 0)
                for kind, a, alpha in (("noisy", 0.2, 0.05), ("slow", 0.5, None), ("noisy", 0.2, 0.05),
                                       ("slow", 0.5, None))]
    finally:
        sim.WORKER.clear()

    def strip(run):
        return [{k: v for k, v in t.items() if k != "wall_s"} for t in run["trials"]]

    assert strip(runs[0]) == strip(runs[2]) and strip(runs[1]) == strip(runs[3])
    assert sum(t["steps"] for t in runs[0]["trials"]) == 15


def test_bad_object_is_a_clear_error(assets, tmp_path, capsys):
    with pytest.raises(ValueError, match="unknown object 'teapot'"):
        sim.validate(tiny_config(assets, objects=("cube_large", "teapot")))
    assert cli_main(["eval", "sim", "--out", str(tmp_path / "o"), "--objects", "teapot"]) == 2
    assert "unknown object 'teapot'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
