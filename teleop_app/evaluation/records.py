"""What every evaluation writes: CSV tables and JSON records."""
from __future__ import annotations

import csv
import hashlib
from collections.abc import Iterable
from pathlib import Path

import numpy as np


def write_csv(path, fields, table_rows) -> None:
    """The table rows as CSV: floats to 4 significant digits, None as empty."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in table_rows:
            w.writerow({k: ("" if v is None else f"{v:.4g}" if isinstance(v, float) else v) for k, v in r.items()})


def grasp_cache_digests(cache_dir: str | Path, objects: Iterable[str]) -> dict[str, str | None]:
    """{object: the first 16 hex digits of its grasp cache file's SHA-256, or None if there is none}.

    The episodes of an evaluation start from grasps drawn from these caches, and a missing cache is generated on first
    use: the same seeds on another cache are other episodes. Results carry the digests so a table can be traced to its
    caches and `eval compare` can refuse to pair episodes that only share a seed."""
    out: dict[str, str | None] = {}
    for name in dict.fromkeys(objects):
        path = Path(cache_dir) / f"{name}.npz"
        out[name] = hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.is_file() else None
    return out


def json_default(o):
    """json.dumps(default=...): numpy scalars and arrays, tuples."""
    if isinstance(o, (np.generic,)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(type(o).__name__)


def ratio_ci(assisted: np.ndarray, raw: np.ndarray, n_boot: int = 5000, seed: int = 0) -> list[float]:
    """95 % paired-bootstrap interval of mean(assisted) / mean(raw) over episodes (the same seeds in both).

    Hold times are heavy-tailed (a few 60 s episodes carry a mean), so 20 episodes can give a ratio far from what
    100 give; the interval says how far."""
    if len(raw) != len(assisted) or len(raw) == 0:
        raise ValueError("ratio_ci needs the same, non-zero number of raw and assisted episodes")
    idx = np.random.default_rng(seed).integers(0, len(raw), size=(n_boot, len(raw)))
    den = raw[idx].mean(axis=1)
    ratios = assisted[idx].mean(axis=1) / np.where(den > 0, den, np.nan)
    lo, hi = np.nanpercentile(ratios, [2.5, 97.5])
    return [float(lo), float(hi)]
