"""The Viser operator console: scene, ghost hands, GUI panels and plots."""
# What the nodes, the docs and the tests import from the package; the rest is imported from its module.
from web.app import ConsoleApp, ConsoleAppConfig, ghost_labels
from web.panels import ControlPanel, NodeStatusRow, PanelConfig, RecordingEntry, clamp_settings, status_markdown
from web.plots import HoldTimer, correction_size_mm
from web.scene import RobotPose, SceneView
from web.settings import ConsoleSettings
from web.trials_panel import TrialCallbacks, TrialChoices, TrialPanel, status_html

__all__ = [
    "ConsoleApp", "ConsoleAppConfig", "ConsoleSettings", "ControlPanel", "HoldTimer", "NodeStatusRow", "PanelConfig",
    "RecordingEntry", "RobotPose", "SceneView", "TrialCallbacks", "TrialChoices", "TrialPanel", "clamp_settings",
    "correction_size_mm", "ghost_labels", "status_html", "status_markdown",
]
