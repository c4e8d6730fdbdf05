"""Transition shards (.npz, numeric arrays only) and the JSON manifest rebuilt from them, with clear errors on corruption."""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
MANIFEST_NAME = "manifest.json"
JOB_CONFIG_NAME = "job.json"
META_KEY = "meta_json"  # a shard's own metadata: UTF-8 JSON bytes stored as a uint8 array (no pickles)

# name -> (dtype, per-row shape). Row i of every array is the same transition.
FIELDS: dict[str, tuple[str, tuple[int, ...]]] = {
    "state": ("float32", (288,)),  # proprioception history at t (4 × [keypoints 24, q 16, target 16, error 16])
    "mode": ("int8", ()),  # 0 default, 1 precision rotation
    "keypoint_offsets": ("float32", (2, 8, 3)),  # x_{t+1} − x_t, x_{t+2} − x_t, hand frame, metres
    "hand_q_target": ("float32", (2, 16)),  # commanded joint targets of steps t and t+1
    "object_id": ("int16", ()),  # index into the manifest's "objects" (OBJECTS order)
    "tree_id": ("int64", ()),  # exploration tree = work unit index
    "node_id": ("int32", ()),  # node of x_{t+2} in its tree
    "wrist_pose": ("float32", (7,)),  # hand base world pose at t: pos, quat wxyz
    "object_pose_in_hand": ("float32", (7,)),  # object pose in the hand frame at t
    "palm_orientation": ("int8", ()),  # 0 up, 1 side, 2 down (the tree's class)
    "drop_flag": ("uint8", ()),  # 1: within the last 20 steps of a chain that ended in a drop
}

_SHARD_RE = re.compile(r"^(?P<job>[A-Za-z0-9_.]+)-w(?P<worker>\d+)-(?P<unit>\d+)\.npz$")


class DataFormatError(ValueError):
    """A shard or manifest that cannot be used; the message names the file and what is wrong."""


def shard_name(job: str, worker: int, unit: int) -> str:
    """`<job>-w<k>-<unit>.npz`: deterministic per work unit, so a rerun knows what is done."""
    if not re.fullmatch(r"[A-Za-z0-9_.]+", job):
        raise ValueError(f"job name {job!r} may only use letters, digits, '_' and '.'")
    return f"{job}-w{worker}-{unit:06d}.npz"


def parse_shard_name(name: str) -> tuple[str, int, int] | None:
    """(job, worker, unit) of a shard file name, or None if it is not one."""
    match = _SHARD_RE.match(name)
    if not match:
        return None
    return match["job"], int(match["worker"]), int(match["unit"])


def _check_arrays(arrays: dict[str, np.ndarray], where: str) -> int:
    missing = [k for k in FIELDS if k not in arrays]
    if missing:
        raise DataFormatError(f"{where}: missing fields {missing}")
    n = None
    for name, (dtype, shape) in FIELDS.items():
        a = arrays[name]
        if a.dtype != np.dtype(dtype) or a.shape[1:] != shape:
            raise DataFormatError(f"{where}: field {name!r} is {a.dtype}{list(a.shape)}, expected {dtype}[N, {', '.join(map(str, shape))}]")
        if n is None:
            n = a.shape[0]
        elif a.shape[0] != n:
            raise DataFormatError(f"{where}: field {name!r} has {a.shape[0]} rows, others {n}")
    return int(n or 0)


def write_shard(path: str | Path, arrays: dict[str, np.ndarray], meta: dict) -> str:
    """Write one shard atomically (temp file in the same folder, fsync, rename); returns its sha256."""
    path = Path(path)
    arrays = {k: np.ascontiguousarray(arrays[k], dtype=FIELDS[k][0]) for k in FIELDS}
    rows = _check_arrays(arrays, str(path))
    meta = dict(meta, schema_version=SCHEMA_VERSION, rows=rows)
    buf = io.BytesIO()
    np.savez(buf, **arrays, **{META_KEY: np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)})
    data = buf.getvalue()
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)  # atomic on POSIX (and on the shared file systems Slurm clusters use)
    return hashlib.sha256(data).hexdigest()


def read_shard(path: str | Path, sha256: str | None = None) -> tuple[dict[str, np.ndarray], dict]:
    """Load one shard fully; checks the sha256 if given, the fields, dtypes, shapes and row counts."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DataFormatError(f"{path}: cannot read shard ({exc.strerror or exc})") from exc
    if sha256 is not None:
        got = hashlib.sha256(data).hexdigest()
        if got != sha256:
            raise DataFormatError(f"{path}: sha256 {got[:12]}… does not match the manifest's {sha256[:12]}… (corrupt or replaced)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
        raise DataFormatError(f"{path}: not a readable npz shard ({exc})") from exc
    raw_meta = arrays.pop(META_KEY, None)
    if raw_meta is None:
        raise DataFormatError(f"{path}: no {META_KEY!r} entry (not a transition shard)")
    try:
        meta = json.loads(raw_meta.tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataFormatError(f"{path}: metadata is not valid JSON ({exc})") from exc
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise DataFormatError(f"{path}: schema version {meta.get('schema_version')!r}, this reader knows {SCHEMA_VERSION}")
    rows = _check_arrays(arrays, str(path))
    if rows != meta.get("rows"):
        raise DataFormatError(f"{path}: metadata says {meta.get('rows')} rows, arrays have {rows}")
    return arrays, meta


def read_shard_meta(path: str | Path) -> dict:
    """Only a shard's metadata (its small JSON member; the arrays stay unread)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            raw = z[META_KEY] if META_KEY in z.files else None
        return {} if raw is None else json.loads(raw.tobytes().decode())
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError, UnicodeDecodeError) as exc:
        raise DataFormatError(f"{path}: not a readable npz shard ({exc})") from exc


def check_shard_versions(root: str | Path, job: str | None = None) -> int:
    """Refuse a folder holding a shard of another schema version (a job must not mix them); returns shards checked."""
    paths = shard_files(root, job)
    for path in paths:
        version = read_shard_meta(path).get("schema_version")
        if version != SCHEMA_VERSION:
            raise DataFormatError(f"{path}: schema version {version!r}, this writer writes {SCHEMA_VERSION}; a job "
                                  f"folder holds one version (move the old shards away or write to another --out)")
    return len(paths)


def clean_temp_files(root: str | Path) -> list[Path]:
    """Remove leftovers of interrupted writes (`.<name>.tmp-<pid>`); they never count as done."""
    removed = []
    for tmp in Path(root).glob(".*.tmp-*"):
        try:
            tmp.unlink()
            removed.append(tmp)
        except FileNotFoundError:  # another worker cleaned it first
            pass
    if removed:
        log.info("removed %d partial temp file(s) in %s", len(removed), root)
    return removed


def shard_files(root: str | Path, job: str | None = None) -> list[Path]:
    """Completed shard files of `job` (all jobs if None), sorted by unit."""
    found = []
    for path in Path(root).glob("*.npz"):
        parsed = parse_shard_name(path.name)
        if parsed and (job is None or parsed[0] == job):
            found.append((parsed[2], path))
    return [p for _, p in sorted(found)]


def completed_units(root: str | Path, job: str) -> set[int]:
    """Work units whose shard exists (written atomically, so existence means complete)."""
    return {parse_shard_name(p.name)[2] for p in shard_files(root, job)}


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def build_manifest(root: str | Path, job: str | None = None, config: dict | None = None) -> dict:
    """Rebuild the manifest from the shards on disk (reads each shard's metadata, hashes each file) and write it."""
    root = Path(root)
    if config is None and (root / JOB_CONFIG_NAME).exists():
        config = load_json(root / JOB_CONFIG_NAME)
    shards, units_seen = [], {}
    totals = {"rows": 0, "modes": {}, "drop_flagged": 0}
    stats_sum: dict[str, int] = {}
    objects = (config or {}).get("objects_all")
    for path in shard_files(root, job):
        unit = parse_shard_name(path.name)[2]
        if unit in units_seen:
            raise DataFormatError(f"{path}: work unit {unit} already written as {units_seen[unit]} (duplicate)")
        units_seen[unit] = path.name
        arrays, meta = read_shard(path)
        modes = np.bincount(arrays["mode"].astype(np.int64), minlength=2).tolist() if len(arrays["mode"]) else [0, 0]
        entry = {"file": path.name, "rows": meta["rows"], "sha256": _file_sha256(path), "bytes": path.stat().st_size,
                 "unit": unit, "object": meta.get("object"), "orientation": meta.get("orientation"),
                 "modes": modes, "stats": meta.get("stats", {})}
        shards.append(entry)
        totals["rows"] += meta["rows"]
        totals["drop_flagged"] += int(arrays["drop_flag"].sum())
        for k, v in enumerate(modes):
            totals["modes"][str(k)] = totals["modes"].get(str(k), 0) + int(v)
        for k, v in meta.get("stats", {}).items():
            if isinstance(v, (int, float)):
                stats_sum[k] = stats_sum.get(k, 0) + v
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "job": job,
        "fields": {k: {"dtype": d, "shape": list(s)} for k, (d, s) in FIELDS.items()},
        "objects": objects,
        "config": config,
        "num_shards": len(shards),
        "totals": totals,
        "stats": stats_sum,
        "shards": shards,
    }
    write_json(root / MANIFEST_NAME, manifest)
    log.info("manifest: %d shards, %d rows -> %s", len(shards), totals["rows"], root / MANIFEST_NAME)
    return manifest


def write_json(path: Path, obj: dict) -> None:
    """Atomic JSON write (temp + rename)."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def load_json(path: Path) -> dict:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise DataFormatError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from exc
    if not isinstance(obj, dict):
        raise DataFormatError(f"{path}: expected a JSON object, got {type(obj).__name__}")
    return obj


@dataclass
class ShardInfo:
    """One manifest entry as the reader uses it."""

    path: Path
    rows: int
    sha256: str | None


def load_manifest(root_or_file: str | Path) -> tuple[dict, list[ShardInfo]]:
    """Read and check a manifest (folder or file); errors name the file and the problem."""
    path = Path(root_or_file)
    if path.is_dir():
        path = path / MANIFEST_NAME
    if not path.exists():
        raise DataFormatError(f"{path}: no manifest (run `dexgen datagen --rebuild-manifest --out {path.parent}`)")
    manifest = load_json(path)
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise DataFormatError(f"{path}: schema version {manifest.get('schema_version')!r}, this reader knows {SCHEMA_VERSION}")
    entries = manifest.get("shards")
    if not isinstance(entries, list):
        raise DataFormatError(f"{path}: 'shards' must be a list")
    infos = []
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or "file" not in e or "rows" not in e:
            raise DataFormatError(f"{path}: shard entry {i} lacks 'file' or 'rows'")
        shard = path.parent / e["file"]
        if not shard.exists():
            raise DataFormatError(f"{path}: lists {e['file']}, which does not exist")
        infos.append(ShardInfo(shard, int(e["rows"]), e.get("sha256")))
    return manifest, infos
