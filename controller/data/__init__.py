"""Training data: physics-verified exploration, transition shards with a manifest, parallel workers, a streaming reader."""

from controller.vocabulary import MODE_DEFAULT, MODE_PRECISION_ROTATION

from .datagen import DatagenConfig, WorkUnit, run_local, run_worker, summarize, units_for_worker, work_unit
from .exploration import ORIENTATIONS, ExplorationConfig, Explorer, Tree
from .held import HeldTestConfig, Verdict
from .loader import BATCH_KEYS, ShardDataset, fit_stats
from .seeds import GraspSeed, build_fallback_seeds, load_grasp_cache, save_grasp_cache
from .shards import (
    FIELDS,
    SCHEMA_VERSION,
    DataFormatError,
    build_manifest,
    load_manifest,
    read_shard,
    shard_name,
    write_shard,
)

__all__ = [
    "BATCH_KEYS", "DataFormatError", "DatagenConfig", "ExplorationConfig", "Explorer", "FIELDS", "GraspSeed",
    "HeldTestConfig", "MODE_DEFAULT", "MODE_PRECISION_ROTATION", "ORIENTATIONS", "SCHEMA_VERSION", "ShardDataset",
    "Tree", "Verdict", "WorkUnit", "build_fallback_seeds", "build_manifest", "fit_stats", "load_grasp_cache",
    "load_manifest", "read_shard", "run_local", "run_worker", "save_grasp_cache", "shard_name", "summarize",
    "units_for_worker", "work_unit", "write_shard",
]
