"""User-study trials: the study file and counterbalanced order, the trial lifecycle with fall detection, the log and its summary."""
from teleop_app.trials.design import carryover_counts, is_carryover_balanced, is_latin, williams_design
from teleop_app.trials.fall import FallDetector, FallDetectorConfig, FallEvent
from teleop_app.trials.log import LogIssue, TrialLog, TrialLogWriter, read_log
from teleop_app.trials.session import TrialError, TrialSession, TrialSessionConfig, TrialStatus
from teleop_app.trials.study import (
    DEFAULT_CONDITIONS,
    DEFAULT_STUDIES_ROOT,
    TELEOP,
    TELEOP_DEXGEN,
    Study,
    StudyConfig,
    StudyError,
    TrialSlot,
    assist_for_condition,
    make_blind_key,
    resolve_study_dir,
)
from teleop_app.trials.summary import CellSummary, StudySummary, export_csv, format_table, summarize

__all__ = [
    "carryover_counts", "is_carryover_balanced", "is_latin", "williams_design",
    "FallDetector", "FallDetectorConfig", "FallEvent",
    "LogIssue", "TrialLog", "TrialLogWriter", "read_log",
    "TrialError", "TrialSession", "TrialSessionConfig", "TrialStatus",
    "DEFAULT_CONDITIONS", "DEFAULT_STUDIES_ROOT", "TELEOP", "TELEOP_DEXGEN", "Study", "StudyConfig", "StudyError",
    "TrialSlot", "assist_for_condition", "make_blind_key", "resolve_study_dir",
    "CellSummary", "StudySummary", "export_csv", "format_table", "summarize",
]
