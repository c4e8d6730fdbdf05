"""Training data: physics-verified exploration, transition shards with a manifest, parallel workers, a streaming reader."""

# What the app, the docs and the tests import from the package; the rest is imported from its module.
from controller.vocabulary import MODE_DEFAULT, MODE_PRECISION_ROTATION

from .datagen import DatagenConfig, run_local
from .loader import BATCH_KEYS, ShardDataset, fit_stats
from .shards import DataFormatError, build_manifest, read_shard

__all__ = [
    "BATCH_KEYS", "DataFormatError", "DatagenConfig", "MODE_DEFAULT", "MODE_PRECISION_ROTATION", "ShardDataset",
    "build_manifest", "fit_stats", "read_shard", "run_local",
]
