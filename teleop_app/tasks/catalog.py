"""The operator tasks (the paper's real-world atomic skills, in simulation): what the operator must do, and when it
counts as done.

Every task starts with the object already in the hand in a grasp from the object's grasp cache and names a target
grasp from the same cache (object pose in the hand frame + finger joints). The paper starts its reorientation
trials with the object in the air over the palm and its grasp trials from a pinch; here the start grasp stands for
that, chosen per kind (a fingertip grasp for the functional grasp). Success: the task's criterion holds on the true
simulated state for `hold_s` in a row before the object falls. Time-to-fall: the fall detector of the user-study
logger (`teleop_app.trials.fall`), normalised by the episode length (1.0 without a fall).
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Mapping

import numpy as np

from controller.grasps import GraspCache, GraspGenConfig, HoldCheckConfig, squeeze_targets
from controller.world import HELD_OUT_OBJECTS, PALM_UP_QUAT
from controller.world.allegro import PALM_CENTER_M
from controller.world.transforms import matrix_to_quat, quat_angle, quat_multiply, quat_to_matrix

# Wrist orientations of the robot hand (columns: hand x = palm normal, y = thumb side, z = fingers, in the world).
_PALM_DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
_SIDE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # palm toward −y: the hand on its side
WRIST_QUATS: dict[str, np.ndarray] = {
    "palm_up": np.asarray(PALM_UP_QUAT, dtype=float),
    "palm_down": matrix_to_quat(_PALM_DOWN),
    "side": matrix_to_quat(_SIDE),
}
WRIST_POS = (0.45, 0.0, 0.6)  # high above the table (top at 0.25 m), as the Anygrasp task: a drop is a drop


# ---- success criteria: pure functions of a state snapshot ------------------------------------------------------
# A snapshot: pos_err_m (object position vs target, hand frame), rot_err_rad (object orientation vs target),
# hand_q_err_rad (L2 over the 16 joints vs the target grasp), tip_contacts (fingertips touching the object, 0..4),
# palm_contact (bool).

REORIENT_ROT_RAD = 0.3
REORIENT_POS_M = 0.03
REGRASP_POS_M = 0.015
REGRASP_ROT_RAD = 0.35
REGRASP_Q_RAD = 0.5
FUNCTIONAL_POS_M = 0.015
FUNCTIONAL_ROT_RAD = 0.5


def reorient_success(s: Mapping[str, float]) -> bool:
    """Reorientation: the object's orientation in the hand within 0.3 rad of the target (and within 3 cm of it)."""
    return s["rot_err_rad"] < REORIENT_ROT_RAD and s["pos_err_m"] < REORIENT_POS_M


def regrasp_success(s: Mapping[str, float], symmetric: bool = False) -> bool:
    """Regrasp: the whole target grasp — object within 1.5 cm and 0.35 rad (orientation ignored for a ball) and the
    fingers within 0.5 rad (L2) of the target joints (the Anygrasp reach test)."""
    rot_ok = symmetric or s["rot_err_rad"] < REGRASP_ROT_RAD
    return s["pos_err_m"] < REGRASP_POS_M and rot_ok and s["hand_q_err_rad"] < REGRASP_Q_RAD


def functional_success(s: Mapping[str, float]) -> bool:
    """Functional (power) grasp of the handle: the object within 1.5 cm and 0.5 rad of the target power grasp and held
    by the palm or by at least three fingertips."""
    held = bool(s["palm_contact"]) or s["tip_contacts"] >= 3
    return s["pos_err_m"] < FUNCTIONAL_POS_M and s["rot_err_rad"] < FUNCTIONAL_ROT_RAD and held


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    name: str
    kind: str  # reorient | regrasp | functional
    object_name: str
    wrist: str  # palm_up | palm_down | side
    description: str
    paper: str | None = None  # the column of the paper's Table (real world) this stands for
    symmetric: bool = False  # orientation does not count (a ball)

    @property
    def split(self) -> str:
        return "held_out" if self.object_name in HELD_OUT_OBJECTS else "train"

    def success(self, s: Mapping[str, float]) -> bool:
        if self.kind == "reorient":
            return reorient_success(s)
        if self.kind == "regrasp":
            return regrasp_success(s, self.symmetric)
        return functional_success(s)


TASKS: dict[str, TaskSpec] = {t.name: t for t in (
    TaskSpec("reorient_large_up", "reorient", "cube_large", "palm_up", "turn a 7 cm cube 0.5-1 rad, palm up",
             "Reorient Large (Up)"),
    TaskSpec("reorient_small_up", "reorient", "cube_small", "palm_up", "turn a 4 cm cube 0.5-1 rad, palm up",
             "Reorient Small (Up)"),
    TaskSpec("reorient_large_down", "reorient", "cube_large", "palm_down", "turn a 7 cm cube 0.5-1 rad, palm down",
             "Reorient Large (Down)"),
    TaskSpec("reorient_small_down", "reorient", "cube_small", "palm_down", "turn a 4 cm cube 0.5-1 rad, palm down",
             "Reorient Small (Down)"),
    TaskSpec("func_grasp", "functional", "screwdriver", "palm_up",
             "fingertip grasp -> power grasp on the screwdriver handle, hand palm up (tool lying horizontal)",
             "Func Grasp"),
    TaskSpec("func_grasp_horizontal", "functional", "screwdriver", "side",
             "fingertip grasp -> power grasp on the screwdriver handle, hand on its side", "Func Grasp (Horizontal)"),
    TaskSpec("func_grasp_pen", "functional", "pen", "palm_up", "fingertip grasp -> power grasp on a pen, palm up"),
    TaskSpec("regrasp_ball", "regrasp", "ball", "palm_up", "reach a target grasp (object pose + fingers) of a 7 cm ball",
             "Regrasp (Ball)", symmetric=True),
    TaskSpec("regrasp_cylinder", "regrasp", "cylinder", "palm_up", "reach a target grasp of a 6 cm cylinder",
             "Regrasp (Cylinder)"),
    # Held out of DexGen's training objects (controller.world.HELD_OUT_OBJECTS): reported separately.
    TaskSpec("reorient_medium_up", "reorient", "cube_medium", "palm_up", "turn a 5.5 cm cube, palm up (held-out)"),
    TaskSpec("reorient_medium_down", "reorient", "cube_medium", "palm_down",
             "turn a 5.5 cm cube, palm down (held-out)"),
    TaskSpec("regrasp_capsule", "regrasp", "capsule", "palm_up", "reach a target grasp of a capsule (held-out)"),
    TaskSpec("reorient_box_flat_up", "reorient", "box_flat", "palm_up", "turn a flat box, palm up (held-out)"),
)}
DEFAULT_TASKS: tuple[str, ...] = tuple(TASKS)

# The paper's Table (real world, 2 users): (teleop SR, teleop TTF, teleop+DexGen SR, teleop+DexGen TTF).
PAPER_TABLE: dict[str, tuple[str, str, str, str]] = {
    "Reorient Large (Up)": ("0/20", "<5.0%", "12/20", "75%"),
    "Reorient Small (Up)": ("0/20", "<5.0%", "13/20", "79%"),
    "Reorient Large (Down)": ("0/20", "<5.0%", "10/20", "63%"),
    "Reorient Small (Down)": ("0/20", "<5.0%", "9/20", "58%"),
    "Func Grasp": ("0/10", "<5.0%", "7/10", "87%"),
    "Func Grasp (Horizontal)": ("1/10", "<10.0%", "6/10", "80%"),
    "Regrasp (Ball)": ("0/10", "<5.0%", "5/10", "78%"),
    "Regrasp (Cylinder)": ("0/10", "<5.0%", "5/10", "74%"),
}
# What of the paper's long-horizon tool tasks is still missing; the tasks themselves run as the staged tasks
# `screwdriver` and `syringe` (teleop_app.evaluation.staged, docs/eval_tasks.md).
NOT_IMPLEMENTED = ("the tool tasks' pick-up from the table with the arm, a bolt to tighten, plunger travel "
                   "(screwdriver and syringe run as staged tasks, table eval_staged.md)",)


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; known: {', '.join(TASKS)}") from None


# ---- start and target grasps -----------------------------------------------------------------------------------
PALM_CENTER = np.asarray(PALM_CENTER_M, dtype=float)


def grasp_metric(cache: GraspCache, i: int, cand: np.ndarray) -> np.ndarray:
    m = GraspGenConfig()
    return (m.metric_w_q * np.linalg.norm(cache.hand_q[cand] - cache.hand_q[i], axis=1)
            + m.metric_w_pos * np.linalg.norm(cache.object_pos[cand] - cache.object_pos[i], axis=1)
            + m.metric_w_rot * quat_angle(cache.object_quat[cand], cache.object_quat[i]))


def _rot(cache: GraspCache, i: int, cand: np.ndarray) -> np.ndarray:
    return quat_angle(cache.object_quat[cand], cache.object_quat[i])


def select_grasps(task: TaskSpec, cache: GraspCache, rng: np.random.Generator, tries: int = 50,
                  k: int = 8) -> tuple[int, int]:
    """(start, target) grasp indices for one trial; the start never already satisfies the criterion."""
    n = len(cache)
    everyone = np.arange(n)
    palm_dist = np.linalg.norm(cache.object_pos - PALM_CENTER, axis=1)
    for _ in range(tries):
        if task.kind == "functional":  # start from a fingertip grasp: the object in the far half from the palm
            far = np.flatnonzero(palm_dist >= np.median(palm_dist))
            i = int(rng.choice(far))
        else:
            i = int(rng.integers(n))
        cand = everyone[everyone != i]
        d = grasp_metric(cache, i, cand)
        rot = _rot(cache, i, cand)
        dpos = np.linalg.norm(cache.object_pos[cand] - cache.object_pos[i], axis=1)
        dq = np.linalg.norm(cache.hand_q[cand] - cache.hand_q[i], axis=1)
        if task.kind == "reorient":
            ok = (rot >= 0.5) & (rot <= 1.0) & (dpos < REORIENT_POS_M)
            order = np.argsort(np.where(ok, d, np.inf))
        elif task.kind == "regrasp":
            already = (dpos < REGRASP_POS_M) & (task.symmetric | (rot < REGRASP_ROT_RAD)) & (dq < REGRASP_Q_RAD)
            ok = (d >= 0.5) & (d <= 1.5) & ~already
            order = np.argsort(np.where(ok, d, np.inf))
        else:  # functional: the most palm-ward grasp nearby, at least 1 cm closer to the palm than the start
            ok = (d <= 2.0) & (rot < FUNCTIONAL_ROT_RAD) & (palm_dist[cand] <= palm_dist[i] - 0.01)
            order = np.argsort(np.where(ok, palm_dist[cand], np.inf))
        good = order[ok[order]][:k]
        if len(good):
            return i, int(cand[rng.choice(good)])
    raise ValueError(f"task {task.name}: no start/target pair in the {cache.object_name} grasp cache ({n} grasps) "
                     f"after {tries} tries")


def snapshot(world, target: tuple[np.ndarray, np.ndarray, np.ndarray]) -> dict[str, float]:
    """The success criteria's inputs from a World and the target grasp (object pos, quat in the hand, hand q)."""
    pos, quat = world.object_pose_in_hand()
    gp, gq, gh = target
    c = world.contacts_summary()
    return {"pos_err_m": float(np.linalg.norm(pos - gp)), "rot_err_rad": float(quat_angle(quat, gq)),
            "hand_q_err_rad": float(np.linalg.norm(world.hand_q - gh)),
            "tip_contacts": int(sum(c["fingertip_contact"])), "palm_contact": bool(c["palm_contact"])}


SuccessFn = Callable[[Mapping[str, float]], bool]


# ---- a task's start: shared by `dexgen eval tasks` and the app's robot node --------------------------------------
@dataclasses.dataclass(frozen=True)
class TaskStart:
    """Where one trial of a task starts: the object in the hand in the start grasp (squeezed targets so the PD
    presses), the wrist at the task's palm orientation, and the target grasp the operator must reach."""

    task: str
    object_name: str
    wrist: str
    start_index: int
    target_index: int
    hand_q: np.ndarray  # the start grasp's joints
    hand_q_target: np.ndarray  # its squeezed targets
    object_pos_hand: np.ndarray  # start object pose in the hand base frame
    object_quat_hand: np.ndarray
    wrist_pos: np.ndarray  # world
    wrist_quat: np.ndarray
    target: tuple[np.ndarray, np.ndarray, np.ndarray]  # target grasp: object pos, quat (hand frame), hand q
    target_hand_q_target: np.ndarray  # the target grasp's squeezed targets (where an operator's intent goes)

    def object_pose_world(self, wrist_pos: np.ndarray | None = None, wrist_quat: np.ndarray | None = None
                          ) -> tuple[np.ndarray, np.ndarray]:
        """The start object pose in the world for a hand base at (wrist_pos, wrist_quat) (default: the task's)."""
        p = self.wrist_pos if wrist_pos is None else np.asarray(wrist_pos, dtype=float)
        q = self.wrist_quat if wrist_quat is None else np.asarray(wrist_quat, dtype=float)
        return p + quat_to_matrix(q) @ self.object_pos_hand, quat_multiply(q, self.object_quat_hand)

    def summary(self) -> dict[str, object]:
        """Plain fields for a message or a log row: what the trial simulated."""
        gp, gq, gh = self.target
        return {"task": self.task, "object_name": self.object_name, "wrist": self.wrist,
                "start_index": self.start_index, "target_index": self.target_index,
                "target_object_pos": [float(x) for x in gp], "target_object_quat": [float(x) for x in gq],
                "target_hand_q": [float(x) for x in gh],
                "start_hand_q_target": [float(x) for x in self.hand_q_target],
                "target_hand_q_target": [float(x) for x in self.target_hand_q_target]}

    # The arrays of a start and their lengths: what to_dict writes and from_dict checks.
    _VECTORS = {"hand_q": 16, "hand_q_target": 16, "object_pos_hand": 3, "object_quat_hand": 4, "wrist_pos": 3,
                "wrist_quat": 4, "target_hand_q_target": 16}

    def to_dict(self) -> dict[str, object]:
        """The whole start as plain lists (msgpack, JSON): a recording carries it so its replay starts here."""
        gp, gq, gh = self.target
        return {"task": self.task, "object_name": self.object_name, "wrist": self.wrist,
                "start_index": int(self.start_index), "target_index": int(self.target_index),
                **{k: [float(x) for x in getattr(self, k)] for k in self._VECTORS},
                "target": [[float(x) for x in gp], [float(x) for x in gq], [float(x) for x in gh]]}

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> TaskStart:
        """A start from `to_dict`'s form; ValueError naming the field when it is not one (the task must be known
        and the object its object; every array finite and of its length)."""
        if not isinstance(d, Mapping):
            raise ValueError(f"a task start is a map, got {type(d).__name__}")
        task = d.get("task")
        if task not in TASKS:
            raise ValueError(f"task start: unknown task {task!r}")
        spec = TASKS[task]
        if d.get("object_name") != spec.object_name or d.get("wrist") != spec.wrist:
            raise ValueError(f"task start: {task} is {spec.object_name} {spec.wrist}, got "
                             f"{d.get('object_name')!r} {d.get('wrist')!r}")

        def vector(value: object, n: int, name: str) -> np.ndarray:
            try:
                v = np.asarray(value, dtype=float)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"task start: {name} is not numbers ({exc})") from None
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ValueError(f"task start: {name} must be {n} finite numbers, got shape {v.shape}")
            return v

        idx = [d.get("start_index"), d.get("target_index")]
        if not all(isinstance(i, int) and not isinstance(i, bool) for i in idx):
            raise ValueError(f"task start: start_index and target_index must be ints, got {idx}")
        target = d.get("target")
        if not isinstance(target, (list, tuple)) or len(target) != 3:
            raise ValueError("task start: target must be [object pos, object quat, hand q]")
        v = {k: vector(d.get(k), n, k) for k, n in cls._VECTORS.items()}
        for k in ("object_quat_hand", "wrist_quat"):
            if abs(np.linalg.norm(v[k]) - 1.0) > 1e-3:
                raise ValueError(f"task start: {k} is not a unit quaternion")
        return cls(task, spec.object_name, spec.wrist, idx[0], idx[1], **v,
                   target=(vector(target[0], 3, "target pos"), vector(target[1], 4, "target quat"),
                           vector(target[2], 16, "target hand q")))


def task_start(task: TaskSpec, cache: GraspCache, kin, rng: np.random.Generator) -> TaskStart:
    """Choose a trial's start and target grasps (`select_grasps`) and the start's squeezed targets."""
    i, j = select_grasps(task, cache, rng)
    start, goal = cache.grasp(i), cache.grasp(j)
    squeeze = HoldCheckConfig(tip_squeeze_m=0.02)
    return TaskStart(task.name, task.object_name, task.wrist, i, j, start.hand_q,
                     squeeze_targets(kin, start, squeeze), start.object_pos,
                     start.object_quat, np.asarray(WRIST_POS, dtype=float), WRIST_QUATS[task.wrist],
                     (goal.object_pos, goal.object_quat, goal.hand_q), squeeze_targets(kin, goal, squeeze))
