"""Two-process CPU data-parallel training under torchrun (gloo): one checkpoint, identical ranks, a falling loss."""

import json
import os
import subprocess
import sys

import numpy as np

from helpers import write_toy_dataset


def test_torchrun_two_processes(tmp_path):
    data = write_toy_dataset(tmp_path / "data", shards=5, rows_per_shard=96)
    out = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "teleop_app.commands.train", "--data", str(data), "--out", str(out), "--config", "toy",
           "--steps", "20", "--batch-size", "32", "--json",
           "--set", "train.lr=2e-3", "--set", "train.warmup_steps=2", "--set", "train.log_every=1",
           "--set", "train.val_every=10", "--set", "train.progress=false", "--set", "val_fraction=0.2"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    assert [p.relative_to(out).as_posix() for p in out.rglob("checkpoint.json")] == ["checkpoint.json"]
    meta = json.loads((out / "checkpoint.json").read_text())
    extra = meta["extra"]
    assert meta["step"] == 20 and extra["world_size"] == 2
    hashes = extra["rank_param_sha256"]  # each rank hashed its own weights + EMA at the save
    assert len(hashes) == 2 and hashes[0] == hashes[1]
    assert extra["transitions_seen"] == 20 * 2 * 32
    losses = np.array([loss for _, loss in extra["loss_history"]])
    assert len(losses) == 20 and losses[-5:].mean() < 0.8 * losses[:3].mean(), losses
    summary = json.loads(proc.stdout.strip().splitlines()[-1])  # only rank 0 prints it
    assert summary["world_size"] == 2 and summary["steps"] == 20 and summary["val_loss"] is not None
    assert proc.stdout.count('"steps"') == 1


def test_multi_node_form_runs_through_a_c10d_rendezvous(tmp_path):
    """`dexgen train --nnodes 1 --rdzv-endpoint HOST:PORT --nproc 2`: the multi-node launch (what each Slurm node
    runs) on one machine; the two ranks meet at the rendezvous and save one checkpoint with identical weights."""
    from teleop_app.bus.config import find_free_base_port

    data = write_toy_dataset(tmp_path / "data", shards=5, rows_per_shard=96)
    out = tmp_path / "run"
    port = find_free_base_port(1)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "teleop_app.cli", "train", "--data", str(data), "--out", str(out), "--config", "toy",
           "--steps", "4", "--batch-size", "16", "--json", "--nproc", "2", "--nnodes", "1", "--node-rank", "0",
           "--rdzv-endpoint", f"127.0.0.1:{port}", "--rdzv-id", "test",
           "--set", "train.val_every=10", "--set", "train.progress=false", "--set", "val_fraction=0.2"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert f"--rdzv_endpoint=127.0.0.1:{port}" in proc.stderr and "--standalone" not in proc.stderr
    extra = json.loads((out / "checkpoint.json").read_text())["extra"]
    assert extra["world_size"] == 2 and len(set(extra["rank_param_sha256"])) == 1


def test_several_nodes_need_a_rendezvous_endpoint(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "teleop_app.cli", "train", "--data", str(tmp_path), "--out",
                           str(tmp_path / "run"), "--nnodes", "2"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--rdzv-endpoint" in proc.stderr
