"""The page's loading banner: what it is waiting for (the robot's meshes, the robot's first state, a task's grasp
cache), with an animated bar, so a first view without a robot in it says why."""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import viser

MESHES = "Loading the robot's meshes…"
NO_STATE = "Waiting for the robot's first state (its node is starting)…"


def loading_text(state: Mapping[str, Any] | None) -> str:
    """What the page still waits for, given the newest robot state; "" once there is nothing to wait for."""
    if state is None:
        return NO_STATE
    scene = state.get("scene") or {}
    if scene.get("pending"):
        return (f"Setting up task **{scene.get('task', '?')}**: the robot is loading its grasp cache (the first "
                f"time for an object it builds it, ≈ 10 s); the scene shows the robot meanwhile…")
    return ""


class LoadingBanner:
    """A markdown line and an animated progress bar at the top of the panel, hidden while nothing loads."""

    def __init__(self, server: viser.ViserServer, text: str = MESHES) -> None:
        self.text = server.gui.add_markdown(f'<div id="dexgen-loading">⏳ {text}</div>')
        self.bar = server.gui.add_progress_bar(100.0, animated=True)
        self.showing = text

    def show(self, text: str) -> None:
        """Show `text` (and the bar); "" hides both. Writes only on a change: this runs every frame."""
        if text == self.showing:
            return
        self.showing = text
        if text:
            self.text.content = f'<div id="dexgen-loading">⏳ {text}</div>'
        self.text.visible = self.bar.visible = bool(text)
