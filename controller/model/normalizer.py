"""Per-dimension z-score normalization of state, Δx and q̃, fitted on data and stored in the checkpoint JSON."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
import torch

NORMALIZED_FIELDS: tuple[str, ...] = ("state", "keypoint_offsets", "hand_q_target")


class Normalizer:
    """x_n = (x − mean) / std per flattened dimension; std is floored so constant dimensions stay finite."""

    def __init__(self, stats: Mapping[str, tuple[np.ndarray, np.ndarray]],
                 ranges: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None) -> None:
        """stats: field -> (mean, std); ranges: field -> (min, max) seen in the data (optional, used for clipping)."""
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
        self.min: dict[str, torch.Tensor] = {}
        self.max: dict[str, torch.Tensor] = {}
        for name, (lo, hi) in (ranges or {}).items():
            lo, hi = (np.asarray(v, dtype=np.float64).ravel() for v in (lo, hi))
            if lo.shape != self.mean[name].shape or hi.shape != lo.shape or np.any(lo > hi):
                raise ValueError(f"bad normalizer range for {name}")
            self.min[name] = torch.from_numpy(lo).float()
            self.max[name] = torch.from_numpy(hi).float()

    @classmethod
    def fit(cls, batches: Iterable[Mapping], max_batches: int | None = None, min_std: float = 1e-3) -> "Normalizer":
        """Streaming fit (float64 sums) over dict batches, so shards never need to be in memory at once.

        min_std floors each std: 1e-3 is a millimetre / milliradian, below which a dimension is treated as constant
        rather than amplified into huge normalized values at deployment.
        """
        sums: dict[str, np.ndarray] = {}
        sq_sums: dict[str, np.ndarray] = {}
        lows: dict[str, np.ndarray] = {}
        highs: dict[str, np.ndarray] = {}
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
                lows[name] = np.minimum(lows.get(name, np.inf), x.min(0))
                highs[name] = np.maximum(highs.get(name, -np.inf), x.max(0))
            count += int(n or 0)
        if count < 2:
            raise ValueError("need at least 2 samples to fit the normalizer")
        stats = {}
        for name in NORMALIZED_FIELDS:
            mean = sums[name] / count
            var = np.maximum(sq_sums[name] / count - mean * mean, 0.0)
            stats[name] = (mean, np.maximum(np.sqrt(var), min_std))
        return cls(stats, {name: (lows[name], highs[name]) for name in NORMALIZED_FIELDS})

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

    def normalized_bounds(self, name: str, margin: float, cap: float) -> tuple[torch.Tensor, torch.Tensor]:
        """The data range in normalized units widened by `margin`, within ±cap (±cap alone if no range is known)."""
        d = self.dim(name)
        if name not in self.min:
            return torch.full((d,), -cap), torch.full((d,), cap)
        lo = (self.normalize(name, self.min[name]) - margin).clamp(-cap, cap)
        hi = (self.normalize(name, self.max[name]) + margin).clamp(-cap, cap)
        return lo, hi

    def to_json(self) -> dict:
        # Python's float repr round-trips, and the tensors were built from these float64 values.
        out = {}
        for name in NORMALIZED_FIELDS:
            out[name] = {"mean": self.mean[name].double().tolist(), "std": self.std[name].double().tolist()}
            if name in self.min:
                out[name]["min"] = self.min[name].double().tolist()
                out[name]["max"] = self.max[name].double().tolist()
        return out

    @classmethod
    def from_json(cls, data: Mapping) -> "Normalizer":
        stats = {name: (np.array(data[name]["mean"]), np.array(data[name]["std"])) for name in NORMALIZED_FIELDS}
        ranges = {name: (np.array(data[name]["min"]), np.array(data[name]["max"]))
                  for name in NORMALIZED_FIELDS if "min" in data[name]}
        return cls(stats, ranges)


def _as_numpy(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)
