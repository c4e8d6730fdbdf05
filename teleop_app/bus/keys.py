"""The one place that knows the bus's key expressions (`dexgen/<rig>/<topic>`) and which schema each topic carries."""
from __future__ import annotations

import re

PREFIX = "dexgen"

GLOVE_FRAME = "glove/frame"
# A live device program that joins a running rig publishes here; the input node relays it to glove/frame while the
# console's input source is "live" (so two hands never interleave on glove/frame).
GLOVE_LIVE = "glove/live"
TELEOP_COMMAND = "teleop/command"
CONTROLLER_ACTION = "controller/action"
ROBOT_STATE = "robot/state"
ROBOT_APPLIED = "robot/applied"  # diagnostic, opt-in (RobotNodeConfig.publish_applied): each hand target applied
APP_CONFIG = "app/config"
CAMERA_VIEW = "camera/view"  # the camera input's picture with its landmarks, for the console (a few Hz)
TRIAL_EVENT = "trial/event"
HEALTH_ALL = "health/*"
ALL = "**"  # every topic of a rig: what the recorder subscribes to

# The bench talks on its own topics (and its own rig name) so it never shows up in a recording.
BENCH_PING = "bench/ping"
BENCH_PONG = "bench/pong"
BENCH_BURST = "bench/burst"
BENCH_CTL = "bench/ctl"  # bench control, schema-less: the bench's own {"cmd": ...} maps
BENCH_REPORT = "bench/report"  # the echo side's replies to BENCH_CTL, schema-less
BENCH_RAW_PING = "bench/raw_ping"  # bytes echoed untouched: the Zenoh floor under our codec
BENCH_RAW_PONG = "bench/raw_pong"

_SCHEMA_OF_TOPIC: dict[str, str] = {
    GLOVE_FRAME: "glove_frame",
    GLOVE_LIVE: "glove_frame",
    TELEOP_COMMAND: "teleop_command",
    CONTROLLER_ACTION: "controller_action",
    ROBOT_STATE: "robot_state",
    ROBOT_APPLIED: "robot_applied",
    APP_CONFIG: "app_config",
    TRIAL_EVENT: "trial_event",
    CAMERA_VIEW: "camera_view",
    BENCH_PING: "robot_state",
    BENCH_PONG: "robot_state",
    BENCH_BURST: "robot_state",
}
TOPICS: tuple[str, ...] = (GLOVE_FRAME, TELEOP_COMMAND, CONTROLLER_ACTION, ROBOT_STATE, APP_CONFIG, TRIAL_EVENT)

_SEGMENT_RE = re.compile(r"^[A-Za-z0-9_\-]+$")


def health(node: str) -> str:
    """Topic of node `node`'s heartbeat."""
    if not _SEGMENT_RE.match(node):
        raise ValueError(f"node name {node!r} must match {_SEGMENT_RE.pattern}")
    return f"health/{node}"


def key(topic: str, rig: str = "default") -> str:
    """Full key expression of `topic` (a relative topic such as "robot/state", or a pattern such as "**")."""
    if not _SEGMENT_RE.match(rig):
        raise ValueError(f"rig name {rig!r} must match {_SEGMENT_RE.pattern}")
    if not topic or topic.startswith("/") or topic.endswith("/"):
        raise ValueError(f"bad topic {topic!r}")
    return f"{PREFIX}/{rig}/{topic}"


def all_topics(rig: str = "default") -> str:
    """Wildcard key expression for every topic of the rig."""
    return key(ALL, rig)


def topic_of(key_expr: str, rig: str = "default") -> str | None:
    """Relative topic of a received key expression, or None if it is not under this rig's prefix."""
    head = f"{PREFIX}/{rig}/"
    k = str(key_expr)
    return k[len(head):] if k.startswith(head) and len(k) > len(head) else None


def schema_for(topic: str) -> str | None:
    """Schema name carried by a concrete topic; None for topics without a schema (bench control)."""
    if topic.startswith("health/") and _SEGMENT_RE.match(topic[len("health/"):]):
        return "heartbeat"
    return _SCHEMA_OF_TOPIC.get(topic)


def is_pattern(topic: str) -> bool:
    """True if the topic has wildcards and may match several concrete topics."""
    return "*" in topic or "$" in topic
