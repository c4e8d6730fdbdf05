"""The simulated world: our Allegro and Panda MJCF, table and objects, the World API, proprioception and domain randomization."""

from .allegro import (
    FINGERS,
    HAND_ACTUATOR_NAMES,
    HAND_BASE_BODY,
    HAND_EFFORT_LIMIT,
    HAND_JOINT_NAMES,
    HAND_Q_LOWER,
    HAND_Q_UPPER,
    HAND_QD_MAX,
    HAND_QDD_MAX,
    KEYPOINT_NAMES,
    KEYPOINT_SITE_NAMES,
    NUM_KEYPOINTS,
    allegro_hand_mjcf,
)
from .kinematics import HandKinematics
from .objects import HELD_OUT_OBJECTS, OBJECTS, TRAIN_OBJECTS, ObjectSpec, TableSpec, get_object
from .panda import (
    ARM_ACTUATOR_NAMES,
    ARM_EFFORT_LIMIT,
    ARM_HOME_Q,
    ARM_JOINT_NAMES,
    ARM_Q_LOWER,
    ARM_Q_UPPER,
    ARM_QD_MAX,
    ARM_QDD_MAX,
)
from .proprio import PROPRIO_FIELDS, PROPRIO_STEP_DIM, ProprioHistory
from .randomization import EpisodeParams, RandomizationConfig
from .scene import SceneConfig, build_scene, scene_mjcf
from .world import DEFAULT_HAND_Q, PALM_UP_QUAT, World, WorldConfig

__all__ = [
    "ARM_ACTUATOR_NAMES", "ARM_EFFORT_LIMIT", "ARM_HOME_Q", "ARM_JOINT_NAMES", "ARM_Q_LOWER", "ARM_Q_UPPER", "ARM_QD_MAX", "ARM_QDD_MAX",
    "DEFAULT_HAND_Q", "EpisodeParams", "FINGERS", "HAND_ACTUATOR_NAMES", "HAND_BASE_BODY", "HAND_EFFORT_LIMIT",
    "HAND_JOINT_NAMES", "HAND_Q_LOWER", "HAND_Q_UPPER", "HAND_QD_MAX", "HAND_QDD_MAX", "HELD_OUT_OBJECTS", "HandKinematics", "KEYPOINT_NAMES",
    "KEYPOINT_SITE_NAMES", "NUM_KEYPOINTS", "OBJECTS", "ObjectSpec", "PALM_UP_QUAT", "PROPRIO_FIELDS",
    "PROPRIO_STEP_DIM", "ProprioHistory", "RandomizationConfig", "SceneConfig", "TRAIN_OBJECTS", "TableSpec",
    "World", "WorldConfig", "allegro_hand_mjcf", "build_scene", "get_object", "scene_mjcf",
]
