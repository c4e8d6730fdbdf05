"""The per-object grasp cache: numeric arrays in an .npz (no pickles) plus a JSON sidecar with config and counts."""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .grasp import SOURCE_HEURISTIC, SOURCE_NAMES, SOURCE_RRT, Grasp

CACHE_FORMAT_VERSION = 1
# The grasp caches behind the documented figures, committed with the code: every evaluation and the app's tasks
# start from these by default, so a fresh clone reproduces the tables exactly (`docs/grasps.md`). A cache made here
# (`dexgen grasps`) goes to data/grasps and is used where a command is given its folder.
SHIPPED_GRASP_DIR = str(Path(__file__).resolve().parent / "caches")
_ARRAYS: dict[str, tuple[tuple[int, ...], type]] = {  # name -> (shape after N, dtype)
    "hand_q": ((16,), np.float64),
    "object_pos": ((3,), np.float64),
    "object_quat": ((4,), np.float64),
    "contact_points": ((4, 3), np.float64),
    "contact_normals": ((4, 3), np.float64),
    "finger_mask": ((4,), np.bool_),
    "nfo_residual": ((), np.float64),
    "source": ((), np.int8),
}


class GraspCacheError(ValueError):
    """A grasp cache file that is missing, empty, corrupt or inconsistent; the message names the file."""


def code_version() -> str:
    try:
        from importlib.metadata import version

        return version("dexgen-teleop")
    except Exception:  # not installed (a bare checkout): still write a sidecar
        return "unknown"


@dataclass
class GraspCache:
    """N grasps of one object: hand q (N, 16), object pose in the hand base frame, contacts (object frame),
    the finger assignment (N, 4) in finger order index, middle, ring, thumb, the NFO residual and the source."""

    object_name: str
    hand_q: np.ndarray
    object_pos: np.ndarray
    object_quat: np.ndarray
    contact_points: np.ndarray
    contact_normals: np.ndarray
    finger_mask: np.ndarray
    nfo_residual: np.ndarray
    source: np.ndarray
    meta: dict = field(default_factory=dict)  # config, generation stats; goes to the JSON sidecar

    def __post_init__(self) -> None:
        n = len(self.hand_q)
        for name, (shape, dtype) in _ARRAYS.items():
            arr = np.asarray(getattr(self, name), dtype=dtype)
            if arr.shape != (n, *shape):
                raise ValueError(f"{name}: expected shape {(n, *shape)}, got {arr.shape}")
            setattr(self, name, arr)

    def __len__(self) -> int:
        return len(self.hand_q)

    @classmethod
    def from_grasps(cls, object_name: str, grasps: Sequence[Grasp], meta: dict | None = None) -> "GraspCache":
        def stack(attr: str, shape: tuple[int, ...]) -> np.ndarray:
            return np.array([getattr(g, attr) for g in grasps]).reshape(len(grasps), *shape)

        return cls(
            object_name,
            **{name: stack(name, shape) for name, (shape, _) in _ARRAYS.items()},
            meta=dict(meta or {}),
        )

    def grasp(self, i: int) -> Grasp:
        return Grasp(self.hand_q[i].copy(), self.object_pos[i].copy(), self.object_quat[i].copy(),
                     self.contact_points[i].copy(), self.contact_normals[i].copy(), self.finger_mask[i].copy(),
                     float(self.nfo_residual[i]), int(self.source[i]))

    def subset(self, index: np.ndarray | Sequence[int]) -> "GraspCache":
        """The grasps at `index` (integer indices or a boolean mask), same object and meta."""
        idx = np.asarray(index)
        return GraspCache(self.object_name, **{n: getattr(self, n)[idx] for n in _ARRAYS}, meta=dict(self.meta))

    def counts(self) -> dict:
        return {
            "n_grasps": len(self),
            "n_heuristic": int(np.count_nonzero(self.source == SOURCE_HEURISTIC)),
            "n_rrt": int(np.count_nonzero(self.source == SOURCE_RRT)),
            "n_contacts": {str(k): int(np.count_nonzero(self.finger_mask.sum(axis=1) == k)) for k in (2, 3, 4)},
        }

    # ---- files -----------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write `path` (.npz, suffix added if missing) and its sidecar `<stem>.json`; returns the .npz path."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **{n: getattr(self, n) for n in _ARRAYS})
        sidecar = {
            "format_version": CACHE_FORMAT_VERSION,
            "object_name": self.object_name,
            "code_version": code_version(),
            "counts": self.counts(),
            "sources": {str(k): v for k, v in SOURCE_NAMES.items()},
            "finger_order": ["index", "middle", "ring", "thumb"],
            "frames": "hand_q in HAND_JOINT_NAMES order; object pose in the hand base frame (quat w, x, y, z); "
                      "contacts in the object frame, NaN rows for unassigned fingers",
            **{k: v for k, v in self.meta.items() if k not in ("object_name", "counts")},
        }
        sidecar_path(path).write_text(json.dumps(sidecar, indent=2, default=_json_default) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> "GraspCache":
        """Read a cache written by save(); GraspCacheError (naming the file) if missing, corrupt or empty."""
        path = Path(path)
        if not path.is_file():
            raise GraspCacheError(f"grasp cache {path} does not exist")
        try:
            with np.load(path, allow_pickle=False) as npz:
                missing = [n for n in _ARRAYS if n not in npz.files]
                if missing:
                    raise GraspCacheError(f"grasp cache {path} is missing arrays {missing}")
                arrays = {n: npz[n] for n in _ARRAYS}
        except GraspCacheError:
            raise
        except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
            raise GraspCacheError(f"grasp cache {path} is corrupt or not an .npz file: {exc}") from exc
        meta: dict = {}
        side = sidecar_path(path)
        if side.is_file():
            try:
                meta = json.loads(side.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise GraspCacheError(f"grasp cache sidecar {side} is not valid JSON: {exc}") from exc
        object_name = str(meta.get("object_name", path.stem))
        try:
            cache = cls(object_name, **arrays, meta=meta)
        except ValueError as exc:
            raise GraspCacheError(f"grasp cache {path} has inconsistent arrays: {exc}") from exc
        if len(cache) == 0:
            raise GraspCacheError(f"grasp cache {path} holds no grasps")
        return cache


def sidecar_path(npz_path: str | Path) -> Path:
    """`<dir>/<stem>.json` next to `<dir>/<stem>.npz`."""
    return Path(npz_path).with_suffix(".json")


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")
