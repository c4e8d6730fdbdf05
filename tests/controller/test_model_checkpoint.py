"""Checkpoints: safetensors + JSON only, identical outputs after a round trip, normalizer stored, resumable training."""

import json

import numpy as np
import pytest
import torch

from controller.model import (
    SCHEMA_VERSION,
    InMemoryDataset,
    TrainConfig,
    config_by_name,
    load_checkpoint,
    load_policy,
    train,
)
from controller.model.toy import ToyMixture


@pytest.fixture(scope="module")
def toy_data():
    cfg = config_by_name("toy")
    data = ToyMixture(cfg).sample(1024, np.random.default_rng(0))
    data.pop("which")
    return cfg, InMemoryDataset(data, batch_size=64)


def _tc(steps: int) -> TrainConfig:
    return TrainConfig(steps=steps, lr=1e-3, warmup_steps=2, progress=False, val_every=2, checkpoint_every=100)


def test_round_trip_gives_identical_outputs(tmp_path, toy_data):
    cfg, data = toy_data
    result = train(cfg, data, train_config=_tc(4), out_dir=tmp_path, val_data=data, data_manifest_hash="abc123")
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "checkpoint.json", "ema.safetensors", "optimizer.safetensors", "weights.safetensors"]
    meta = json.loads((tmp_path / "checkpoint.json").read_text())
    assert meta["schema_version"] == SCHEMA_VERSION and meta["step"] == 4 and meta["data_manifest_hash"] == "abc123"
    assert result.val_history and all(np.isfinite(v) for _, v in result.val_history)

    state = np.random.default_rng(1).standard_normal(288).astype(np.float32)
    command = np.full((2, 8, 3), 0.01)
    for use_ema in (True, False):
        loaded = load_policy(tmp_path, use_ema=use_ema, seed=11)
        fresh = result.policy(use_ema=use_ema, seed=11)
        a = loaded.act(state, "default", command, guidance_strength=0.5)
        b = fresh.act(state, "default", command, guidance_strength=0.5)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


def test_normalizer_is_stored_and_applied(tmp_path, toy_data):
    cfg, data = toy_data
    result = train(cfg, data, train_config=_tc(2), out_dir=tmp_path)
    ckpt = load_checkpoint(tmp_path)
    for f in ("state", "keypoint_offsets", "hand_q_target"):
        assert torch.equal(ckpt.normalizer.mean[f], result.normalizer.mean[f])
        assert torch.equal(ckpt.normalizer.std[f], result.normalizer.std[f])
    # The stats are the data's, and the policy uses them: shifting the stored offset mean shifts Δx by as much.
    raw = np.concatenate([b["keypoint_offsets"].reshape(len(b["keypoint_offsets"]), -1) for b in data])
    np.testing.assert_allclose(ckpt.normalizer.mean["keypoint_offsets"].numpy(), raw.mean(0), atol=1e-5)
    meta = json.loads((tmp_path / "checkpoint.json").read_text())
    shift = 0.003
    meta["normalizer"]["keypoint_offsets"]["mean"] = [m + shift for m in meta["normalizer"]["keypoint_offsets"]["mean"]]
    meta["normalizer"]["keypoint_offsets"]["min"] = [m + shift for m in meta["normalizer"]["keypoint_offsets"]["min"]]
    meta["normalizer"]["keypoint_offsets"]["max"] = [m + shift for m in meta["normalizer"]["keypoint_offsets"]["max"]]
    state = np.zeros(288, np.float32)
    _, before = load_policy(tmp_path, seed=0).act(state)
    (tmp_path / "checkpoint.json").write_text(json.dumps(meta))
    _, after = load_policy(tmp_path, seed=0).act(state)
    np.testing.assert_allclose(after - before, shift, atol=1e-5)


def test_resume_continues_step_and_optimizer(tmp_path, toy_data):
    cfg, data = toy_data
    train(cfg, data, train_config=_tc(3), out_dir=tmp_path)
    first = load_checkpoint(tmp_path)
    assert first.step == 3 and first.optimizer_state is not None
    resumed = train(cfg, data, train_config=_tc(5), out_dir=tmp_path)
    assert resumed.step == 5 and load_checkpoint(tmp_path).step == 5
    with pytest.raises(ValueError):
        train(config_by_name("toy", unet_hidden=64), data, train_config=_tc(6), out_dir=tmp_path)


def test_bad_checkpoint_dir_raises(tmp_path):
    with pytest.raises(ValueError):
        load_policy(tmp_path)
    (tmp_path / "checkpoint.json").write_text(json.dumps({"schema_version": 999, "kind": "dexgen"}))
    with pytest.raises(ValueError):
        load_checkpoint(tmp_path)
