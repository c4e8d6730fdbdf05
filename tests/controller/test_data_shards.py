"""Shards round-trip, corruption gives clear errors, and generation resumes after a crash without duplicates."""

import json
import os

import numpy as np
import pytest

from controller.data.datagen import DatagenConfig, run_local, run_worker
from controller.data.shards import (
    FIELDS,
    MANIFEST_NAME,
    DataFormatError,
    build_manifest,
    load_manifest,
    read_shard,
    shard_files,
    shard_name,
    write_shard,
)
from helpers import fake_rows


def test_round_trip(tmp_path):
    rows = fake_rows(10)
    path = tmp_path / shard_name("t", 0, 3)
    write_shard(path, rows, {"object": "cube_large"})
    back, meta = read_shard(path)
    assert meta["rows"] == 10 and meta["object"] == "cube_large"
    for k in FIELDS:
        np.testing.assert_array_equal(back[k], rows[k])
        assert back[k].dtype == np.dtype(FIELDS[k][0])
    manifest = build_manifest(tmp_path, "t")
    assert manifest["totals"]["rows"] == 10 and manifest["shards"][0]["unit"] == 3
    _, infos = load_manifest(tmp_path)
    read_shard(infos[0].path, infos[0].sha256)


def test_corrupt_shard_and_manifest_name_the_file(tmp_path):
    path = tmp_path / shard_name("t", 0, 0)
    write_shard(path, fake_rows(20), {})
    manifest = build_manifest(tmp_path, "t")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # truncated, as by a full disk
    with pytest.raises(DataFormatError, match=path.name):
        read_shard(path)
    with pytest.raises(DataFormatError, match="sha256"):
        read_shard(path, manifest["shards"][0]["sha256"])
    (tmp_path / MANIFEST_NAME).write_text('{"schema_version": 1, "shards": [')
    with pytest.raises(DataFormatError, match=f"{MANIFEST_NAME}.*line 1"):
        load_manifest(tmp_path)
    bad = fake_rows(5)
    bad["state"] = bad["state"][:, :100]
    with pytest.raises(DataFormatError, match="state"):
        write_shard(tmp_path / shard_name("t", 0, 1), bad, {})


def tiny_config(out) -> DatagenConfig:
    return DatagenConfig(job="tiny", out_dir=str(out), objects=("cube_large", "ball"), trees_per_object=2,
                         nodes_per_tree=25, fallback_seeds=2)


def test_resume_after_crash_has_no_duplicates(tmp_path):
    cfg = tiny_config(tmp_path)
    summary = run_local(cfg, workers=2, show_progress=False)
    assert summary["units"] == 4 and summary["dataset_shards"] == 4
    files = shard_files(tmp_path, "tiny")
    assert [f.name.split("-")[1] for f in files] == ["w0", "w1", "w0", "w1"]
    first_rows = summary["dataset_rows"]
    # Crash: one shard never got renamed into place (only its temp file exists) and no manifest was written.
    lost = files[1]
    lost.rename(lost.with_name(f".{lost.name}.tmp-999"))
    (tmp_path / MANIFEST_NAME).unlink()
    kept_mtime = files[0].stat().st_mtime_ns
    results = run_worker(cfg, worker_index=1, num_workers=2)
    assert [r.unit for r in results] == [1]  # only the lost unit is redone
    assert not list(tmp_path.glob(".*.tmp-*"))
    assert files[0].stat().st_mtime_ns == kept_mtime
    manifest = build_manifest(tmp_path, "tiny")
    assert manifest["totals"]["rows"] == first_rows  # deterministic per unit: the same rows again
    ids = []
    for f in shard_files(tmp_path, "tiny"):
        arrays, _ = read_shard(f)
        ids += list(zip(arrays["tree_id"].tolist(), arrays["node_id"].tolist()))
    assert len(ids) == len(set(ids)) == first_rows
    assert run_worker(cfg, 0, 2) == [] and run_worker(cfg, 1, 2) == []  # all done: nothing rerun


def test_changed_config_is_refused(tmp_path):
    cfg = tiny_config(tmp_path)
    run_worker(cfg, 0, 2, max_units=0)
    cfg.nodes_per_tree = 99
    with pytest.raises(ValueError, match="nodes_per_tree"):
        run_worker(cfg, 0, 2)
    assert json.loads((tmp_path / "job.json").read_text())["nodes_per_tree"] == 25
    assert os.path.exists(tmp_path / "job.json")
