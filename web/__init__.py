"""The Viser operator console: scene, ghost hands, GUI panels and plots."""
from web.app import ConsoleApp, ConsoleAppConfig, ghost_labels
from web.panels import (
    ControlPanel,
    NodeStatusRow,
    PanelConfig,
    RecordingEntry,
    StatusPanel,
    clamp_settings,
    status_markdown,
)
from web.plots import HoldTimer, LivePlots, PlotConfig, correction_size_mm
from web.scene import GHOST_GUIDED, GHOST_TELEOP, GHOSTS, ROBOT, RobotPose, SceneView, SceneViewConfig
from web.settings import ConsoleSettings
from web.trials_panel import TrialCallbacks, TrialChoices, TrialPanel, status_html

__all__ = [
    "ConsoleApp", "ConsoleAppConfig", "ConsoleSettings", "ControlPanel", "GHOSTS", "GHOST_GUIDED", "GHOST_TELEOP",
    "HoldTimer", "LivePlots", "NodeStatusRow", "PanelConfig", "PlotConfig", "ROBOT", "RecordingEntry", "RobotPose",
    "SceneView", "SceneViewConfig", "StatusPanel", "TrialCallbacks", "TrialChoices", "TrialPanel", "clamp_settings",
    "correction_size_mm", "ghost_labels", "status_html", "status_markdown",
]
