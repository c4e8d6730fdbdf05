"""The streaming reader: shuffled batches of the training contract, each row once per epoch, few shards in memory."""

import numpy as np
import pytest

from controller.data.loader import ShardDataset, fit_stats
from controller.data.shards import build_manifest, shard_name, write_shard
from helpers import fake_rows


@pytest.fixture
def dataset_dir(tmp_path):
    sizes = [37, 50, 0, 64, 23, 41]
    offset = 0
    for unit, n in enumerate(sizes):
        rows = fake_rows(n, offset)
        if n:
            rows["drop_flag"][-3:] = 1  # the drop filter's rows, skipped by default
        write_shard(tmp_path / shard_name("t", unit % 2, unit), rows, {})
        offset += n
    build_manifest(tmp_path, "t")
    return tmp_path, sum(sizes), 3 * sum(1 for n in sizes if n)


def test_batches_shapes_and_one_pass_per_epoch(dataset_dir):
    root, total, dropped = dataset_dir
    ds = ShardDataset(root, batch_size=16, buffer_shards=2, seed=3)
    seen = []
    batches = list(ds)
    for b in batches:
        assert set(b) == {"state", "mode", "keypoint_offsets", "hand_q_target"}
        n = len(b["mode"])
        assert b["state"].shape == (n, 288) and b["state"].dtype == np.float32
        assert b["mode"].dtype == np.int64 and b["keypoint_offsets"].shape == (n, 2, 8, 3)
        assert b["hand_q_target"].shape == (n, 16) and b["hand_q_target"].dtype == np.float32
        seen += b["state"][:, 0].astype(int).tolist()
    assert all(len(b["mode"]) == 16 for b in batches[:-1])
    assert len(seen) == len(set(seen)) == total - dropped
    assert seen != sorted(seen)  # shuffled
    second = [x for b in ds for x in b["state"][:, 0].astype(int).tolist()]
    assert sorted(second) == sorted(seen) and second != seen  # a new order each epoch
    everything = ShardDataset(root, batch_size=16, skip_dropped=False, shuffle=False)
    assert sum(len(b["mode"]) for b in everything) == total


def test_ranks_split_the_shards_and_contract_matches_the_model(dataset_dir):
    root, total, dropped = dataset_dir
    parts = [ShardDataset(root, batch_size=8, rank=r, world_size=2) for r in range(2)]
    ids = [x for ds in parts for b in ds for x in b["state"][:, 0].astype(int).tolist()]
    assert len(ids) == len(set(ids)) == total - dropped
    from controller.model.config import DexGenConfig
    from controller.model.data import batch_to_tensors

    batch = next(iter(parts[0]))
    tensors = batch_to_tensors(batch, DexGenConfig())
    assert tensors["keypoint_offsets"].shape == (8, 48)


def test_fit_stats(dataset_dir):
    root, _, _ = dataset_dir
    stats = fit_stats(ShardDataset(root, batch_size=32), max_rows=100)
    mean, std = stats["keypoint_offsets"]
    assert mean.shape == (48,) and np.all(std > 0)
    assert stats["state"][0].shape == (288,) and stats["hand_q_target"][0].shape == (16,)
