"""The paper's multi-stage tool tasks (its Table "longhorizon"), scored stage by stage, with the synthetic operator.

  screwdriver: reorient → regrasp → align → use        syringe: reorient → regrasp → use

One episode runs the stages in sequence. Each stage gives the operator a target (a grasp from the object's grasp
cache, plus for `align` a wrist move) and has a success criterion on the true simulated state (pure functions
below, of a `stage_snapshot`). **Stage k+1 starts at whichever comes first: stage k's criterion has held
`success_hold_s` in a row (the operator sees the stage done and moves on), or stage k's time share `stage_s` ran
out (the operator moves on anyway).** Scoring as the paper's table: stage k counts only if every earlier stage
succeeded too (the cumulative count); the per-stage outcome on its own is kept in the episode records. The episode
ends at a fall, or when the last stage is over; time-to-fall is normalised by L = stages × stage_s.

The tools are single rigid bodies (controller.world.objects): the syringe has no plunger joint, so plunger travel is
not simulated — its `use` is a contact criterion (below), and so is pressing nothing. No bolt or target region is
modelled either: `align`'s target is a point and a direction in the world (no collision geometry).
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from controller.grasps import GraspCache, HoldCheckConfig, squeeze_targets
from controller.world.transforms import quat_angle, quat_conjugate, quat_multiply, quat_to_matrix
from controller.world.transforms import quat_multiply as qmul
from teleop_app.nodes.robot import world_state_fields
from teleop_app.tasks.catalog import (
    PALM_CENTER,
    REORIENT_POS_M,
    WRIST_POS,
    WRIST_QUATS,
    functional_success,
    grasp_metric,
)
from teleop_app.tasks.operator import OperatorGlove, expert_segment
from teleop_app.trials.fall import FallDetector, FallDetectorConfig

from .chain import OperatorChain
from .operator_episodes import CONDITIONS, current_worker, run_episodes, trial_seed
from .records import grasp_cache_digests, json_default, write_csv

# ---- stage criteria: pure functions of a stage snapshot -----------------------------------------------------------
# Snapshot fields: pos_err_m, rot_err_rad (object vs the stage's target grasp, hand frame), axis_err_rad (tool axis =
# object body +x, vs the stage's target axis, hand frame), tip_contacts (0..4), palm_contact, tip_err_m (tool tip vs
# the align point, world), axis_world_err_rad (tool axis vs the align direction, world), twist_rad (rotation about
# the tool's own axis since the stage started), thumb_on_pad (thumb tip touching the syringe's thumb pad),
# barrel_tips (index/middle/ring tips touching the syringe's barrel or finger flange).

TOOL_REORIENT_AXIS_RAD = 0.3
ALIGN_TIP_M = 0.02
ALIGN_AXIS_RAD = 0.35
ALIGN_DROP_M = 0.05  # the align point sits this far below where the regrasp target would put the tool tip
USE_TWIST_RAD = 0.5
USE_HOLD_S = 0.5  # the syringe's use: contact held this long (the runner's success_hold_s, 0.5 s by default)


def held(s: Mapping[str, Any], tips: int = 2) -> bool:
    return bool(s["palm_contact"]) or s["tip_contacts"] >= tips


def tool_reorient_success(s: Mapping[str, Any]) -> bool:
    """Reorient a tool: its axis within 0.3 rad of the target axis in the hand frame (roll about the axis ignored),
    the object within 3 cm of the target position, and in the hand (palm or >= 2 fingertips)."""
    return s["axis_err_rad"] < TOOL_REORIENT_AXIS_RAD and s["pos_err_m"] < REORIENT_POS_M and held(s)


def tool_regrasp_success(s: Mapping[str, Any]) -> bool:
    """Regrasp to the palm-ward (power) grasp: the func_grasp criterion (1.5 cm, 0.5 rad, palm or >= 3 tips)."""
    return functional_success(s)


def align_success(s: Mapping[str, Any]) -> bool:
    """Align the screwdriver: blade tip within 2 cm of the align point and its axis within 0.35 rad of the align
    direction (world), still held (palm or >= 2 fingertips)."""
    return s["tip_err_m"] < ALIGN_TIP_M and s["axis_world_err_rad"] < ALIGN_AXIS_RAD and held(s)


def screw_use_success(s: Mapping[str, Any]) -> bool:
    """Use the screwdriver: turned about its own axis by >= 0.5 rad since the stage began, while aligned and held."""
    return abs(s["twist_rad"]) >= USE_TWIST_RAD and align_success(s)


def syringe_use_success(s: Mapping[str, Any]) -> bool:
    """Use the syringe (no plunger joint: travel is not simulated): the thumb tip on the thumb pad while >= 2 other
    fingertips hold the barrel or the finger flange (the runner asks for it 0.5 s in a row)."""
    return bool(s["thumb_on_pad"]) and s["barrel_tips"] >= 2


STAGE_CRITERIA = {"reorient": tool_reorient_success, "regrasp": tool_regrasp_success, "align": align_success,
                  "use_screw": screw_use_success, "use_syringe": syringe_use_success}


@dataclasses.dataclass(frozen=True)
class StagedTaskSpec:
    name: str
    object_name: str
    wrist: str
    stages: tuple[str, ...]  # keys of STAGE_CRITERIA
    description: str
    tip_local: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the tool tip in the object frame
    pad_geoms: tuple[int, ...] = ()  # object geom indices (ObjectSpec.geoms order) the thumb presses
    barrel_geoms: tuple[int, ...] = ()  # object geom indices the fingers hold

    @property
    def stage_names(self) -> tuple[str, ...]:
        return tuple(s.split("_")[0] for s in self.stages)

    @property
    def split(self) -> str:
        return "train"


STAGED_TASKS: dict[str, StagedTaskSpec] = {t.name: t for t in (
    StagedTaskSpec("screwdriver", "screwdriver", "palm_up", ("reorient", "regrasp", "align", "use_screw"),
                   "reorient the tool axis, regrasp to a power grasp, bring the blade tip to a point 5 cm below, "
                   "turn the tool >= 0.5 rad about its axis", tip_local=(0.088, 0.0, 0.0)),
    StagedTaskSpec("syringe", "syringe", "palm_up", ("reorient", "regrasp", "use_syringe"),
                   "reorient the barrel axis, regrasp to a power grasp, thumb on the plunger pad with >= 2 fingers "
                   "on the barrel/flange (no plunger travel)", tip_local=(0.075, 0.0, 0.0), pad_geoms=(3,),
                   barrel_geoms=(0, 1)),
)}
# The paper's Table "longhorizon" (real world, its system: teleop + DexGen), stage-wise cumulative successes.
PAPER_STAGED: dict[str, dict[str, str]] = {
    "screwdriver": {"reorient": "16/20", "regrasp": "11/20", "align": "5/20", "use": "3/20"},
    "syringe": {"reorient": "15/20", "regrasp": "9/20", "use": "4/20"},
}


# ---- targets from the grasp cache -------------------------------------------------------------------------------
def tool_axes(quats: np.ndarray) -> np.ndarray:
    """Object body +x (the tool axis, tip end) in the hand frame, for (N, 4) or (4,) quaternions."""
    q = np.atleast_2d(quats)
    return np.array([quat_to_matrix(x)[:, 0] for x in q]).reshape(np.shape(quats)[:-1] + (3,))


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


def twist_about_x(q_ref: np.ndarray, q: np.ndarray) -> float:
    """Rotation (rad, wrapped to ±π) about the body x axis of q relative to q_ref (swing-twist decomposition)."""
    r = quat_multiply(quat_conjugate(q_ref), q)
    return float(math.remainder(2.0 * math.atan2(r[1], r[0]), 2.0 * math.pi))


def select_stage_grasps(task: StagedTaskSpec, cache: GraspCache, rng: np.random.Generator, tries: int = 200,
                        k: int = 8) -> dict[str, int]:
    """Cache indices for one trial: start, and a target per stage (align reuses the regrasp target).

    Regrasp target g: screwdriver, a palm-ward (power) grasp (closer to the palm than the median) with >= 3
    fingers; syringe, an injection grasp (thumb contact on the thumb pad, >= 2 fingers on the barrel/flange), which
    is also the use stage's grasp (no palm-ward one is within reach of the cache's injection grasps). Reorient
    target r: within metric 2 of g with its axis within 0.3 rad of g's (screwdriver: a fingertip grasp, far half
    from the palm, >= 1 cm farther than g). Start s: within 3 cm of r, axis 0.5-1.0 rad from r's (screwdriver: far
    half). Screwdriver use target u: axis within 0.3 rad and position within 1.5 cm of g, turned
    0.7-2.0 rad about the tool axis. Each pick is random among the k nearest (metric) candidates.
    """
    n = len(cache)
    idx = np.arange(n)
    pd = np.linalg.norm(cache.object_pos - PALM_CENTER, axis=1)
    axes = tool_axes(cache.object_quat)
    near, far = pd < np.median(pd), pd >= np.median(pd)
    n_fingers = np.asarray(cache.finger_mask, dtype=bool).sum(1)
    cp = cache.contact_points

    def pick(ref: int, ok: np.ndarray) -> int | None:
        ok = ok & (idx != ref)
        if not ok.any():
            return None
        d = grasp_metric(cache, ref, idx)
        order = np.argsort(np.where(ok, d, np.inf))
        good = order[ok[order]][:k]
        return int(rng.choice(good))

    for _ in range(tries):
        out: dict[str, int] = {}
        if "use_syringe" in task.stages:  # the regrasp target is the injection grasp itself
            thumb_x = np.where(np.isfinite(cp[:, 3, 0]), cp[:, 3, 0], 0.0)
            on_barrel = (np.isfinite(cp[:, :3, 0]) & (cp[:, :3, 0] > -0.05) & (cp[:, :3, 0] < 0.046)).sum(1)
            ready = np.flatnonzero((thumb_x < -0.09) & (on_barrel >= 2))
            if not len(ready):
                raise ValueError(f"task {task.name}: no use-ready grasp (thumb on the pad) in the cache")
            g = int(rng.choice(ready))
            out["use"] = g
            r_ok = np.ones(n, dtype=bool)
        else:
            g = int(rng.choice(np.flatnonzero(near & (n_fingers >= 3))))
            r_ok = far & (pd >= pd[g] + 0.01)
        out["regrasp"] = g
        r = pick(g, r_ok & (grasp_metric(cache, g, idx) <= 2.0) & (_angle(axes, axes[g]) < TOOL_REORIENT_AXIS_RAD))
        if r is None:
            continue
        out["reorient"] = r
        ang = _angle(axes, axes[r])
        s = pick(r, (far if "use_screw" in task.stages else r_ok) & (ang >= 0.5) & (ang <= 1.0)
                 & (np.linalg.norm(cache.object_pos - cache.object_pos[r], axis=1) < REORIENT_POS_M))
        if s is None:
            continue
        out["start"] = s
        if "use_screw" in task.stages:
            tw = np.abs([twist_about_x(cache.object_quat[g], q) for q in cache.object_quat])
            u = pick(g, (_angle(axes, axes[g]) < TOOL_REORIENT_AXIS_RAD) & (tw >= 0.7) & (tw <= 2.0)
                     & (np.linalg.norm(cache.object_pos - cache.object_pos[g], axis=1) < 0.015))
            if u is None:
                continue
            out["use"] = u
        return out
    raise ValueError(f"task {task.name}: no start/stage-target chain in the {cache.object_name} grasp cache "
                     f"({n} grasps) after {tries} tries")


# ---- the state snapshot ------------------------------------------------------------------------------------------
def tip_geom_contacts(world) -> list[set[int]]:
    """Per fingertip (index, middle, ring, thumb): the object geoms (ObjectSpec.geoms indices) it touches."""
    d = world.data
    g1, g2 = d.contact.geom1[: d.ncon], d.contact.geom2[: d.ncon]
    layout = world.layout
    obj = layout.object_geoms
    out: list[set[int]] = []
    for tip in layout.fingertip_geoms:
        touched = set()
        for a, b in ((g1, g2), (g2, g1)):
            m = (a == tip) & np.isin(b, obj)
            touched.update(int(np.searchsorted(obj, x)) for x in b[m])
        out.append(touched)
    return out


@dataclasses.dataclass
class StageTarget:
    """What a stage's criterion compares against (hand-frame grasp; world align point and direction)."""

    object_pos: np.ndarray
    object_quat: np.ndarray
    align_point: np.ndarray | None = None
    align_dir: np.ndarray | None = None
    twist_ref_quat: np.ndarray | None = None  # object quat in the hand at the stage start (use_screw)


def stage_snapshot(world, task: StagedTaskSpec, target: StageTarget) -> dict[str, Any]:
    pos, quat = world.object_pose_in_hand()
    wpos, wquat = world.object_pose()
    rot_w = quat_to_matrix(wquat)
    c = world.contacts_summary()
    tips = tip_geom_contacts(world)
    axis = quat_to_matrix(quat)[:, 0]
    s = {"pos_err_m": float(np.linalg.norm(pos - target.object_pos)),
         "rot_err_rad": float(quat_angle(quat, target.object_quat)),
         "axis_err_rad": float(_angle(axis, tool_axes(target.object_quat))),
         "tip_contacts": int(sum(c["fingertip_contact"])), "palm_contact": bool(c["palm_contact"]),
         "tip_err_m": math.inf, "axis_world_err_rad": math.inf, "twist_rad": 0.0,
         "thumb_on_pad": bool(tips[3] & set(task.pad_geoms)),
         "barrel_tips": int(sum(bool(t & set(task.barrel_geoms)) for t in tips[:3]))}
    if target.align_point is not None:
        tip_w = wpos + rot_w @ np.asarray(task.tip_local)
        s["tip_err_m"] = float(np.linalg.norm(tip_w - target.align_point))
        s["axis_world_err_rad"] = float(_angle(rot_w[:, 0], target.align_dir))
    if target.twist_ref_quat is not None:
        s["twist_rad"] = twist_about_x(target.twist_ref_quat, quat)
    return s


# ---- the staged operator's glove: intent segments appended as the stages change ----------------------------------
class StagedGlove(OperatorGlove):
    """An OperatorGlove whose intent can be extended mid-episode, with a wrist offset path (world, m) added to
    the glove's wrist position (the retargeter's wrist calibration turns it into a robot wrist move)."""

    def __init__(self, times, angles, config, wrist_motion="palm_up") -> None:
        super().__init__(times, angles, config, wrist_motion)
        self._w_times = np.array([0.0])
        self._w_offsets = np.zeros((1, 3))

    def _interp(self, t: float) -> np.ndarray:
        return np.array([np.interp(t, self._times, self._angles[:, j]) for j in range(self._angles.shape[1])])

    def extend(self, t_from: float, times: np.ndarray, angles: np.ndarray) -> None:
        """From t_from on, follow (times, angles) instead (held from t_from until times[0])."""
        keep = self._times <= t_from
        here = self._interp(t_from)
        self._times = np.concatenate([self._times[keep], [t_from], times])
        self._angles = np.concatenate([self._angles[keep], here[None], angles])

    def move_wrist(self, t_from: float, offset: np.ndarray, duration_s: float, n: int = 10) -> None:
        """A minimum-jerk wrist move from the current offset to `offset` over duration_s, from t_from."""
        now = np.array([np.interp(t_from, self._w_times, self._w_offsets[:, j]) for j in range(3)])
        u = np.linspace(0.0, 1.0, n + 1)
        s = 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5
        keep = self._w_times <= t_from
        self._w_times = np.concatenate([self._w_times[keep], t_from + u * duration_s])
        self._w_offsets = np.concatenate([self._w_offsets[keep], now + s[:, None] * (np.asarray(offset) - now)])

    def sample(self, t, seq=0, t_s=None):
        frame = super().sample(t, seq, t_s)
        off = np.array([np.interp(t, self._w_times, self._w_offsets[:, j]) for j in range(3)])
        frame.wrist_pos = (np.asarray(frame.wrist_pos, dtype=np.float64) + off).astype(np.float32)
        return frame


def _segment(q_from: np.ndarray, q_goal: np.ndarray, t0: float, cfg, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    """The operator's intent from q_from toward q_goal from t0 (expert_segment; one step at t0 + 0.1 if settled)."""
    times, path = expert_segment(q_from, q_goal, t0, t_end, cfg.expert_gain, cfg.expert_max_step_rad)
    if not len(times):
        return np.array([t0 + 0.1]), np.asarray(q_from, dtype=float).copy()[None]
    return times, path


def staged_seed(cfg, task_name: str, trial: int) -> int:
    return trial_seed(cfg, task_name, trial)


def run_staged_episode(task_name: str, trial: int, condition: str, max_frames: int | None = None,
                       direct_intent: bool = False) -> dict[str, Any]:
    """One trial of a staged task under one condition (in a worker set up by operator_episodes.init_worker).

    direct_intent (a diagnostic, teleop condition only): the intent's joint targets go straight to the hand, no
    glove, no retargeting (the wrist stays at the start pose but for the align move) — is the chain feasible at all?"""
    worker = current_worker()
    cfg = worker.cfg
    task = STAGED_TASKS[task_name]
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}")
    assisted = condition == "teleop+dexgen"
    seed = staged_seed(cfg, task_name, trial)
    rng = np.random.default_rng([seed, 1])
    cache = worker.cache(task.object_name)
    world, kin = worker.world(task.object_name)
    t0w = time.perf_counter()

    picks = select_stage_grasps(task, cache, rng)
    squeeze = HoldCheckConfig(tip_squeeze_m=0.02)
    start = cache.grasp(picks["start"])
    q_start = squeeze_targets(kin, start, squeeze)
    goal_of = {"reorient": picks["reorient"], "regrasp": picks["regrasp"], "align": picks["regrasp"],
               "use_screw": picks.get("use"), "use_syringe": picks.get("use")}
    wrist_pos, wrist_quat = np.asarray(WRIST_POS, dtype=float), WRIST_QUATS[task.wrist]
    obj_pose = (wrist_pos + quat_to_matrix(wrist_quat) @ start.object_pos, qmul(wrist_quat, start.object_quat))
    world.reset(seed=seed, hand_q=start.hand_q, object_pose=obj_pose, wrist_pose=(wrist_pos, wrist_quat))
    world.set_hand_target(q_start)
    base_pos, base_quat = world.hand_base_pose()
    base_rot = quat_to_matrix(base_quat)
    g_reg = cache.grasp(picks["regrasp"])
    drop = np.array([0.0, 0.0, -ALIGN_DROP_M])
    tip_in_hand = g_reg.object_pos + quat_to_matrix(g_reg.object_quat) @ np.asarray(task.tip_local)
    align_point = base_pos + drop + base_rot @ tip_in_hand
    align_dir = base_rot @ quat_to_matrix(g_reg.object_quat)[:, 0]

    inverse = worker.inverse
    op = cfg.operator
    stage_s = cfg.stage_s
    L = stage_s * len(task.stages)

    def angles_for(path: np.ndarray, h0) -> tuple[np.ndarray, np.ndarray]:
        out, h = [], h0
        for q in path:
            h = inverse.solve(q, h)
            out.append(h)
        return np.array(out), h

    # Stage 1's intent from t = 0: hold the start grasp hold_start_s, then toward its target.
    q_goal0 = squeeze_targets(kin, cache.grasp(goal_of[task.stages[0]]), squeeze)
    seg_t, seg_q = _segment(q_start, q_goal0, cfg.hold_start_s, cfg, L)
    r_times = np.concatenate([[0.0, cfg.hold_start_s], seg_t])
    r_path = np.concatenate([q_start[None], q_start[None], seg_q])
    h_start = inverse.solve(q_start, None)
    seg_h, h_last = angles_for(seg_q, h_start)
    glove = StagedGlove(r_times, np.concatenate([h_start[None], h_start[None], seg_h]), op.glove_config(seed),
                        wrist_motion="palm_up")

    chain = OperatorChain(cfg, glove, assisted, seed, (base_pos, base_quat))
    n_frames = int(round(L * chain.rate)) if max_frames is None else int(max_frames)
    hold_needed = max(1, int(round(cfg.success_hold_s * chain.rate)))
    fall = FallDetector(FallDetectorConfig(armed_at_start=True))

    def make_target(stage: str) -> StageTarget:
        g = cache.grasp(goal_of[stage])
        tgt = StageTarget(g.object_pos, g.object_quat)
        if stage in ("align", "use_screw"):
            tgt.align_point, tgt.align_dir = align_point, align_dir
        if stage == "use_screw":
            tgt.twist_ref_quat = world.object_pose_in_hand()[1]
        return tgt

    stage_i, stage_t0, streak = 0, 0.0, 0
    target = make_target(task.stages[0])
    results: list[dict[str, Any]] = [dict(stage=s.split("_")[0], success=False, t_s=None, ended="not_started")
                                     for s in task.stages]
    results[0]["ended"] = "running"
    fall_t = None
    best: dict[str, float] = {}

    def next_stage(t: float, ended: str) -> None:
        nonlocal stage_i, stage_t0, streak, target, h_last
        results[stage_i]["ended"] = ended
        stage_i += 1
        streak = 0
        stage_t0 = t
        if stage_i >= len(task.stages):
            return
        results[stage_i]["ended"] = "running"
        stage = task.stages[stage_i]
        q_now = np.array([np.interp(t, r_times_ref[0], r_path_ref[0][:, j]) for j in range(16)])
        q_goal = squeeze_targets(kin, cache.grasp(goal_of[stage]), squeeze)
        times, qs = _segment(q_now, q_goal, t, cfg, L)
        hs, h_last = angles_for(qs, h_last)
        glove.extend(t, times, hs)
        keep = r_times_ref[0] <= t
        r_times_ref[0] = np.concatenate([r_times_ref[0][keep], [t], times])
        r_path_ref[0] = np.concatenate([r_path_ref[0][keep], q_now[None], qs])
        if stage == "align":
            glove.move_wrist(t, drop, 1.5)
        target = make_target(stage)

    r_times_ref, r_path_ref = [r_times], [r_path]
    chain.warm_up()
    for f in range(n_frames):
        t_now = f * chain.dt
        decision = chain.decide(f, world)
        if direct_intent:
            q_int = np.array([np.interp(t_now, r_times_ref[0], r_path_ref[0][:, j]) for j in range(16)])
            off = np.array([np.interp(t_now, glove._w_times, glove._w_offsets[:, j]) for j in range(3)])
            decision = dataclasses.replace(decision, hand_q=q_int, wrist_pose=(base_pos + off, base_quat))
        chain.apply(world, decision)
        t = (f + 1) * chain.dt
        if fall.update(world_state_fields(world), t) is not None:
            fall_t = fall.fall.t_s
            results[stage_i]["ended"] = "fall"
            break
        stage = task.stages[stage_i]
        snap = stage_snapshot(world, task, target)
        key = f"{stage.split('_')[0]}_"
        for name in ("pos_err_m", "axis_err_rad", "tip_err_m"):
            best[key + name] = min(best.get(key + name, math.inf), snap[name])
        best[key + "abs_twist_rad"] = max(best.get(key + "abs_twist_rad", 0.0), abs(snap["twist_rad"]))
        streak = streak + 1 if STAGE_CRITERIA[stage](snap) else 0
        if streak >= hold_needed:
            results[stage_i].update(success=True, t_s=t)
            next_stage(t, "success")
        elif t - stage_t0 >= stage_s - 1e-9:
            next_stage(t, "timeout")
        if stage_i >= len(task.stages):
            break
    cumulative, ok = [], True
    for r in results:
        ok = ok and r["success"]
        cumulative.append(ok)
    return {"task": task_name, "trial": trial, "condition": condition, "seed": seed, "picks": picks,
            "stages": [s.split("_")[0] for s in task.stages], "stage_results": results,
            "stage_success": [bool(r["success"]) for r in results], "stage_success_cumulative": cumulative,
            "fell": fall_t is not None, "time_to_fall_s": fall_t,
            "ttf_norm": 1.0 if fall_t is None else min(max(fall_t / L, 0.0), 1.0), "episode_s": L,
            "best": {k: float(v) for k, v in best.items()},
            "final_object_pos_in_hand_m": world.object_pose_in_hand()[0].tolist(),  # hand x = palm normal
            "final_palm_contact": bool(world.contacts_summary()["palm_contact"]),
            "correction_mm": chain.correction_mm(),
            "operator_scale": glove.config.scale, "wall_s": time.perf_counter() - t0w}


def _staged_job(job: tuple[str, int, str]) -> dict[str, Any]:
    return run_staged_episode(*job)


# ---- the per-stage table -----------------------------------------------------------------------------------------
STAGED_CSV_FIELDS = ("task", "object", "condition", "n", "stage_index", "stage", "successes_cumulative",
                     "successes_alone", "falls", "ttf_norm_mean", "ttf_norm_std", "paper_dexgen")


def staged_rows(tasks: tuple[str, ...], episodes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for t in tasks:
        spec = STAGED_TASKS[t]
        for c in CONDITIONS:
            eps = [e for e in episodes if e["task"] == t and e["condition"] == c]
            ttf = [e["ttf_norm"] for e in eps]
            for i, st in enumerate(spec.stage_names):
                out.append({"task": t, "object": spec.object_name, "condition": c, "n": len(eps), "stage_index": i + 1,
                            "stage": st, "successes_cumulative": sum(e["stage_success_cumulative"][i] for e in eps),
                            "successes_alone": sum(e["stage_success"][i] for e in eps),
                            "falls": sum(e["fell"] for e in eps),
                            "ttf_norm_mean": float(np.mean(ttf)) if ttf else None,
                            "ttf_norm_std": float(np.std(ttf)) if ttf else None,
                            "paper_dexgen": PAPER_STAGED.get(t, {}).get(st, "")})
    return out


def staged_markdown(cfg, tasks: tuple[str, ...], rows: list[dict[str, Any]]) -> str:
    lines = []
    for t in tasks:
        spec = STAGED_TASKS[t]
        names = spec.stage_names
        lines += [f"**{t}** (L = {len(names)} × {cfg.stage_s:g} s)", "",
                  "| condition | " + " | ".join(names) + " | falls | TTF |",
                  "|---|" + "---|" * (len(names) + 2)]
        for c in ("teleop", "teleop+dexgen"):
            rs = [r for r in rows if r["task"] == t and r["condition"] == c]
            if not rs:
                continue
            cells = [f"{r['successes_cumulative']}/{r['n']} ({r['successes_alone']})" for r in rs]
            ttf = "—" if rs[0]["ttf_norm_mean"] is None else f"{100 * rs[0]['ttf_norm_mean']:.0f}%"
            lines.append(f"| {c} | " + " | ".join(cells) + f" | {rs[0]['falls']}/{rs[0]['n']} | {ttf} |")
        paper = PAPER_STAGED.get(t)
        if paper:
            lines.append("| paper (real, teleop + DexGen) | " + " | ".join(paper.get(s, "—") for s in names)
                         + " | — | — |")
        lines.append("")
    lines.append("Stage cells: k/n = trials in which this stage and every earlier one succeeded (the paper's count); "
                 "(m) = trials in which this stage's criterion held on its own, whatever the earlier stages did. "
                 f"A stage succeeds when its criterion holds {cfg.success_hold_s:g} s in a row within its "
                 f"{cfg.stage_s:g} s share; the next stage starts then or when the share runs out. TTF: mean "
                 "time-to-fall / L (1.0 = no fall).")
    return "\n".join(lines) + "\n"


def run_staged_eval(cfg, out_dir, progress: bool = True) -> dict[str, Any]:
    """Every staged task × condition × trial; writes eval_staged.{csv,md,json} into out_dir."""
    tasks = tuple(t for t in cfg.tasks if t in STAGED_TASKS)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    episodes = run_episodes(cfg, tasks, [STAGED_TASKS[t].object_name for t in tasks], _staged_job,
                            "eval staged tasks", progress)
    rows = staged_rows(tasks, episodes)
    write_csv(out / "eval_staged.csv", STAGED_CSV_FIELDS, rows)
    md = staged_markdown(cfg, tasks, rows)
    (out / "eval_staged.md").write_text(md)
    result = {"markdown": md, "rows": rows, "episodes": episodes, "config": dataclasses.asdict(cfg),
              "wall_s": time.perf_counter() - t0,
              "grasp_caches": grasp_cache_digests(cfg.grasp_cache_dir, [STAGED_TASKS[t].object_name for t in tasks])}
    (out / "eval_staged.json").write_text(json.dumps(result, indent=1, default=json_default))
    return result
