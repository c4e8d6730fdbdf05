"""`dexgen eval tasks`: the operator tasks with a synthetic operator, teleop vs teleop + DexGen.

One episode, in one process, in simulated time (no bus, no wall clock pacing):

  intent (ScriptedExpert's update rule, open loop, from the start grasp's to the target grasp's squeezed targets)
    → InverseRetargeter (human joint angles h(t)) → OperatorGlove (the synthetic adapter's imperfections) → glove
    frames at `rate_hz` → the RetargeterNode's own tick (hand retargeting + wrist calibration, mocap wrist) →
    teleop/command → [teleop + DexGen: the GuidanceNode's own tick at 10 Hz → controller/action] → the robot
    node's `decide` → World (mocap wrist, DR on), one physics step per glove frame → fall detector + criterion.

The nodes are the real classes with an in-memory bus (`_MemoryBus`: latest value per topic, a publisher that
returns its message), so their code runs unchanged; `tests/test_eval_tasks.py` runs the same operator through the
retargeter and guidance nodes over Zenoh. Both conditions of trial k of a task share its seed: the same start and
target grasp, operator (hand size, pose offset, tremor, noise, drops), domain randomization and DexGen noise.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.vocabulary import DEFAULT_GUIDANCE_STRENGTH

from .operator import InverseRetargeter, OperatorConfig, OperatorGlove
from .tasks import DEFAULT_TASKS, NOT_IMPLEMENTED, PAPER_TABLE, TASKS, get_task, snapshot, task_start

log = logging.getLogger(__name__)

CONDITIONS = ("teleop", "teleop+dexgen")
CSV_FIELDS = ("task", "split", "object", "condition", "n", "successes", "success_rate", "falls", "ttf_norm_mean",
              "ttf_norm_std", "paper_teleop_sr", "paper_teleop_ttf", "paper_dexgen_sr", "paper_dexgen_ttf")


@dataclass
class TasksEvalConfig:
    tasks: tuple[str, ...] = DEFAULT_TASKS
    trials: int = 20  # per task × condition
    episode_s: float = 8.0  # the episode length L (TTF is normalised by it)
    stage_s: float = 4.0  # staged tasks (screwdriver, syringe): each stage's time share; L = stages x stage_s
    hold_start_s: float = 1.0  # the operator holds the start grasp this long before moving
    success_hold_s: float = 0.5  # the criterion must hold this long in a row
    warmup_s: float = 0.5  # glove frames retargeted before t = 0 (the stream was running already)
    seed: int = 0
    workers: int = 2
    guidance_strength: float = DEFAULT_GUIDANCE_STRENGTH  # α: the app's (docs/eval_tasks.md)
    ddim_steps: int = 10
    mode: str = "default"
    checkpoint: str = ""  # "" = controller/checkpoints/default
    domain_randomization: bool = True
    grasp_cache_dir: str = "data/grasps"
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    expert_gain: float = 0.5  # ScriptedExpertConfig.gain / max_step_rad: how the intent moves to the target
    expert_max_step_rad: float = 0.1


def validate(cfg: TasksEvalConfig) -> None:
    from .staged import STAGED_TASKS

    for name in cfg.tasks:
        if name not in STAGED_TASKS:
            get_task(name)
    if not cfg.tasks:
        raise ValueError("no tasks given")
    if cfg.trials < 1:
        raise ValueError(f"trials must be >= 1, got {cfg.trials}")
    if cfg.episode_s <= 0 or cfg.operator.rate_hz <= 0:
        raise ValueError("episode_s and operator.rate_hz must be positive")
    if cfg.guidance_strength < 0:
        raise ValueError("guidance_strength must be >= 0")
    if cfg.stage_s <= 0:
        raise ValueError("stage_s must be positive")


# ---- an in-memory stand-in for the bus, so the node classes run unchanged -----------------------------------------
class _Latest:
    def __init__(self) -> None:
        self.value: dict[str, Any] | None = None

    def get(self, max_age_s: float | None = None):
        return self.value

    def get_stamped(self, max_age_s: float | None = None):
        return self.value, 0


class _Publisher:
    def __init__(self) -> None:
        self.seq = 0
        self.last: dict[str, Any] | None = None

    def publish(self, **fields):
        self.seq += 1
        self.last = {**fields, "seq": self.seq}
        return self.last


class _MemoryBus:
    def __init__(self) -> None:
        self.readers: dict[str, _Latest] = {}
        self.publishers: dict[str, _Publisher] = {}

    def latest(self, topic: str, **_kw) -> _Latest:
        return self.readers.setdefault(topic, _Latest())

    def publisher(self, topic: str, **_kw) -> _Publisher:
        return self.publishers.setdefault(topic, _Publisher())

    def start_heartbeat(self, *_a, **_kw) -> None:
        return None


def robot_state(world) -> dict[str, Any]:
    """The fields of the robot node's robot/state message that the guidance node and the fall detector read."""
    contacts = world.contacts_summary()
    contacts["palm_pos"] = world.palm_position().tolist()
    pos, quat = world.object_pose()
    return {"keypoints": world.keypoints(), "hand_q": world.hand_q, "hand_q_target": world.hand_target,
            "hand_qd": world.hand_qd, "object_pos": pos, "object_quat": quat, "contacts": contacts,
            "sim_time_s": world.sim_time_s}


# ---- the operator's intent ----------------------------------------------------------------------------------------
def intent_path(q_start: np.ndarray, q_goal: np.ndarray, cfg: TasksEvalConfig, dt: float = 0.1
                ) -> tuple[np.ndarray, np.ndarray]:
    """Times (N,) and intended robot targets (N, 16): hold q_start, then the ScriptedExpert's rule
    q ← q + clip(gain (q_goal − q), ±max_step) each 0.1 s, open loop, until it settles (then held)."""
    from controller.world import HAND_Q_LOWER, HAND_Q_UPPER

    times, path = [0.0], [np.asarray(q_start, dtype=float)]
    q = path[0].copy()
    t = cfg.hold_start_s
    times.append(t)
    path.append(q.copy())
    while np.abs(q_goal - q).max() > 2e-3 and t < cfg.episode_s:
        q = np.clip(q + np.clip(cfg.expert_gain * (q_goal - q), -cfg.expert_max_step_rad, cfg.expert_max_step_rad),
                    HAND_Q_LOWER, HAND_Q_UPPER)
        t += dt
        times.append(t)
        path.append(q.copy())
    return np.array(times), np.array(path)


# ---- worker state -------------------------------------------------------------------------------------------------
_W: dict[str, Any] = {}


def _init_worker(cfg: TasksEvalConfig) -> None:
    from controller.evaluation.rollout import init_torch_worker

    init_torch_worker()
    _W.clear()
    _W["cfg"] = cfg
    _W["inverse"] = InverseRetargeter()
    _W["caches"], _W["worlds"], _W["kin"] = {}, {}, {}
    _W["guidance"] = None


def _cache(name: str, cfg: TasksEvalConfig):
    from controller.evaluation.rollout import grasp_cache

    if name not in _W["caches"]:
        _W["caches"][name] = grasp_cache(name, cfg.grasp_cache_dir, cfg.seed)
    return _W["caches"][name]


def _world(name: str, cfg: TasksEvalConfig):
    from controller.grasps import GraspKinematics
    from controller.world import World, WorldConfig, get_object
    from controller.world.randomization import RandomizationConfig

    if name not in _W["worlds"]:
        _W["worlds"][name] = World(WorldConfig(object_name=name, with_arm=False, control_dt_s=0.1,
                                               randomization=RandomizationConfig(enabled=cfg.domain_randomization)))
        _W["kin"][name] = GraspKinematics(get_object(name), reach_cloud_size=0)
    return _W["worlds"][name], _W["kin"][name]


def _guidance(cfg: TasksEvalConfig):
    from controller.model.checkpoint import DEFAULT_CHECKPOINT_DIR
    from teleop_app.nodes.guidance import GuidanceNode, GuidanceNodeConfig

    if _W["guidance"] is None:
        gcfg = GuidanceNodeConfig(checkpoint=cfg.checkpoint or str(DEFAULT_CHECKPOINT_DIR), threads=1,
                                  guidance_strength=cfg.guidance_strength, ddim_steps=cfg.ddim_steps, mode=cfg.mode,
                                  seed=cfg.seed)
        bus = _MemoryBus()
        node = GuidanceNode(gcfg, bus)
        if node.policy is None:
            raise RuntimeError(f"guidance: cannot load checkpoint {gcfg.checkpoint}")
        _W["guidance"] = (node, bus)
    return _W["guidance"]


class OperatorChain:
    """One episode's teleop chain after the glove, the real node classes on an in-memory bus: glove frames (with the
    operator's latency and drops) → RetargeterNode tick → [GuidanceNode tick at 10 Hz] → the robot node's `decide`.
    Shared by the single-stage and the staged episodes."""

    def __init__(self, cfg: TasksEvalConfig, glove, assisted: bool, seed: int,
                 hand_base: tuple[np.ndarray, np.ndarray]) -> None:
        from teleop_app.bus import keys
        from teleop_app.nodes.retargeter import RetargeterNode, RetargeterNodeConfig

        self.cfg, self.glove, self.assisted = cfg, glove, assisted
        bus = _MemoryBus()
        self.node = RetargeterNode(RetargeterNodeConfig(with_arm=False, reanchor_after_s=math.inf), bus)
        base_pos, base_quat = hand_base
        self.node._robot_hand_base = lambda: (base_pos, base_quat, None)  # what robot/state would say at start
        self._glove_in = bus.latest(keys.GLOVE_FRAME)
        self.app_config = {"assist": assisted, "guidance_strength": cfg.guidance_strength,
                           "ddim_steps": cfg.ddim_steps, "mode": cfg.mode, "estop": False}
        self.gnode = None
        if assisted:
            self.gnode, gbus = _guidance(cfg)
            self.gnode._history_started = False
            self.gnode.policy.reseed(seed)
            gbus.latest(keys.APP_CONFIG).value = self.app_config
        op = cfg.operator
        self.rate = op.rate_hz
        self.dt = 1.0 / self.rate
        self.lag = int(round(op.latency_s * self.rate))
        self.warm = int(round(cfg.warmup_s * self.rate))
        self.guidance_every = max(1, int(round(self.rate / 10.0)))  # the guidance node's 10 Hz
        self.action = None
        self.corrections: list[float] = []  # mean ‖Δx − Δx_input‖ per keypoint of each DexGen action

    def deliver(self, k: int) -> None:
        """Frame k of the glove stream (capture time k/rate − warmup) arrives `lag` frames later, unless dropped."""
        kc = k - self.lag
        if kc < 0 or self.glove.dropped(kc):
            return
        msg = self.glove.sample(kc / self.rate - self.cfg.warmup_s, seq=kc).to_message()
        if self.node._plausible("glove/frame", msg) is None:  # the bus gate of the node's glove reader
            self._glove_in.value = msg

    def warm_up(self) -> None:
        """The stream was running before the trial started: the retargeter's filter has settled."""
        for k in range(self.warm):
            self.deliver(k)
            self.node.tick(self.dt)

    def decide(self, f: int, world):
        """Frame f of the trial through the chain: the robot node's decision for this physics step."""
        from teleop_app.nodes.robot import decide

        self.deliver(self.warm + f)
        command = self.node.tick(self.dt)
        if self.gnode is not None and f % self.guidance_every == 0:
            self.gnode._robot.value = robot_state(world)
            self.gnode._teleop.value = command
            out = self.gnode.tick()
            if out is not None:
                self.action = out
                offsets = out["keypoint_offsets"] - out["input_offsets"]
                self.corrections.append(float(np.linalg.norm(offsets, axis=-1).mean()))
        return decide(command, self.action, self.app_config, default_assist=self.assisted)

    def apply(self, world, decision) -> None:
        """The decision into the world, then one physics step of a frame."""
        if decision.hand_q is not None:
            world.set_hand_target(decision.hand_q)
        if decision.wrist_pose is not None:
            world.set_wrist_pose(*decision.wrist_pose, interpolate=True)
        world.step(self.dt)

    def correction_mm(self) -> float:
        return 1e3 * float(np.mean(self.corrections)) if self.corrections else 0.0


def trial_seed(cfg: TasksEvalConfig, task_name: str, trial: int) -> int:
    """Shared by both conditions; independent of which other tasks run."""
    return cfg.seed * 1_000_003 + (sum(map(ord, task_name)) * 7919) % 100_000 * 1000 + trial


def run_episode(task_name: str, trial: int, condition: str, max_frames: int | None = None) -> dict[str, Any]:
    """One trial of one task under one condition (in a worker set up by `_init_worker`)."""
    from teleop_app.trials.fall import FallDetector, FallDetectorConfig

    cfg: TasksEvalConfig = _W["cfg"]
    task = get_task(task_name)
    assisted = condition == "teleop+dexgen"
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}")
    seed = trial_seed(cfg, task_name, trial)
    rng = np.random.default_rng([seed, 1])
    cache = _cache(task.object_name, cfg)
    world, kin = _world(task.object_name, cfg)
    t0 = time.perf_counter()

    # Start and target grasps; the robot starts holding the start grasp with squeezed targets.
    start = task_start(task, cache, kin, rng)
    i, j = start.start_index, start.target_index
    q_start = start.hand_q_target
    q_goal = start.target_hand_q_target
    world.reset(seed=seed, hand_q=start.hand_q, object_pose=start.object_pose_world(),
                wrist_pose=(start.wrist_pos, start.wrist_quat))
    world.set_hand_target(q_start)
    target = start.target

    # The operator: intent -> human hand -> glove (imperfections from the synthetic adapter).
    times, path = intent_path(q_start, q_goal, cfg)
    inverse: InverseRetargeter = _W["inverse"]
    angles, h = [], None
    for k, q in enumerate(path):
        if h is None or np.abs(q - path[k - 1]).max() > 1e-9:
            h = inverse.solve(q, h)
        angles.append(h)
    op = cfg.operator
    glove = OperatorGlove(times, np.array(angles), op.glove_config(seed), wrist_motion="palm_up")

    # The chain after the glove; the retargeter (mocap wrist) is calibrated against the robot hand's start pose.
    chain = OperatorChain(cfg, glove, assisted, seed, world.hand_base_pose())
    n_frames = int(round(cfg.episode_s * chain.rate)) if max_frames is None else int(max_frames)
    fall = FallDetector(FallDetectorConfig(armed_at_start=True))
    hold_needed = max(1, int(round(cfg.success_hold_s * chain.rate)))
    streak, success_t, fall_t, best = 0, None, None, {"pos_err_m": np.inf, "rot_err_rad": np.inf}

    chain.warm_up()
    for f in range(n_frames):
        chain.apply(world, chain.decide(f, world))
        t = (f + 1) * chain.dt
        snap = snapshot(world, target)
        best = {k2: min(best[k2], snap[k2]) for k2 in best}
        streak = streak + 1 if task.success(snap) else 0
        if success_t is None and streak >= hold_needed:
            success_t = t
        if fall.update(_fall_state(world), t) is not None:
            fall_t = fall.fall.t_s
            break
    episode_len = cfg.episode_s
    ttf = fall_t
    return {
        "task": task_name, "trial": trial, "condition": condition, "seed": seed, "start": i, "target": j,
        "success": success_t is not None, "success_t_s": success_t, "fell": fall_t is not None,
        "time_to_fall_s": ttf, "ttf_norm": 1.0 if ttf is None else min(max(ttf / episode_len, 0.0), 1.0),
        "episode_s": episode_len, "best_pos_err_m": float(best["pos_err_m"]), "best_rot_err_rad": float(best["rot_err_rad"]),
        "correction_mm": chain.correction_mm(),
        "operator_scale": glove.config.scale, "wall_s": time.perf_counter() - t0,
    }


def _fall_state(world) -> dict[str, Any]:
    contacts = world.contacts_summary()
    contacts["palm_pos"] = world.palm_position().tolist()
    return {"object_pos": world.object_pose()[0], "contacts": contacts}


def _job(job: tuple[str, int, str]) -> dict[str, Any]:
    return run_episode(*job)


# ---- the table --------------------------------------------------------------------------------------------------
def summarize(cfg: TasksEvalConfig, episodes: list[dict[str, Any]]):
    """A teleop_app.trials StudySummary (cells per task × condition) from the episode records."""
    from teleop_app.trials.summary import CellSummary, StudySummary

    cells = []
    for t in cfg.tasks:
        for c in CONDITIONS:
            eps = [e for e in episodes if e["task"] == t and e["condition"] == c]
            cell = CellSummary(t, c, c, n=len(eps), n_success=sum(e["success"] for e in eps),
                               n_fall=sum(e["fell"] for e in eps), ttf_norm=[e["ttf_norm"] for e in eps])
            if eps:
                cell.success_rate = cell.n_success / cell.n
                cell.ttf_norm_mean = float(np.mean(cell.ttf_norm))
                cell.ttf_norm_std = float(np.std(cell.ttf_norm))
            cells.append(cell)
    return StudySummary("eval tasks (synthetic operator)", list(cfg.tasks), list(CONDITIONS), cells, len(episodes), [],
                        [])


def rows(cfg: TasksEvalConfig, summary) -> list[dict[str, Any]]:
    out = []
    for cell in summary.cells:
        spec = TASKS[cell.task]
        paper = PAPER_TABLE.get(spec.paper or "", ("", "", "", ""))
        out.append({"task": cell.task, "split": spec.split, "object": spec.object_name, "condition": cell.condition,
                    "n": cell.n, "successes": cell.n_success, "success_rate": cell.success_rate, "falls": cell.n_fall,
                    "ttf_norm_mean": cell.ttf_norm_mean, "ttf_norm_std": cell.ttf_norm_std,
                    "paper_teleop_sr": paper[0], "paper_teleop_ttf": paper[1], "paper_dexgen_sr": paper[2],
                    "paper_dexgen_ttf": paper[3]})
    return out


def markdown_table(cfg: TasksEvalConfig, summary) -> str:
    """The paper's layout, a row per task: SR (k/n) and TTF (mean of time-to-fall / L) per condition, paper beside."""
    lines = []
    for split, title in (("train", "Training objects"), ("held_out", "Held-out objects (controller.world.HELD_OUT_OBJECTS)")):
        names = [t for t in cfg.tasks if TASKS[t].split == split]
        if not names:
            continue
        lines += [f"**{title}**", "",
                  "| task | object | teleop SR | teleop TTF | teleop + DexGen SR | teleop + DexGen TTF | paper teleop SR / TTF "
                  "| paper teleop + DexGen SR / TTF |",
                  "|---|---|---|---|---|---|---|---|"]
        for t in names:
            spec = TASKS[t]
            a, b = summary.cell(t, "teleop"), summary.cell(t, "teleop+dexgen")
            paper = PAPER_TABLE.get(spec.paper or "")
            ptxt = (f"{paper[0]} / {paper[1]}", f"{paper[2]} / {paper[3]}") if paper else ("—", "—")

            def ttf(c) -> str:
                return "—" if c.ttf_norm_mean is None else f"{100 * c.ttf_norm_mean:.0f}%"

            lines.append(f"| {t} | {spec.object_name} | {a.n_success}/{a.n} | {ttf(a)} | {b.n_success}/{b.n} | {ttf(b)} "
                         f"| {ptxt[0]} | {ptxt[1]} |")
        lines.append("")
    lines.append(f"SR: trials whose success criterion held {cfg.success_hold_s:g} s before any fall; TTF: mean of "
                 f"time-to-fall / episode length ({cfg.episode_s:g} s; 1.0 = held to the end). Not implemented: "
                 + "; ".join(NOT_IMPLEMENTED) + ".")
    return "\n".join(lines) + "\n"


def run_episodes(cfg, tasks, object_names, job, label: str, progress: bool) -> list[dict[str, Any]]:
    """Every task × condition × trial through `job`, in a process pool; episodes sorted by task, condition, trial."""
    from controller.evaluation.rollout import grasp_cache, run_pool

    for name in dict.fromkeys(object_names):
        grasp_cache(name, cfg.grasp_cache_dir, cfg.seed)  # build missing caches once here, not in every worker
    # Assisted episodes first: they are the slow ones, so the pool's tail is short.
    jobs = [(t, k, c) for c in reversed(CONDITIONS) for t in tasks for k in range(cfg.trials)]
    if cfg.workers <= 1:
        _init_worker(cfg)
        episodes = [job(j) for j in jobs]
    else:
        episodes = run_pool(_init_worker, (cfg,), job, jobs, cfg.workers, label, progress)
    episodes.sort(key=lambda e: (e["task"], e["condition"], e["trial"]))
    return episodes


def write_csv(path, fields, table_rows) -> None:
    """The table rows as CSV: floats to 4 significant digits, None as empty."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in table_rows:
            w.writerow({k: ("" if v is None else f"{v:.4g}" if isinstance(v, float) else v) for k, v in r.items()})


def run_tasks_eval(cfg: TasksEvalConfig, out_dir: str | Path, progress: bool = True) -> dict[str, Any]:
    """Every task × condition × trial over `workers` processes; writes eval_tasks.{csv,md,json} into out_dir.

    Staged tasks (screwdriver, syringe: teleop_app.eval_tasks.staged) among cfg.tasks run first (their own pool) and
    write eval_staged.{csv,md,json}; their result is under "staged" (or is the whole result when only they ran)."""
    from teleop_app.trials.summary import format_table

    from .staged import STAGED_TASKS, run_staged_eval

    validate(cfg)
    staged = tuple(t for t in cfg.tasks if t in STAGED_TASKS)
    if staged:
        single = tuple(t for t in cfg.tasks if t not in STAGED_TASKS)
        staged_result = run_staged_eval(dataclasses.replace(cfg, tasks=staged), out_dir, progress)
        if not single:
            return {**staged_result, "staged": staged_result, "table": "", "markdown": staged_result["markdown"]}
        result = run_tasks_eval(dataclasses.replace(cfg, tasks=single), out_dir, progress)
        result["staged"] = staged_result
        result["markdown"] += "\n" + staged_result["markdown"]
        return result
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    episodes = run_episodes(cfg, cfg.tasks, [TASKS[t].object_name for t in cfg.tasks], _job, "eval tasks", progress)
    summary = summarize(cfg, episodes)
    table_rows = rows(cfg, summary)
    write_csv(out / "eval_tasks.csv", CSV_FIELDS, table_rows)
    md = markdown_table(cfg, summary)
    (out / "eval_tasks.md").write_text(md)
    text = format_table(summary)
    result = {"table": text, "markdown": md, "rows": table_rows, "episodes": episodes,
              "config": dataclasses.asdict(cfg), "wall_s": time.perf_counter() - t0}
    (out / "eval_tasks.json").write_text(json.dumps(result, indent=1, default=_json_default))
    return result


def _json_default(o):
    if isinstance(o, (np.generic,)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(type(o).__name__)
