"""Per-dimension z-score normalization of state, Δx and q̃, fitted on data and stored in the checkpoint JSON."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
import torch

NORMALIZED_FIELDS: tuple[str, ...] = ("state", "keypoint_offsets", "hand_q_target")


class Normalizer:
    """x_n = (x − mean) / std per flattened dimension; std is floored so constant dimensions stay finite."""

    def __init__(self, stats: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
        missing = set(NORMALIZED_FIELDS) - set(stats)
        if missing:
            raise ValueError(f"normalizer is missing fields {sorted(missing)}")
        self.mean: dict[str, torch.Tensor] = {}
        self.std: dict[str, torch.Tensor] = {}
        for name in NORMALIZED_FIELDS:
            mean, std = (np.asarray(v, dtype=np.float64).ravel() for v in stats[name])
            if mean.shape != std.shape or not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std))):
                raise ValueError(f"bad normalizer stats for {name}")
            if np.any(std <= 0):
                raise ValueError(f"normalizer std for {name} must be positive")
            self.mean[name] = torch.from_numpy(mean).float()
            self.std[name] = torch.from_numpy(std).float()

    @classmethod
    def fit(cls, batches: Iterable[Mapping], max_batches: int | None = None, min_std: float = 1e-3) -> "Normalizer":
        """Streaming fit (float64 sums) over dict batches, so shards never need to be in memory at once.

        min_std floors each std: 1e-3 is a millimetre / milliradian, below which a dimension is treated as constant
        rather than amplified into huge normalized values at deployment.
        """
        sums: dict[str, np.ndarray] = {}
        sq_sums: dict[str, np.ndarray] = {}
        count = 0
        for i, batch in enumerate(batches):
            if max_batches is not None and i >= max_batches:
                break
            n = None
            for name in NORMALIZED_FIELDS:
                x = _as_numpy(batch[name])
                x = x.reshape(x.shape[0], -1).astype(np.float64)
                n = x.shape[0]
                sums[name] = sums.get(name, 0.0) + x.sum(0)
                sq_sums[name] = sq_sums.get(name, 0.0) + (x * x).sum(0)
            count += int(n or 0)
        if count < 2:
            raise ValueError("need at least 2 samples to fit the normalizer")
        stats = {}
        for name in NORMALIZED_FIELDS:
            mean = sums[name] / count
            var = np.maximum(sq_sums[name] / count - mean * mean, 0.0)
            stats[name] = (mean, np.maximum(np.sqrt(var), min_std))
        return cls(stats)

    @classmethod
    def identity(cls, dims: Mapping[str, int]) -> "Normalizer":
        """mean 0, std 1 (benchmarks, tests)."""
        return cls({name: (np.zeros(dims[name]), np.ones(dims[name])) for name in NORMALIZED_FIELDS})

    def dim(self, name: str) -> int:
        return int(self.mean[name].numel())

    def normalize(self, name: str, x: torch.Tensor) -> torch.Tensor:
        """(..., D) flattened values -> normalized."""
        return (x - self.mean[name].to(x)) / self.std[name].to(x)

    def unnormalize(self, name: str, x: torch.Tensor) -> torch.Tensor:
        return x * self.std[name].to(x) + self.mean[name].to(x)

    def to_json(self) -> dict:
        # Python's float repr round-trips, and the tensors were built from these float64 values.
        return {name: {"mean": self.mean[name].double().tolist(), "std": self.std[name].double().tolist()}
                for name in NORMALIZED_FIELDS}

    @classmethod
    def from_json(cls, data: Mapping) -> "Normalizer":
        return cls({name: (np.array(data[name]["mean"]), np.array(data[name]["std"])) for name in NORMALIZED_FIELDS})


def _as_numpy(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)
