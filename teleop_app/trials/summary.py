"""The paper's table from a trial log: success rate and time-to-fall / episode length per task × condition, and a CSV export."""
from __future__ import annotations

import csv
import logging
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from teleop_app.trials.log import TrialLog, read_log
from teleop_app.trials.study import Study, StudyError

log = logging.getLogger(__name__)

CSV_COLUMNS = (
    "trial_id", "participant", "task", "condition", "label", "slot_index", "started_utc", "duration_s",
    "episode_length_s", "outcome", "end_reason", "grasped", "fell", "time_to_fall_s", "ttf_norm", "assist",
    "guidance_strength", "ddim_steps", "mode", "object_name", "version", "commit", "recording", "notes",
)


@dataclass
class CellSummary:
    """One task × condition cell: n counted trials, success rate over them, mean normalised time-to-fall."""

    task: str
    condition: str
    label: str
    n: int = 0  # trials that count (finished, not aborted)
    n_success: int = 0
    n_fall: int = 0
    n_aborted: int = 0  # finished but aborted: listed, not counted
    n_no_grasp: int = 0  # the object was never held ("not started / no grasp"): listed, not counted
    success_rate: float | None = None
    ttf_norm_mean: float | None = None
    ttf_norm_std: float | None = None
    ttf_norm: list[float] = field(default_factory=list)


@dataclass
class StudySummary:
    study: str
    tasks: list[str]
    conditions: list[str]
    cells: list[CellSummary]
    n_trials: int
    incomplete_trials: list[str]  # started, never finished (a crash): not counted
    log_issues: list[str]
    unknown: int = 0  # trials whose task / condition is not in the study file: not counted

    def cell(self, task: str, condition: str) -> CellSummary:
        return next(c for c in self.cells if c.task == task and c.condition == condition)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def trial_condition(study: Study, trial: dict[str, Any]) -> str:
    """The trial's real condition, from its label through the study's key; checked against the one recorded."""
    label = trial.get("label")
    recorded = trial.get("condition")
    cond = study.condition_of(label) if label is not None else study.condition_of(recorded)
    if recorded is not None and recorded != cond:
        log.warning("trial %s: recorded condition %r but its label %r means %r under the study's key; using the key",
                    trial.get("trial_id"), recorded, label, cond)
    return cond


def summarize(study: Study, trial_log: TrialLog | None = None, participant: str | None = None) -> StudySummary:
    """Per task × condition: SR = successes / counted trials; TTF = mean of min(time-to-fall, L) / L, 1.0 without a
    fall; trials never grasped are left out (counted). `participant`: that participant's trials only."""
    tl = trial_log if trial_log is not None else read_log(study.log_path)
    cfg = study.config
    cells = {(t, c): CellSummary(t, c, study.label_of(c)) for t in cfg.tasks for c in cfg.conditions}
    unknown = 0
    trials = [t for t in tl.trials if participant is None or t.get("participant") == participant]
    incomplete = [t for t in tl.incomplete_trials() if participant is None or t.endswith(f"-{participant}")]
    for trial in trials:
        try:
            cond = trial_condition(study, trial)
        except StudyError:
            cond = None
        cell = cells.get((trial.get("task"), cond)) if cond else None
        if cell is None:
            unknown += 1
            log.warning("trial %s has task %r / condition %r outside the study; not counted", trial.get("trial_id"),
                        trial.get("task"), trial.get("label"))
            continue
        if trial.get("outcome") == "aborted":
            cell.n_aborted += 1
            continue
        if trial.get("grasped") is False:  # logs from before the grasp test have no such field: counted as before
            cell.n_no_grasp += 1
            continue
        cell.n += 1
        cell.n_success += trial.get("outcome") == "success"
        cell.n_fall += bool(trial.get("fell"))
        # Recomputed from the raw numbers rather than trusting the stored ratio: the study's L is the definition.
        ep = float(trial.get("episode_length_s") or cfg.episode_length_s)
        ttf = trial.get("time_to_fall_s")
        cell.ttf_norm.append(1.0 if ttf is None else min(max(float(ttf) / ep, 0.0), 1.0))
    for cell in cells.values():
        if cell.n:
            cell.success_rate = cell.n_success / cell.n
            mean = sum(cell.ttf_norm) / cell.n
            cell.ttf_norm_mean = mean
            cell.ttf_norm_std = math.sqrt(sum((x - mean) ** 2 for x in cell.ttf_norm) / cell.n)
    name = cfg.name if participant is None else f"{cfg.name} (participant {participant})"
    return StudySummary(name, list(cfg.tasks), list(cfg.conditions), list(cells.values()), len(trials),
                        incomplete, [str(i) for i in tl.issues], unknown)


def format_table(summary: StudySummary) -> str:
    """The summary as a text table: a row per task, SR / TTF / n per condition (conditions unblinded)."""

    def num(x: float | None) -> str:
        return "  -  " if x is None else f"{x:5.2f}"

    head = ["task"] + [f"{c}: SR   TTF    n" for c in summary.conditions]
    task_w = max([len("task")] + [len(t) for t in summary.tasks])
    col_w = max(len(h) for h in head[1:])
    lines = ["  ".join([head[0].ljust(task_w)] + [h.rjust(col_w) for h in head[1:]])]
    for t in summary.tasks:
        row = [t.ljust(task_w)]
        for c in summary.conditions:
            cell = summary.cell(t, c)
            row.append(f"{num(cell.success_rate)} {num(cell.ttf_norm_mean)} {cell.n:4d}".rjust(col_w))
        lines.append("  ".join(row))
    foot = [f"SR: success rate; TTF: time-to-fall / episode length (1.0 = held to the end); n: trials counted. "
            f"{summary.n_trials} finished trials in the log (study {summary.study})."]
    aborted = sum(c.n_aborted for c in summary.cells)
    if aborted:
        foot.append(f"{aborted} aborted trials not counted.")
    no_grasp = sum(c.n_no_grasp for c in summary.cells)
    if no_grasp:
        foot.append(f"{no_grasp} trials excluded: not started / no grasp (the object was never held).")
    if summary.incomplete_trials:
        foot.append(f"{len(summary.incomplete_trials)} trials never finished (not counted): "
                    f"{', '.join(summary.incomplete_trials[:5])}")
    if summary.unknown:
        foot.append(f"{summary.unknown} trials outside the study's tasks/conditions not counted.")
    if summary.log_issues:
        foot.append(f"{len(summary.log_issues)} damaged log lines skipped: {summary.log_issues[0]}")
    return "\n".join(lines + [""] + foot)


def export_csv(study_dir: str | Path, out: str | Path, participant: str | None = None) -> int:
    """Write one CSV row per finished trial (conditions unblinded, settings flattened) and the summary table beside
    it (`<out>.summary.txt`); `participant`: that participant's trials only. Returns the row count."""
    study = Study.load(study_dir)
    tl = read_log(study.log_path)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with open(out, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for trial in tl.trials:
            if participant is not None and trial.get("participant") != participant:
                continue
            app = (trial.get("settings") or {}).get("app_config") or {}
            sw = trial.get("software") or {}
            try:
                cond = trial_condition(study, trial)
            except StudyError:
                cond = trial.get("condition", "")
            row = {k: trial.get(k) for k in CSV_COLUMNS}
            row.update(
                condition=cond, assist=app.get("assist"), guidance_strength=app.get("guidance_strength"),
                ddim_steps=app.get("ddim_steps"), mode=app.get("mode"),
                # What the robot simulated; the console's request only for a log from before robots reported it.
                object_name=trial.get("object_name") or app.get("object_name"),
                version=sw.get("version"), commit=sw.get("commit"), notes=" | ".join(tl.notes_of(trial["trial_id"])),
            )
            w.writerow({k: "" if v is None else v for k, v in row.items()})
            n += 1
    summary_path = summary_path_for(out)
    summary_path.write_text(format_table(summarize(study, tl, participant)) + "\n", encoding="utf-8")
    log.info("exported %d trials of study %r%s to %s (summary: %s)", n, study.config.name,
             "" if participant is None else f", participant {participant}", out, summary_path)
    return n


def summary_path_for(csv_path: str | Path) -> Path:
    """Where export_csv puts the summary table: beside the CSV, `<name>.summary.txt`."""
    p = Path(csv_path)
    return p.with_name(p.stem + ".summary.txt")
