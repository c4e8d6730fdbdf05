"""The Viser operator console: scene, ghost hands, GUI panels and plots."""
# What the nodes, the docs and the tests import from the package; the rest is imported from its module. Loaded on
# first use, so a sender of app_config (web.settings) or a bench does not import viser and MuJoCo with the package.
from __future__ import annotations

import importlib
from typing import Any

_FROM = {
    "web.app": ("ConsoleApp", "ConsoleAppConfig", "ghost_labels"),
    "web.panels": ("ControlPanel", "NodeStatusRow", "PanelConfig", "RecordingEntry", "clamp_settings",
                   "status_markdown"),
    "web.plots": ("HoldTimer", "correction_size_mm"),
    "web.scene": ("RobotPose", "SceneView"),
    "web.settings": ("ConsoleSettings",),
    "web.trials_panel": ("TrialCallbacks", "TrialChoices", "TrialPanel", "status_html"),
}
_MODULE_OF = {name: module for module, names in _FROM.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str) -> Any:
    if name not in _MODULE_OF:
        raise AttributeError(f"module 'web' has no attribute {name!r}")
    return getattr(importlib.import_module(_MODULE_OF[name]), name)
