"""dexgen eval tasks, staged tool tasks (screwdriver, syringe): each stage's criterion on hand-made states, the
twist measure, the stage-target chain from a cache, the per-geom fingertip contacts, and a tiny end-to-end run of
each staged task writing the per-stage table."""
import json
import math

import numpy as np
import pytest

from controller.grasps import GraspGenConfig, generate_grasps
from controller.model import GuidanceSettings
from controller.world.transforms import axis_angle_to_quat
from teleop_app.evaluation.operator_episodes import TasksEvalConfig
from teleop_app.evaluation.staged import (
    STAGED_TASKS,
    align_success,
    screw_use_success,
    select_stage_grasps,
    syringe_use_success,
    tool_axes,
    tool_regrasp_success,
    tool_reorient_success,
    twist_about_x,
)
from teleop_app.evaluation.tasks import run_tasks_eval, validate

BASE = dict(pos_err_m=0.01, rot_err_rad=0.3, axis_err_rad=0.2, tip_contacts=3, palm_contact=False, tip_err_m=0.01,
            axis_world_err_rad=0.2, twist_rad=0.6, thumb_on_pad=True, barrel_tips=2)


def test_reorient_and_regrasp_criteria():
    assert tool_reorient_success(BASE)
    assert tool_reorient_success({**BASE, "rot_err_rad": 2.5})  # roll about the tool axis does not count
    assert not tool_reorient_success({**BASE, "axis_err_rad": 0.31})
    assert not tool_reorient_success({**BASE, "pos_err_m": 0.031})
    assert not tool_reorient_success({**BASE, "tip_contacts": 1})
    assert tool_reorient_success({**BASE, "tip_contacts": 0, "palm_contact": True})
    assert tool_regrasp_success(BASE)
    assert not tool_regrasp_success({**BASE, "pos_err_m": 0.016})
    assert not tool_regrasp_success({**BASE, "rot_err_rad": 0.51})
    assert not tool_regrasp_success({**BASE, "tip_contacts": 2})


def test_align_and_use_criteria():
    assert align_success(BASE)
    assert not align_success({**BASE, "tip_err_m": 0.021})
    assert not align_success({**BASE, "axis_world_err_rad": 0.36})
    assert not align_success({**BASE, "tip_contacts": 1})
    assert screw_use_success(BASE)
    assert screw_use_success({**BASE, "twist_rad": -0.55})  # either direction
    assert not screw_use_success({**BASE, "twist_rad": 0.45})
    assert not screw_use_success({**BASE, "tip_err_m": 0.03})  # turned but no longer aligned
    assert syringe_use_success(BASE)
    assert not syringe_use_success({**BASE, "thumb_on_pad": False})
    assert not syringe_use_success({**BASE, "barrel_tips": 1})


def test_twist_and_axes():
    q0 = axis_angle_to_quat(np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2]), 0.7)
    from controller.world.transforms import quat_multiply
    rolled = quat_multiply(q0, axis_angle_to_quat(np.array([1.0, 0, 0]), 0.8))  # 0.8 rad about the body x axis
    assert twist_about_x(q0, rolled) == pytest.approx(0.8, abs=1e-6)
    np.testing.assert_allclose(tool_axes(rolled), tool_axes(q0), atol=1e-9)  # roll keeps the axis
    swung = quat_multiply(q0, axis_angle_to_quat(np.array([0, 0, 1.0]), 0.8))  # about a perpendicular axis
    assert abs(twist_about_x(q0, swung)) < 1e-6
    assert math.acos(np.clip(tool_axes(q0) @ tool_axes(swung), -1, 1)) == pytest.approx(0.8, abs=1e-6)


@pytest.fixture(scope="module")
def caches(tmp_path_factory):
    d = tmp_path_factory.mktemp("grasps")
    for name, n in (("screwdriver", 400), ("syringe", 200)):  # small caches, but with a stage-target chain
        generate_grasps(name, n, GraspGenConfig(heuristic_fraction=0.1), seed=0, progress=False).save(d / f"{name}.npz")
    return d


def test_stage_targets_from_the_cache(caches):
    from controller.grasps import GraspCache
    from teleop_app.evaluation.staged import _angle

    for name in ("screwdriver", "syringe"):
        cache = GraspCache.load(caches / f"{name}.npz")
        picks = select_stage_grasps(STAGED_TASKS[name], cache, np.random.default_rng(0))
        ax = tool_axes(cache.object_quat)
        assert 0.5 <= _angle(ax[picks["start"]], ax[picks["reorient"]]) <= 1.0
        assert _angle(ax[picks["reorient"]], ax[picks["regrasp"]]) < 0.3
        if name == "syringe":
            assert picks["use"] == picks["regrasp"] and cache.contact_points[picks["use"], 3, 0] < -0.09
        else:
            assert 0.7 <= abs(twist_about_x(cache.object_quat[picks["regrasp"]], cache.object_quat[picks["use"]]))


def test_thumb_on_the_syringe_pad_is_seen():
    """tip_geom_contacts names the object geom each fingertip touches (the syringe's thumb pad is geom 3)."""
    from controller.world import World, WorldConfig
    from teleop_app.evaluation.staged import StageTarget, stage_snapshot, tip_geom_contacts

    world = World(WorldConfig(object_name="syringe", with_arm=False))
    world.step(0.05)
    # Put the pad right on the thumb tip: object x along the world x, pad centre at the tip.
    tip = world.data.geom_xpos[world.layout.fingertip_geoms[3]].copy()
    centre = tip + np.array([0.097 + 0.002 + 0.011, 0, 0])  # pad (x = -0.097) 1 mm into the tip sphere
    o = world.layout.object_qpos
    world.data.qpos[o:o + 7] = np.r_[centre, 1, 0, 0, 0]
    import mujoco
    mujoco.mj_forward(world.model, world.data)
    contacts = tip_geom_contacts(world)
    assert 3 in contacts[3]
    _, q = world.object_pose_in_hand()
    p, _ = world.object_pose_in_hand()
    s = stage_snapshot(world, STAGED_TASKS["syringe"], StageTarget(p, q))
    assert s["thumb_on_pad"] and s["pos_err_m"] < 1e-9


def test_tiny_staged_runs_write_the_per_stage_table(caches, tmp_path):
    cfg = TasksEvalConfig(tasks=("screwdriver", "syringe"), trials=1, stage_s=0.3, hold_start_s=0.1, warmup_s=0.1,
                          workers=1, grasp_cache_dir=str(caches), guidance=GuidanceSettings(ddim_steps=2))
    validate(cfg)
    out = tmp_path / "out"
    result = run_tasks_eval(cfg, out, progress=False)
    assert {p.name for p in out.iterdir()} == {"eval_staged.csv", "eval_staged.md", "eval_staged.json"}
    rows = result["rows"]
    assert [(r["task"], r["condition"], r["stage"]) for r in rows if r["task"] == "syringe"] == [
        ("syringe", c, s) for c in ("teleop", "teleop+dexgen") for s in ("reorient", "regrasp", "use")]
    assert [r["stage"] for r in rows if r["task"] == "screwdriver"][:4] == ["reorient", "regrasp", "align", "use"]
    for r in rows:
        assert r["n"] == 1 and 0 <= r["successes_cumulative"] <= r["successes_alone"] <= 1
        assert 0.0 <= r["ttf_norm_mean"] <= 1.0
    eps = result["episodes"]
    by = {(e["task"], e["condition"]): e for e in eps}
    for t in ("screwdriver", "syringe"):
        a, b = by[(t, "teleop")], by[(t, "teleop+dexgen")]
        assert a["seed"] == b["seed"] and a["picks"] == b["picks"]  # shared between the conditions
        assert b["correction_mm"] > 0 and a["correction_mm"] == 0
        assert a["stage_results"][0]["ended"] in ("success", "timeout", "fall")
        assert a["episode_s"] == pytest.approx(0.3 * len(a["stages"]))
    md = (out / "eval_staged.md").read_text()
    assert "| teleop | " in md and "| paper (real, teleop + DexGen) | 16/20 | 11/20 | 5/20 | 3/20 |" in md
    assert "| paper (real, teleop + DexGen) | 15/20 | 9/20 | 4/20 |" in md
    assert json.loads((out / "eval_staged.json").read_text())["rows"][0]["task"] == "screwdriver"
    assert set(result["grasp_caches"]) == {"screwdriver", "syringe"} and all(result["grasp_caches"].values())


def test_unknown_task_still_rejected():
    with pytest.raises(ValueError, match="unknown task 'screwdriverx'"):
        validate(TasksEvalConfig(tasks=("screwdriverx",)))
