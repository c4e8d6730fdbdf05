"""`dexgen train` in one process: a dataset folder in, a resumable pickle-free checkpoint with normalizer and manifest hash out."""

import argparse
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from safetensors import safe_open

from controller.model import config_by_name, load_checkpoint
from controller.model.distributed import DistContext, folder_datasets, manifest_hash
from helpers import write_toy_dataset
from teleop_app.commands import train as train_cmd


def _args(data: Path, out: Path, *extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    train_cmd.add_arguments(parser)
    return parser.parse_args(["--data", str(data), "--out", str(out), "--config", "toy", "--batch-size", "32",
                              "--set", "train.warmup_steps=2", "--set", "train.lr=1e-3", "--set", "train.val_every=3",
                              "--set", "train.progress=false", "--set", "train.log_every=1", "--set", "train.normalizer_batches=4", *extra])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_toy_dataset(tmp_path_factory.mktemp("toydata"))


def test_overrides_and_flags_build_the_run_config(tmp_path):
    cfg = train_cmd.build_run_config(_args(tmp_path, tmp_path, "--steps", "7", "--set", "train.betas=[0.8, 0.9]",
                                           "--set", 'model_overrides={"unet_hidden": 48}'))
    assert cfg.model == "toy" and cfg.train.steps == 7 and cfg.batch_size == 32 and cfg.train.lr == 1e-3
    assert cfg.train.betas == (0.8, 0.9) and cfg.train.progress is False
    assert config_by_name(cfg.model, **cfg.model_overrides).unet_hidden == 48
    with pytest.raises(ValueError):
        train_cmd.build_run_config(_args(tmp_path, tmp_path, "--set", "train.nope=1"))


def test_folder_split_is_disjoint_and_holds_out_validation(dataset):
    ranks = [folder_datasets(dataset, DistContext(rank=r, world_size=2), batch_size=32, val_fraction=0.25)
             for r in range(2)]
    assert all(d.split == "shards" for d in ranks)
    files = [{s.path.name for s in d.train.shards} for d in ranks]
    val = {s.path.name for s in ranks[0].val.shards}
    assert files[0] and files[1] and not files[0] & files[1] and not (files[0] | files[1]) & val
    assert len(files[0] | files[1] | val) == 4
    # Too few shards for 4 ranks + validation: rows in memory, still disjoint, same held-out rows on every rank.
    small = [folder_datasets(dataset, DistContext(rank=r, world_size=4), batch_size=16, val_fraction=0.1)
             for r in range(4)]
    assert all(d.split == "rows" for d in small)
    states = [d.train.arrays["state"][:, 0] for d in small]
    assert sum(len(s) for s in states) + small[0].val_rows == 4 * 96
    assert len(np.unique(np.concatenate(states))) == sum(len(s) for s in states)
    np.testing.assert_array_equal(small[0].val.arrays["state"], small[3].val.arrays["state"])


def test_train_writes_checkpoint_and_resumes(dataset, tmp_path, caplog):
    out = tmp_path / "run"
    assert train_cmd.main(_args(dataset, out, "--steps", "4")) == 0
    files = sorted(p.name for p in out.iterdir())
    assert files == ["checkpoint.json", "ema.safetensors", "optimizer.safetensors", "weights.safetensors"]
    meta = json.loads((out / "checkpoint.json").read_text())
    assert meta["step"] == 4 and meta["data_manifest_hash"] == manifest_hash(dataset)
    assert set(meta["normalizer"]) == {"state", "keypoint_offsets", "hand_q_target"}
    assert meta["extra"]["transitions_seen"] == 4 * 32 and meta["extra"]["world_size"] == 1
    assert meta["extra"]["val_history"]
    for f in out.glob("*.safetensors"):  # torch.save writes a zip of pickles, a bare pickle starts with 0x80
        assert not zipfile.is_zipfile(f) and f.read_bytes()[:1] != b"\x80"
        with safe_open(str(f), framework="pt") as st:
            assert list(st.keys())
    first = load_checkpoint(out)

    assert train_cmd.main(_args(dataset, out, "--steps", "7", "--json")) == 0
    resumed = load_checkpoint(out)
    assert resumed.step == 7 and resumed.meta["extra"]["transitions_seen"] == 7 * 32
    # Step counter continued (AdamW's own step count too), and the stored normalizer was kept, not refitted.
    steps = {k: float(v) for k, v in resumed.optimizer_state["state"][0].items() if k == "step"}
    assert steps == {"step": 7.0} and float(first.optimizer_state["state"][0]["step"]) == 4.0
    for name in ("state", "keypoint_offsets", "hand_q_target"):
        assert (first.normalizer.mean[name] == resumed.normalizer.mean[name]).all()
    history = resumed.meta["extra"]["loss_history"]
    assert [s for s, _ in history] == list(range(1, 8)) and history[:4] == first.meta["extra"]["loss_history"]


def test_bad_data_folder_is_an_error(tmp_path):
    assert train_cmd.main(_args(tmp_path / "missing", tmp_path / "run", "--steps", "2")) == 1


def test_nproc_reruns_itself_under_torchrun(tmp_path, monkeypatch):
    calls = []
    monkeypatch.delenv("LOCAL_RANK", raising=False)
    monkeypatch.setattr("subprocess.call", lambda argv: calls.append(argv) or 0)
    assert train_cmd.main(_args(tmp_path / "d", tmp_path / "o", "--nproc", "2", "--steps", "5", "--json")) == 0
    argv = calls[0]
    assert argv[1:6] == ["-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m"]
    assert argv[6] == "teleop_app.commands.train" and "--nproc" not in argv
    assert argv[argv.index("--steps") + 1] == "5" and "train.log_every=1" in argv and "--json" in argv


def test_init_checkpoint_starts_from_its_weights_and_normalizer(dataset, tmp_path):
    """A fine-tuning run starts at the init checkpoint's EMA weights and keeps its normalizer; a mismatched
    model config is refused."""
    import torch

    base = tmp_path / "base"
    assert train_cmd.main(_args(dataset, base, "--steps", "3")) == 0
    ft = tmp_path / "ft"
    assert train_cmd.main(_args(dataset, ft, "--steps", "1", "--set", f"train.init_checkpoint={base}",
                                "--set", "train.lr=0", "--set", "train.weight_decay=0")) == 0
    a, b = load_checkpoint(base), load_checkpoint(ft)
    assert b.step == 1 and b.meta["extra"]["init_checkpoint"] == str(base) and b.meta["extra"]["init_step"] == 3
    for k, v in a.ema_weights.items():  # lr 0: one step changes nothing, so the weights are the init's EMA
        assert torch.equal(b.weights[k], v), k
    for name in ("state", "keypoint_offsets", "hand_q_target"):
        assert (a.normalizer.mean[name] == b.normalizer.mean[name]).all()
    bad = tmp_path / "bad"
    assert train_cmd.main(_args(dataset, bad, "--steps", "1", "--set", f"train.init_checkpoint={base}",
                                "--set", 'model_overrides={"unet_hidden": 24}')) != 0
