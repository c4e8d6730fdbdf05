"""Why the robot holds for want of a fresh hand command: one reason code per hold and the node that was late.

The robot knows two things about each command stream it may follow: whether a message arrived within
`stale_after_s`, and how old the operator's glove frame behind it is (`glove_age_s` + time since arrival). From
them: the input was late (a command came, but from an old glove frame), the retargeter or guidance service sent
nothing, or (assist on) the controller's action came from an old frame while the teleop command was fresh, which
puts the delay in the guidance service. robot/state's `safety` map carries the counts per code (docs/bus.md), so
the console shows what the robot's log says.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from teleop_app.nodes.robot_safety import stream_age_s

# code -> (the node that was late, what happened); the texts go into the robot's log and the console's warning.
STALE_CAUSES: dict[str, tuple[str, str]] = {
    "teleop_missing": ("input or retargeter",
                       "no teleop command arrived (the input or the retargeter sent nothing)"),
    "teleop_input_old": ("input", "the teleop command came from an old glove frame (operator input late)"),
    "action_missing": ("guidance", "assist on and no controller action arrived (the guidance service sent nothing)"),
    "action_input_old": ("guidance", "assist on and the controller action came from an old glove frame while the "
                                     "teleop command was fresh (the guidance service was slow)"),
}


@dataclass
class StreamCheck:
    """One command stream at a tick: "fresh", "missing" (nothing arrived in time) or "input_old"; the input age."""

    state: str
    age_ms: float | None = None


def check_stream(reader: Any, stale_after_s: float, now_ns: int, now_wall_s: float | None = None,
                 clocks_agree_s: float = 0.0) -> StreamCheck:
    """Judge a LatestValue reader as the robot's freshness rule does (the same `stream_age_s`, with the same clocks),
    saying which way it failed."""
    msg, rx_ns = reader.get_stamped(stale_after_s)
    if msg is None:
        return StreamCheck("missing")
    age = stream_age_s(msg, rx_ns, now_ns, now_wall_s, clocks_agree_s)
    return StreamCheck("fresh" if age <= stale_after_s else "input_old", round(age * 1e3, 1))


def stale_cause(assist: bool, teleop: StreamCheck, action: StreamCheck) -> str:
    """The reason code of a hold: the teleop stream's own fault first (it feeds the guidance service too)."""
    if not assist or teleop.state != "fresh":
        return "teleop_missing" if teleop.state == "missing" else "teleop_input_old"
    return "action_missing" if action.state == "missing" else "action_input_old"


def describe(code: str, stale_after_s: float, check: StreamCheck | None = None) -> str:
    """One log/page line for a hold: what happened, the limit, the input age when there was one, the late node."""
    late, what = STALE_CAUSES.get(code, ("?", code))
    age = f", input {check.age_ms:.0f} ms old" if check is not None and check.age_ms is not None else ""
    return f"{what}; limit {stale_after_s * 1e3:.0f} ms{age}; late: {late}"


def causes_report(counts: dict[str, int], stale_after_s: float) -> dict[str, dict[str, Any]]:
    """robot/state `safety.stale_causes`: per code seen, its holds since start, the late node and the text."""
    return {code: {"holds": n, "late": STALE_CAUSES.get(code, ("?", ""))[0], "why": describe(code, stale_after_s)}
            for code, n in counts.items()}
