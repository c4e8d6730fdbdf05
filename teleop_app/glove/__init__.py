"""Glove input: the human hand model, the glove frame, and the interchangeable sources (synthetic, replay, live)."""
from teleop_app.glove.base import GloveSource
from teleop_app.glove.frame import GloveFrame
from teleop_app.glove.hand_model import JOINT_NAMES, HandModel
from teleop_app.glove.live import LiveSource, LiveSourceConfig
from teleop_app.glove.replay import ReplayConfig, ReplaySource, load_glove_recording
from teleop_app.glove.scripts import named_script, script_names
from teleop_app.glove.synthetic import GloveScript, SyntheticGloveConfig, SyntheticSource

__all__ = [
    "JOINT_NAMES", "GloveFrame", "GloveScript", "GloveSource", "HandModel", "LiveSource",
    "LiveSourceConfig", "ReplayConfig", "ReplaySource", "SyntheticGloveConfig", "SyntheticSource",
    "load_glove_recording", "named_script", "script_names",
]
