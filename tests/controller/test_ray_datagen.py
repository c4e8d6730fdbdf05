"""`dexgen datagen --engine ray`: the same shards as the local engine, resume without duplicates, a killed worker
loses only its open unit, a dead address or a mixed-version folder refused before anything is written."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from controller.data.datagen import DatagenConfig, run_local, run_ray
from controller.data.shards import MANIFEST_NAME, DataFormatError, read_shard, shard_files, write_shard

ray = pytest.importorskip("ray")


def tiny_config(out, **kw) -> DatagenConfig:
    return DatagenConfig(**{**dict(job="tiny", out_dir=str(out), objects=("cube_large", "ball"), trees_per_object=2,
                                   nodes_per_tree=25, fallback_seeds=2), **kw})


def _shards(root) -> dict[str, tuple[dict, dict]]:
    return {p.name: read_shard(p) for p in shard_files(root, "tiny")}


def _same_shards(a, b) -> None:
    sa, sb = _shards(a), _shards(b)
    assert sorted(sa) == sorted(sb) and len(sa) > 0  # the same file names (unit and partition)
    for name in sa:
        (arr_a, meta_a), (arr_b, meta_b) = sa[name], sb[name]
        assert arr_a.keys() == arr_b.keys()
        for k in arr_a:
            np.testing.assert_array_equal(arr_a[k], arr_b[k], err_msg=f"{name}:{k}")
        for meta in (meta_a, meta_b):
            meta["stats"].pop("seconds")
        assert meta_a == meta_b, name


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    summary = run_local(tiny_config(out), workers=2, show_progress=False)
    return out, summary


def test_ray_engine_writes_the_local_engines_shards(ray_session, local_run, tmp_path):
    local_out, local_summary = local_run
    summary = run_ray(tiny_config(tmp_path), workers=2, show_progress=False)
    assert summary["units"] == 4 and summary["dataset_shards"] == 4
    assert summary["transitions"] == local_summary["transitions"] > 0
    assert summary["worker_cpu_s"] > 0 and summary["transitions_per_cpu_s"] > 0
    _same_shards(local_out, tmp_path)
    manifest = json.loads((tmp_path / MANIFEST_NAME).read_text())
    assert manifest["totals"] == json.loads((local_out / MANIFEST_NAME).read_text())["totals"]

    # A rerun resumes: nothing left to do, no shard rewritten, no duplicate.
    mtimes = {p.name: p.stat().st_mtime_ns for p in shard_files(tmp_path, "tiny")}
    again = run_ray(tiny_config(tmp_path), workers=2, show_progress=False)
    assert again["units"] == 0 and again["dataset_shards"] == 4
    assert {p.name: p.stat().st_mtime_ns for p in shard_files(tmp_path, "tiny")} == mtimes

    # A lost shard (its worker died before the rename: only a temp file) is the one unit redone.
    lost = shard_files(tmp_path, "tiny")[2]
    lost.rename(lost.with_name(f".{lost.name}.tmp-999"))
    redo = run_ray(tiny_config(tmp_path), workers=2, show_progress=False)
    assert redo["units"] == 1 and redo["dataset_shards"] == 4
    assert not list(tmp_path.glob(".*.tmp-*"))
    _same_shards(local_out, tmp_path)


def _ray_unit_pids() -> list[int]:
    """Ray worker processes running a datagen unit now (Ray titles a busy worker `ray::<task name>`)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if cmdline.startswith(b"ray::call"):
                pids.append(int(entry.name))
    return pids


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the Ray worker through /proc")
def test_a_killed_worker_loses_only_its_open_unit(ray_session, tmp_path):
    cfg = tiny_config(tmp_path, nodes_per_tree=400, trees_per_object=1)  # 2 units of a few seconds each
    reference = tmp_path / "reference"
    run_ray(tiny_config(reference, nodes_per_tree=400, trees_per_object=1), workers=2, show_progress=False)
    killed: list[int] = []

    def kill_one():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            pids = _ray_unit_pids()
            if pids:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
            time.sleep(0.05)

    killer = threading.Thread(target=kill_one)
    killer.start()
    summary = run_ray(cfg, workers=2, show_progress=False)
    killer.join()
    assert killed, "no running unit was found to kill"
    assert summary["dataset_shards"] == 2  # the killed unit was re-run by Ray; each shard written once
    assert not list(Path(cfg.out_dir).glob(".*.tmp-*"))
    for p in shard_files(reference, "tiny"):
        a, _ = read_shard(p)
        b, _ = read_shard(Path(cfg.out_dir) / p.name)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{p.name}:{k}")


def test_no_cluster_at_the_address_is_a_clear_error_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "teleop_app.cli", "datagen", "--engine", "ray", "--address",
                           "127.0.0.1:9", "--out", str(out), "--set", "trees_per_object=1"],
                          capture_output=True, text=True, timeout=60, env=env)
    assert time.monotonic() - t0 < 30
    assert proc.returncode == 1
    assert "no Ray cluster at address '127.0.0.1:9'" in proc.stderr
    assert not out.exists()


def test_a_shard_of_another_schema_version_is_refused_by_name(ray_session, tmp_path, local_run):
    local_out, _ = local_run
    first = shard_files(local_out, "tiny")[0]
    arrays, meta = read_shard(first)
    old = tmp_path / first.name
    write_shard(old, arrays, meta)
    raw = dict(np.load(old, allow_pickle=False))  # rewrite its metadata as another schema version would
    raw["meta_json"] = np.frombuffer(json.dumps(dict(meta, schema_version=99)).encode(), dtype=np.uint8)
    np.savez(old, **raw)
    for run in (lambda: run_local(tiny_config(tmp_path), workers=2, show_progress=False),
                lambda: run_ray(tiny_config(tmp_path), address="", workers=2, show_progress=False)):
        with pytest.raises(DataFormatError, match=f"{first.name}.*schema version 99"):
            run()
        assert [p.name for p in shard_files(tmp_path, "tiny")] == [first.name]  # no unit ran
        assert not (tmp_path / "job.json").exists()


def test_the_default_path_does_not_import_ray():
    code = ("import sys, controller.data.datagen, controller.ray_engine, teleop_app.evaluation.pool, "
            "teleop_app.commands.datagen; assert 'ray' not in sys.modules, 'ray imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
