"""DexGen model: diffusion prior over keypoint offsets, inverse dynamics, guided DDIM, training and checkpoints."""

from .checkpoint import SCHEMA_VERSION, Checkpoint, export_checkpoint, load_checkpoint, load_policy, save_checkpoint
from .command import (
    COMMAND_MOTIONS,
    check_command_motion,
    command_keypoint_offsets,
    command_motion,
    current_keypoints_from_state,
)
from .config import MODES, DexGenConfig, config_by_name, config_names
from .data import InMemoryDataset, batch_to_tensors
from .guidance import (
    CommandShaper,
    GuidanceSettings,
    GuidedAction,
    check_settings_and_checkpoint,
    guided_action,
    load_guidance_policy,
)
from .network import DexGenNetwork, count_parameters
from .normalizer import Normalizer
from .policy import PRECISIONS, DexGenPolicy
from .sampling import keypoint_distance, keypoint_distance_grad
from .schedule import NoiseSchedule
from .train import TrainConfig, TrainResult, train, validation_loss

__all__ = [
    "COMMAND_MOTIONS", "Checkpoint", "CommandShaper", "GuidanceSettings", "GuidedAction", "check_settings_and_checkpoint",
    "guided_action", "load_guidance_policy", "DexGenConfig", "DexGenNetwork", "DexGenPolicy", "InMemoryDataset", "MODES",
    "NoiseSchedule", "Normalizer", "PRECISIONS", "SCHEMA_VERSION", "TrainConfig", "TrainResult", "batch_to_tensors",
    "check_command_motion", "command_keypoint_offsets", "command_motion", "config_by_name", "config_names", "count_parameters", "current_keypoints_from_state",
    "export_checkpoint", "keypoint_distance", "keypoint_distance_grad", "load_checkpoint", "load_policy", "save_checkpoint", "train",
    "validation_loss",
]
