"""`dexgen eval compare`: two eval noisy results paired episode by episode."""
import json
import subprocess
import sys

import pytest

from teleop_app.evaluation.compare import Condition, compare_results, load_result


def _result(holds, goals, alpha=0.2, seed=0, refs=None, **config):
    episodes = [{"episode": i, "condition": "assisted", "alpha": alpha, "duration_s": h, "goals": g}
                for i, (h, g) in enumerate(zip(holds, goals))]
    for name, hs in (refs or {}).items():
        episodes += [{"episode": i, "condition": name, "alpha": None, "duration_s": h, "goals": 0}
                     for i, h in enumerate(hs)]
    cfg = {"seed": seed, "object_name": "cube_large", "noise_rad": 0.3, "episode_len_s": 60.0,
           "wrist_orientation": "random", "domain_randomization": True, "expert": "scripted", **config}
    return {"config": cfg, "episodes": episodes, "best_guidance_strength": alpha}


def test_paired_differences_of_hold_and_goals():
    a = _result([10.0, 20.0, 30.0, 5.0], [0, 1, 0, 0], refs={"hold": [1.0, 2.0, 3.0, 4.0]})
    b = _result([12.0, 20.0, 27.0, 9.0], [1, 1, 1, 0], alpha=0.5)
    out = compare_results(a, b)
    assert (out["a"], out["b"], out["episodes"]) == ("assisted@0.2", "assisted@0.5", 4)
    assert out["hold_s"]["diff"] == pytest.approx((2 + 0 - 3 + 4) / 4)
    assert out["goals"]["diff"] == pytest.approx(0.5)
    assert (out["b_longer"], out["b_shorter"], out["ties"]) == (2, 1, 1)
    lo, hi = out["goals"]["ci95"]
    assert lo <= 0.5 <= hi
    vs_hold = compare_results(a, b, Condition.parse("hold"), Condition.parse("assisted@0.5"))
    assert vs_hold["a"] == "hold" and vs_hold["hold_s"]["a"] == pytest.approx(2.5)


def test_only_shared_episodes_of_the_same_task_are_paired():
    a = _result([10.0, 20.0, 30.0], [0, 1, 0])
    b = _result([1.0, 2.0], [0, 0])
    assert compare_results(a, b)["episodes"] == 2
    with pytest.raises(ValueError, match="seed"):
        compare_results(a, _result([1.0], [0], seed=100))
    with pytest.raises(ValueError, match="noise_rad"):
        compare_results(a, _result([1.0], [0], noise_rad=0.1))
    quiet = _result([1.0], [0], task=["randomization.action_noise_std=0.005"])
    with pytest.raises(ValueError, match="task"):
        compare_results(a, quiet)
    assert compare_results(a, _result([1.0], [0], task=[]))["episodes"] == 1  # none given = none
    with pytest.raises(ValueError, match="no assisted@0.3"):
        compare_results(a, b, Condition.parse("0.3"))
    with pytest.raises(ValueError, match="condition"):
        Condition.parse("assisted@fast")


def test_cli_prints_the_comparison_and_refuses_bad_files(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps(_result([10.0, 20.0], [0, 1])))
    (tmp_path / "b.json").write_text(json.dumps(_result([14.0, 22.0], [1, 1])))
    (tmp_path / "bad.json").write_text("{not json")
    run = [sys.executable, "-m", "teleop_app.cli", "eval", "compare"]
    done = subprocess.run(run + [str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["hold_s"]["diff"] == pytest.approx(3.0)
    for bad in ("bad.json", "missing.json"):
        done = subprocess.run(run + [str(tmp_path / "a.json"), str(tmp_path / bad)], capture_output=True, text=True,
                              timeout=120)
        assert done.returncode == 2 and "dexgen eval compare" in done.stderr
    with pytest.raises(ValueError, match="not a dexgen eval noisy"):
        (tmp_path / "list.json").write_text("[]")
        load_result(tmp_path / "list.json")


def test_results_on_other_grasp_caches_are_not_paired(tmp_path):
    """The same seeds on another grasp cache are other episodes: the digests in the results must agree."""
    from teleop_app.evaluation.records import grasp_cache_digests

    (tmp_path / "cube_large.npz").write_bytes(b"one cache")
    first = grasp_cache_digests(tmp_path, ["cube_large", "ball"])
    assert first["ball"] is None and len(first["cube_large"]) == 16
    (tmp_path / "cube_large.npz").write_bytes(b"a regenerated cache")
    second = grasp_cache_digests(tmp_path, ["cube_large"])
    assert second["cube_large"] != first["cube_large"]
    a = {**_result([10.0, 20.0], [0, 1]), "grasp_caches": first}
    b = {**_result([12.0, 21.0], [0, 1]), "grasp_caches": second}
    with pytest.raises(ValueError, match="grasp caches differ"):
        compare_results(a, b)
    assert compare_results(a, {**b, "grasp_caches": first})["episodes"] == 2
    assert compare_results(a, _result([1.0, 2.0], [0, 0]))["episodes"] == 2  # an older result without digests


def _tasks_result(ttfs, successes, seed=0, starts=None):
    """An `eval tasks` result: trials of two tasks in teleop+dexgen (and teleop, which is never paired here)."""
    episodes = []
    for i, (ttf, ok) in enumerate(zip(ttfs, successes)):
        task, trial = ("regrasp_ball", i // 2) if i % 2 == 0 else ("reorient_large_up", i // 2)
        for cond in ("teleop", "teleop+dexgen"):
            episodes.append({"task": task, "trial": trial, "condition": cond, "seed": seed * 1000 + i,
                             "start": (starts or {}).get(i, i), "target": 100 + i,
                             "ttf_norm": 0.0 if cond == "teleop" else ttf, "success": ok and cond != "teleop"})
    cfg = {"seed": seed, "episode_s": 8.0, "stage_s": 4.0, "hold_start_s": 1.0, "success_hold_s": 0.5,
           "warmup_s": 0.5, "domain_randomization": True, "operator": {"latency_s": 0.05}, "expert_gain": 0.5,
           "expert_max_step_rad": 0.1}
    return {"config": cfg, "episodes": episodes, "rows": []}


def test_eval_tasks_results_are_paired_trial_by_trial(tmp_path):
    from teleop_app.evaluation.compare import compare_tasks_results, is_tasks_result

    a = _tasks_result([0.5, 0.2, 1.0, 0.4], [False, False, True, False])
    b = _tasks_result([0.7, 0.2, 1.0, 0.9], [False, False, False, False])
    assert is_tasks_result(a) and not is_tasks_result(_result([1.0], [0]))
    out = compare_tasks_results(a, b)
    assert (out["trials"], out["successes"], out["tasks"]) == (4, [1, 0], ["regrasp_ball", "reorient_large_up"])
    assert out["ttf"]["diff"] == pytest.approx((0.2 + 0 + 0 + 0.5) / 4)
    assert (out["b_longer"], out["b_shorter"], out["ties"]) == (2, 0, 2)
    assert out["per_task"]["regrasp_ball"] == {"trials": 2, "successes": [1, 0], "ttf": [0.75, 0.85]}
    assert compare_tasks_results(a, b, "teleop")["ttf"]["diff"] == 0.0
    with pytest.raises(ValueError, match="seed"):
        compare_tasks_results(a, _tasks_result([0.5], [False], seed=1))
    with pytest.raises(ValueError, match="start/target"):  # same seeds, other grasp caches: not the same trials
        compare_tasks_results(a, _tasks_result([0.5, 0.2], [False, False], starts={1: 7}))
    # the CLI takes a run's folder or its eval_tasks.json, and refuses a noisy result beside a tasks one
    for name, result in (("A", a), ("B", b)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "eval_tasks.json").write_text(json.dumps(result))
    (tmp_path / "noisy.json").write_text(json.dumps(_result([10.0], [0])))
    run = [sys.executable, "-m", "teleop_app.cli", "eval", "compare"]
    done = subprocess.run(run + [str(tmp_path / "A"), str(tmp_path / "B" / "eval_tasks.json"), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["ttf"]["diff"] == pytest.approx(0.175)
    mixed = subprocess.run(run + [str(tmp_path / "A"), str(tmp_path / "noisy.json")], capture_output=True, text=True,
                           timeout=120)
    assert mixed.returncode == 2 and "eval noisy" in mixed.stderr
