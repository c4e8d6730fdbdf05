"""Named synthetic-operator scripts (the sample scripts, a demo loop, any single gesture), for the input node and the CLI."""
from __future__ import annotations

import dataclasses

from teleop_app.glove.gestures import GESTURES
from teleop_app.glove.synthetic import GloveScript

# The example client's device loop: a bit of everything the retargeter must handle, with a turning wrist.
DEMO = GloveScript((("open", 2.0), ("precision_pinch", 3.0), ("power_grasp", 3.0), ("release", 1.0)),
                   wrist_motion="turning", loop=True)
# A single gesture named as a script is held this long per pass (it loops, so only the pose jitter changes).
GESTURE_HOLD_S = 4.0


def script_names() -> list[str]:
    """Every name `named_script` accepts: "demo", the sample recordings' scripts, then the gestures."""
    from teleop_app.glove.samples import SAMPLES  # samples imports the recording package: keep it lazy

    return ["demo", *sorted(SAMPLES), *sorted(GESTURES)]


def named_script(name: str, *, loop: bool | None = None, wrist_motion: str | None = None) -> GloveScript:
    """The script called `name`; `loop` and `wrist_motion` replace the script's own when given."""
    # here, not at the top: teleop_app.glove.samples imports this module (a cycle)
    from teleop_app.glove.samples import SAMPLES

    if name == "demo":
        script = DEMO
    elif name in SAMPLES:
        script = SAMPLES[name][1]
    elif name in GESTURES:
        script = GloveScript(((name, GESTURE_HOLD_S),), wrist_motion="palm_down", loop=True)
    else:
        raise ValueError(f"unknown glove script {name!r}; known: {', '.join(script_names())}")
    changes: dict[str, object] = {}
    if loop is not None:
        changes["loop"] = loop
    if wrist_motion:
        changes["wrist_motion"] = wrist_motion
    return dataclasses.replace(script, **changes) if changes else script
