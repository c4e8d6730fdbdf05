"""Grasp sets for Anygrasp-to-Anygrasp: HeuristicSample, GraspAnalysis, GraspRRTExpand, the cache, the hold check."""

from .analysis import contact_matrix, grasp_analysis, net_force_residual, nnls
from .cache import CACHE_FORMAT_VERSION, SHIPPED_GRASP_DIR, GraspCache, GraspCacheError, sidecar_path
from .config import GraspGenConfig, GraspPipelineConfig, HoldCheckConfig
from .generate import GraspGenerator, generate_grasps
from .grasp import SOURCE_HEURISTIC, SOURCE_NAMES, SOURCE_RRT, Grasp
from .hand_model import GraspKinematics, grasp_model_mjcf
from .heuristic import heuristic_sample, random_quat, sample_contact_set
from .hold import HoldChecker, check_hold, filter_by_hold, squeeze_targets
from .rrt import grasp_distance, rrt_extend
from .surface import ObjectSurface, SurfaceSamples

__all__ = [
    "CACHE_FORMAT_VERSION", "Grasp", "GraspCache", "GraspCacheError", "GraspGenConfig", "GraspGenerator",
    "GraspKinematics", "GraspPipelineConfig", "HoldCheckConfig", "HoldChecker", "ObjectSurface", "SOURCE_HEURISTIC", "SOURCE_NAMES",
    "SOURCE_RRT", "SurfaceSamples", "check_hold", "contact_matrix", "filter_by_hold", "generate_grasps",
    "grasp_analysis", "grasp_distance", "grasp_model_mjcf", "heuristic_sample", "net_force_residual", "nnls",
    "SHIPPED_GRASP_DIR", "random_quat", "rrt_extend", "sample_contact_set", "sidecar_path", "squeeze_targets",
]
