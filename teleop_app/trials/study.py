"""A user study on disk: `study.json` (tasks, conditions, blinding key, timings, participants) and the per-participant order."""
from __future__ import annotations

import json
import logging
import os
import random
import re
import string
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from teleop_app.trials.design import williams_design
from teleop_app.trials.fall import FallDetectorConfig

log = logging.getLogger(__name__)

# The repository's studies/ folder (git-ignored: study data never goes into the repository).
DEFAULT_STUDIES_ROOT = Path(__file__).resolve().parents[2] / "studies"
STUDY_FILE = "study.json"
LOG_FILE = "trials.jsonl"
RECORDINGS_DIR = "trials"
STUDY_FORMAT = "dexgen.study"
STUDY_VERSION = 1

TELEOP = "teleop"
TELEOP_DEXGEN = "teleop+dexgen"
DEFAULT_CONDITIONS = (TELEOP, TELEOP_DEXGEN)
# Which conditions run with DexGen assist on; a condition not listed here is looked up by its "+dexgen" suffix.
ASSIST_OF_CONDITION = {TELEOP: False, TELEOP_DEXGEN: True}
DESIGNS = ("blocked", "cells")

_ID_RE = re.compile(r"^[A-Za-z0-9_\-.+]+$")

# Task names of the console's own list before the app had one task vocabulary (teleop_app.tasks.catalog.TASKS):
# studies, trial logs and saved console settings written then load as the tasks they meant.
RENAMED_TASKS: dict[str, str] = {
    "reorient_large_palm_up": "reorient_large_up",
    "reorient_large_palm_down": "reorient_large_down",
    "reorient_small_palm_up": "reorient_small_up",
    "reorient_small_palm_down": "reorient_small_down",
    "functional_grasp_normal": "func_grasp",
    "functional_grasp_horizontal": "func_grasp_horizontal",
}


class StudyError(ValueError):
    """A study file or a request that does not fit the study (unknown participant, task, condition)."""


def check_id(kind: str, value: str) -> str:
    """Ids end up in file names and CSV cells: letters, digits and `_-.+` only."""
    if not isinstance(value, str) or not _ID_RE.match(value) or value in (".", ".."):
        raise StudyError(f"{kind} {value!r} must be non-empty and use only letters, digits and _-.+")
    return value


def current_task_name(task: str) -> str:
    """A task name as the app names it now: an old name (RENAMED_TASKS) mapped, any other returned unchanged."""
    return RENAMED_TASKS.get(task, task)


def assist_for_condition(condition: str) -> bool:
    """Whether a condition runs with DexGen assist on (teleop: off, teleop+dexgen: on)."""
    if condition in ASSIST_OF_CONDITION:
        return ASSIST_OF_CONDITION[condition]
    return "dexgen" in condition


@dataclass
class StudyConfig:
    """Everything that defines a study; stored as `study.json` in the study folder."""

    name: str
    tasks: list[str]
    conditions: list[str] = field(default_factory=lambda: list(DEFAULT_CONDITIONS))
    participants: list[str] = field(default_factory=list)
    episode_length_s: float = 60.0  # time-to-fall is normalised by this; a trial ends when it runs out
    familiarization_s: float = 1800.0  # the paper gives each user 30 minutes per system before evaluation
    # Blinding: the GUI shows only the labels; blind_key (label -> condition) stays in this file.
    blinded: bool = False
    blind_key: dict[str, str] = field(default_factory=dict)
    # blocked: conditions in blocks (familiarize, then every task), condition order and task order from
    # Williams squares; cells: one Williams square over all task × condition cells.
    design: str = "blocked"
    repetitions: int = 1  # trials per task × condition cell, run back to back
    fall: FallDetectorConfig = field(default_factory=FallDetectorConfig)
    created_utc: str = ""
    notes: str = ""

    def __post_init__(self) -> None:
        check_id("study name", self.name)
        self.tasks = [check_id("task", t) for t in self.tasks]
        self.conditions = [check_id("condition", c) for c in self.conditions]
        self.participants = [check_id("participant", p) for p in self.participants]
        for kind, items in (("task", self.tasks), ("condition", self.conditions), ("participant", self.participants)):
            if len(set(items)) != len(items):
                raise StudyError(f"duplicate {kind}s in {items}")
        if not self.tasks or not self.conditions:
            raise StudyError("a study needs at least one task and one condition")
        if self.design not in DESIGNS:
            raise StudyError(f"design {self.design!r} not in {DESIGNS}")
        if self.episode_length_s <= 0 or self.familiarization_s < 0 or self.repetitions < 1:
            raise StudyError("need episode_length_s > 0, familiarization_s >= 0 and repetitions >= 1")
        if isinstance(self.fall, Mapping):
            self.fall = FallDetectorConfig.from_dict(self.fall)
        if self.blinded:
            if not self.blind_key:
                self.blind_key = make_blind_key(self.conditions)
            if sorted(self.blind_key.values()) != sorted(self.conditions) or any(
                lab in self.conditions for lab in self.blind_key
            ):
                raise StudyError(f"blind_key {self.blind_key} must map distinct labels to the conditions {self.conditions}")
        elif self.blind_key:
            raise StudyError("blind_key given but blinded is false")
        if not self.created_utc:
            self.created_utc = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        return {"format": STUDY_FORMAT, "v": STUDY_VERSION, **d}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StudyConfig:
        d = dict(d)
        fmt, v = d.pop("format", STUDY_FORMAT), d.pop("v", STUDY_VERSION)
        if fmt != STUDY_FORMAT or v != STUDY_VERSION:
            raise StudyError(f"not a v{STUDY_VERSION} study file (format={fmt!r}, v={v!r})")
        if isinstance(d.get("tasks"), list):
            d["tasks"] = [current_task_name(t) if isinstance(t, str) else t for t in d["tasks"]]
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise StudyError(f"unknown study keys: {sorted(unknown)}")
        try:
            return cls(**d)
        except TypeError as exc:
            raise StudyError(f"bad study file: {exc}") from None


def make_blind_key(conditions: Sequence[str], rng: random.Random | None = None) -> dict[str, str]:
    """A random label -> condition key with labels A, B, ...; shuffled so the label says nothing about the condition."""
    if len(conditions) > len(string.ascii_uppercase):
        raise StudyError("at most 26 conditions can be blinded")
    shuffled = list(conditions)
    (rng or random.SystemRandom()).shuffle(shuffled)
    return {string.ascii_uppercase[i]: c for i, c in enumerate(shuffled)}


@dataclass(frozen=True)
class TrialSlot:
    """One planned trial of a participant: its position in the order, task, condition and the label shown."""

    index: int
    task: str
    condition: str
    label: str  # what the GUI shows: the blinded label, or the condition itself when not blinded
    repetition: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def resolve_study_dir(study: str | Path, root: str | Path | None = None) -> Path:
    """A study folder from a CLI argument: a path (anything with a separator, or an existing folder) or a name under studies/."""
    s = str(study)
    p = Path(s)
    if os.sep in s or "/" in s or p.is_dir() or s.startswith("."):
        return p.resolve()
    return (Path(root) if root is not None else DEFAULT_STUDIES_ROOT).resolve() / check_id("study name", s)


class Study:
    """A study folder: the config, the log and recordings beside it, and the counterbalanced order."""

    def __init__(self, directory: str | Path, config: StudyConfig) -> None:
        self.dir = Path(directory)
        self.config = config

    @property
    def study_path(self) -> Path:
        return self.dir / STUDY_FILE

    @property
    def log_path(self) -> Path:
        return self.dir / LOG_FILE

    @property
    def recordings_dir(self) -> Path:
        return self.dir / RECORDINGS_DIR

    @classmethod
    def create(cls, directory: str | Path, config: StudyConfig, *, overwrite: bool = False) -> Study:
        """Write a new study folder; refuses an existing study.json unless overwrite (its log is never touched)."""
        study = cls(directory, config)
        if study.study_path.exists() and not overwrite:
            raise FileExistsError(f"{study.study_path} exists; a study's file is not replaced (its key and order matter)")
        study.dir.mkdir(parents=True, exist_ok=True)
        study.recordings_dir.mkdir(exist_ok=True)
        study.save()
        log.info("study %r created at %s (%d tasks, %d conditions, %d participants%s)", config.name, study.dir,
                 len(config.tasks), len(config.conditions), len(config.participants),
                 ", blinded" if config.blinded else "")
        return study

    @classmethod
    def load(cls, directory: str | Path) -> Study:
        path = Path(directory) / STUDY_FILE
        if not path.is_file():
            raise FileNotFoundError(f"no study at {Path(directory)} (missing {STUDY_FILE})")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise StudyError(f"{path} is not valid JSON: {exc}") from None
        return cls(path.parent, StudyConfig.from_dict(data))

    def save(self) -> None:
        """Write study.json atomically (a crash mid-write leaves the old file, never half of one)."""
        tmp = self.study_path.with_suffix(".json.tmp")
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(self.config.to_dict(), f, indent=2, sort_keys=False)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.study_path)

    def add_participant(self, participant: str) -> int:
        """Append a participant (their order follows from their position) and save; returns that position."""
        check_id("participant", participant)
        if participant not in self.config.participants:
            self.config.participants.append(participant)
            self.save()
        return self.config.participants.index(participant)

    # --- blinding -------------------------------------------------------------------------------------------

    def label_of(self, condition: str) -> str:
        """The label the GUI shows for a condition (itself when the study is not blinded)."""
        self._check_condition(condition)
        if not self.config.blinded:
            return condition
        return next(lab for lab, c in self.config.blind_key.items() if c == condition)

    def condition_of(self, label_or_condition: str) -> str:
        """The real condition behind a label; a condition name is returned as is."""
        if self.config.blinded and label_or_condition in self.config.blind_key:
            return self.config.blind_key[label_or_condition]
        return self._check_condition(label_or_condition)

    @property
    def labels(self) -> list[str]:
        """What a GUI offers as conditions: the labels in order, or the conditions when not blinded."""
        return sorted(self.config.blind_key) if self.config.blinded else list(self.config.conditions)

    def _check_condition(self, condition: str) -> str:
        if condition not in self.config.conditions:
            choices = self.labels if self.config.blinded else self.config.conditions
            raise StudyError(f"unknown condition {condition!r}; this study has {choices}")
        return condition

    def check_task(self, task: str) -> str:
        if task not in self.config.tasks:
            raise StudyError(f"unknown task {task!r}; this study has {self.config.tasks}")
        return task

    # --- order ----------------------------------------------------------------------------------------------

    def order(self, participant: str) -> list[TrialSlot]:
        """The participant's counterbalanced trial order (their row of the design follows their position in the list)."""
        try:
            k = self.config.participants.index(participant)
        except ValueError:
            raise StudyError(f"unknown participant {participant!r}; this study has {self.config.participants} "
                             f"(add one with Study.add_participant / `dexgen trials add-participant`)") from None
        cfg = self.config
        if cfg.design == "cells":
            cells = [(t, c) for t in cfg.tasks for c in cfg.conditions]
            rows = williams_design(len(cells))
            pairs = [cells[i] for i in rows[k % len(rows)]]
        else:
            c_rows, t_rows = williams_design(len(cfg.conditions)), williams_design(len(cfg.tasks))
            pairs = []
            for b, ci in enumerate(c_rows[k % len(c_rows)]):
                # Shift the task row per block, so the task order differs between a participant's blocks too.
                pairs += [(cfg.tasks[ti], cfg.conditions[ci]) for ti in t_rows[(k + b) % len(t_rows)]]
        slots: list[TrialSlot] = []
        for task, cond in pairs:
            for rep in range(cfg.repetitions):
                slots.append(TrialSlot(len(slots), task, cond, self.label_of(cond), rep))
        return slots


def open_study(spec: str, tasks: Sequence[str]) -> Study:
    """The study named (under studies/) or at a path; a missing one is created with `tasks` (the console passes the
    operator tasks) and one participant, P01."""
    directory = resolve_study_dir(spec)
    if not (directory / STUDY_FILE).is_file():
        name = re.sub(r"[^A-Za-z0-9_\-.+]", "_", directory.name) or "study"
        cfg = StudyConfig(name=name, tasks=list(tasks), participants=["P01"])
        try:
            Study.create(directory, cfg)
            log.info("trials: created study %r at %s (add participants in the trial panel)", name, directory)
        except FileExistsError:
            pass  # another console created it a moment ago
    return Study.load(directory)
