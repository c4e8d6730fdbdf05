"""The console's settings as data: what the operator sets (`ConsoleSettings`) and how it travels as app_config."""
from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from controller.vocabulary import (
    COMMAND_MOTIONS,
    DEFAULT_COMMAND_FILTER,
    DEFAULT_COMMAND_MOTION,
    DEFAULT_GUIDANCE_STRENGTH,
    MODES,
)

INPUT_SOURCES: tuple[str, ...] = ("synthetic", "replay", "camera", "live")
# No task: the object as picked, the hand as the operator moves it. The task list itself is the application's
# (teleop_app.tasks.catalog.TASKS): it is passed in through PanelConfig, so there is one task vocabulary.
FREE_TASK = "free"

# app_config's own fields; everything else of ConsoleSettings travels in its `extra` map.
_CORE_FIELDS = ("assist", "guidance_strength", "ddim_steps", "mode", "input_source", "object_name", "estop")


@dataclass
class ConsoleSettings:
    """Everything the operator sets; `app_config_fields()` is the app_config message (core fields + `extra`)."""

    assist: bool = False
    guidance_strength: float = DEFAULT_GUIDANCE_STRENGTH
    ddim_steps: int = 10
    mode: str = "default"
    # The guidance target, switched live: the command motion (COMMAND_MOTIONS) and its low-pass filter (0 = off);
    # the guidance node takes both from app_config's `extra` over its own settings.
    command_motion: str = DEFAULT_COMMAND_MOTION
    command_filter: float = DEFAULT_COMMAND_FILTER
    input_source: str = "synthetic"
    object_name: str = "cube_large"
    estop: bool = False
    gesture: str = "demo"
    recording: str = ""
    replay_playing: bool = True
    replay_speed: float = 1.0
    replay_loop: bool = True
    replay_seek_s: float = 0.0
    # Counters, not flags: a consumer acts when the number changes, so a repeated seek or reset is not lost.
    replay_seek_seq: int = 0
    task: str = FREE_TASK
    # A recorded start for `task` (a scene recording's header, `TaskStart.to_dict()`): the robot starts the task
    # there instead of drawing grasps, so the recording's hand meets its object. Empty: draw a new start.
    task_start: dict = dataclasses.field(default_factory=dict)
    reset_seq: int = 0
    camera_device: int = 0  # input_source "camera": this camera index, unless camera_video names a file
    camera_video: str = ""
    camera_mirror: bool = False  # a left hand drives the right robot hand
    # Clutch: the operator's wrist moves the arm only while engaged; re-engaging re-anchors (no jump).
    clutch_engaged: bool = True
    fingers_paused: bool = False  # the hand holds its last targets while the wrist (if engaged) still drives

    def app_config_fields(self, origin: str = "", extra_fields: Iterable[str] | None = None) -> dict[str, Any]:
        """The app_config message's fields, for bus.publisher(APP_CONFIG).publish(**fields): the one builder of it.

        Args:
            origin: the sender's session name, in `extra` (a console skips its own echo by it).
            extra_fields: which of the settings beyond the core ones go in `extra`; None (a console): all. A sender
                that is not a console names only those it means (an evaluation: the command target; a fault rig:
                none), so a node keeps its own choice of the rest (the robot its task).
        """
        d = dataclasses.asdict(self)
        keep = set(d) if extra_fields is None else set(extra_fields)
        unknown = keep - set(d)
        if unknown:
            raise ValueError(f"app_config has no setting(s) {sorted(unknown)}")
        extra = {k: v for k, v in d.items() if k not in _CORE_FIELDS and k in keep}
        if origin:
            extra["origin"] = origin
        return {**{k: d[k] for k in _CORE_FIELDS}, "extra": extra}

    @classmethod
    def from_app_config(cls, msg: Mapping[str, Any], base: ConsoleSettings | None = None) -> ConsoleSettings:
        """Settings from a received app_config; extra fields it lacks (or of the wrong type) keep `base`'s values."""
        out = dataclasses.replace(base or cls())
        merged = {**{k: msg[k] for k in _CORE_FIELDS if k in msg}, **dict(msg.get("extra") or {})}
        for f in dataclasses.fields(cls):
            if f.name not in merged:
                continue
            v, cur = merged[f.name], getattr(out, f.name)
            if isinstance(cur, bool):
                ok = isinstance(v, bool)
            elif isinstance(cur, dict):
                ok = isinstance(v, Mapping)
                v = dict(v) if ok else v
            elif isinstance(cur, (int, float)):
                ok = isinstance(v, (int, float)) and not isinstance(v, bool)
                v = type(cur)(v) if ok else v
            else:
                ok = isinstance(v, str)
            if ok:
                setattr(out, f.name, v)
        return out


__all__ = ["COMMAND_MOTIONS", "ConsoleSettings", "FREE_TASK", "INPUT_SOURCES", "MODES"]
