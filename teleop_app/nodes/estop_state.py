"""The robot's e-stop state on disk, one small file per rig: a (re)started robot starts as its predecessor stopped —
engaged or not, and which publishers may release it — in every mode, a headless rig without a console included.

The file lives outside the repository, in the rig's state folder: $DEXGEN_STATE_DIR/<rig>/ if set, else
$XDG_STATE_HOME/dexgen/<rig>/ (default ~/.local/state/dexgen/<rig>/). A missing file is a rig that never had an
e-stop (not engaged); a file that cannot be read is taken as engaged, since the robot cannot know otherwise.
"""
from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)

STATE_DIR_ENV = "DEXGEN_STATE_DIR"
ESTOP_FILE = "estop.json"
UNREADABLE_ORIGIN = "unreadable e-stop state file"  # estop_origin of a robot that could not read its file


def state_dir(rig: str) -> Path:
    """The rig's state folder (not created here)."""
    env = os.environ.get(STATE_DIR_ENV)
    if env:
        root = Path(env)
    else:
        xdg = os.environ.get("XDG_STATE_HOME")
        root = (Path(xdg) if xdg else Path.home() / ".local" / "state") / "dexgen"
    return root / rig


def default_estop_file(rig: str) -> Path:
    return state_dir(rig) / ESTOP_FILE


@dataclass
class EstopState:
    """What the e-stop latch keeps: engaged, by whom, and each publisher session that has sent the e-stop since it
    engaged with the seq of its newest e-stop message (a release from it must come after that)."""

    engaged: bool = False
    origin: str = ""
    acked: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, object]:
        return {"engaged": self.engaged, "origin": self.origin, "acked": dict(self.acked), "t_s": time.time()}

    @classmethod
    def from_json(cls, d: object) -> EstopState:
        if not isinstance(d, dict) or not isinstance(d.get("engaged"), bool) or not isinstance(d.get("origin"), str) \
                or not isinstance(d.get("acked"), dict):
            raise ValueError("not an e-stop state (engaged, origin, acked)")
        acked = d["acked"]
        if not all(isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) for k, v in acked.items()):
            raise ValueError("acked must map publisher sessions to seq numbers")
        return cls(d["engaged"], d["origin"], dict(acked))


def load_estop_state(path: Path) -> EstopState:
    """The kept state; not engaged when there is no file, engaged (by UNREADABLE_ORIGIN) when it cannot be read."""
    try:
        state = EstopState.from_json(json.loads(path.read_text()))
    except FileNotFoundError:
        return EstopState()
    except (OSError, ValueError) as exc:  # ValueError includes a JSON decode error
        log.error("robot: cannot read the e-stop state %s (%s): starting with the e-stop ENGAGED; a console that "
                  "sends the e-stop and then releases it clears this", path, exc)
        return EstopState(True, UNREADABLE_ORIGIN, {})
    if state.engaged:
        log.warning("robot: the e-stop was engaged when the robot last ran (by %s): holding until it is released",
                    state.origin or "an unnamed publisher")
    return state


def save_estop_state(path: Path, state: EstopState) -> None:
    """Write the state atomically (a temporary file renamed over the old one, synced first); raises OSError."""
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        json.dump(state.to_json(), f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
