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
