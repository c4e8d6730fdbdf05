"""The batch contract between the data pipeline and training, and a simple in-memory dataset that meets it."""

from __future__ import annotations

from collections.abc import Iterator, Mapping

import numpy as np
import torch

from controller.vocabulary import BATCH_KEYS

from .config import DexGenConfig


def batch_to_tensors(batch: Mapping, config: DexGenConfig) -> dict[str, torch.Tensor]:
    """Check a dict batch {state (B,288), mode (B,) int, keypoint_offsets (B,T,K,3), hand_q_target (B,16)} and
    return float32/long tensors with Δx flattened to (B, T·K·3). Numpy arrays or tensors are accepted."""
    missing = [k for k in BATCH_KEYS if k not in batch]
    if missing:
        raise ValueError(f"batch is missing {missing}")
    out = {k: torch.as_tensor(np.asarray(batch[k]) if not isinstance(batch[k], torch.Tensor) else batch[k])
           for k in BATCH_KEYS}
    b = out["state"].shape[0]
    expected = {"state": (b, config.state_dim), "mode": (b,),
                "keypoint_offsets": (b, config.horizon, config.num_keypoints, 3), "hand_q_target": (b, config.action_dim)}
    for k, shape in expected.items():
        if tuple(out[k].shape) != shape:
            raise ValueError(f"batch[{k!r}] has shape {tuple(out[k].shape)}, expected {shape}")
    out["mode"] = out["mode"].long()
    if out["mode"].numel() and (out["mode"].min() < 0 or out["mode"].max() >= config.num_modes):
        raise ValueError("batch['mode'] has indices outside the config's modes")
    for k in ("state", "keypoint_offsets", "hand_q_target"):
        out[k] = out[k].float()
    out["keypoint_offsets"] = out["keypoint_offsets"].reshape(b, config.offset_dim)
    return out


class InMemoryDataset:
    """Re-iterable: each iteration is one epoch of dict batches (numpy) over arrays held in memory."""

    def __init__(self, arrays: Mapping[str, np.ndarray], batch_size: int = 256, shuffle: bool = True,
                 seed: int = 0, drop_last: bool = True) -> None:
        self.arrays = {k: np.asarray(arrays[k]) for k in BATCH_KEYS}
        sizes = {len(v) for v in self.arrays.values()}
        if len(sizes) != 1:
            raise ValueError(f"arrays have different lengths: {sizes}")
        self.size = sizes.pop()
        self.batch_size = batch_size
        self.shuffle = shuffle
        self.drop_last = drop_last
        self._rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        full, rest = divmod(self.size, self.batch_size)
        return full if self.drop_last or not rest else full + 1

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        order = self._rng.permutation(self.size) if self.shuffle else np.arange(self.size)
        for i in range(len(self)):
            idx = order[i * self.batch_size:(i + 1) * self.batch_size]
            yield {k: v[idx] for k, v in self.arrays.items()}
