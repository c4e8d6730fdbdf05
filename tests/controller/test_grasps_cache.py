"""The grasp cache on disk: .npz + JSON sidecar round trip, clear errors for empty or corrupt files."""

import json

import numpy as np
import pytest

from controller.grasps import GraspCache, GraspCacheError, GraspGenConfig, generate_grasps, sidecar_path


@pytest.fixture(scope="module")
def cache():
    return generate_grasps("cylinder", 6, GraspGenConfig(reach_cloud_size=2000, surface_pool_size=512), seed=1)


def test_round_trip(cache, tmp_path):
    path = cache.save(tmp_path / "cylinder")
    assert path.name == "cylinder.npz" and sidecar_path(path).is_file()
    loaded = GraspCache.load(path)
    assert loaded.object_name == "cylinder" and len(loaded) == len(cache)
    for name in ("hand_q", "object_pos", "object_quat", "contact_points", "contact_normals", "finger_mask",
                 "nfo_residual", "source"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(cache, name))
    side = json.loads(sidecar_path(path).read_text())
    assert side["object_name"] == "cylinder" and side["counts"]["n_grasps"] == 6
    assert side["config"]["nfo_threshold"] == cache.meta["config"]["nfo_threshold"]
    assert "code_version" in side and side["format_version"] == 1
    with np.load(path, allow_pickle=False) as npz:  # numeric arrays only
        assert all(npz[k].dtype.kind in "fbi" for k in npz.files)


def test_subset(cache):
    sub = cache.subset([0, 2])
    assert len(sub) == 2
    np.testing.assert_array_equal(sub.hand_q[1], cache.hand_q[2])


def test_corrupt_file_names_the_file(tmp_path):
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"not a zip file at all")
    with pytest.raises(GraspCacheError, match="broken.npz"):
        GraspCache.load(bad)


def test_missing_and_empty_and_incomplete(cache, tmp_path):
    with pytest.raises(GraspCacheError, match="nothere.npz"):
        GraspCache.load(tmp_path / "nothere.npz")
    empty = cache.subset(np.zeros(len(cache), dtype=bool))
    path = empty.save(tmp_path / "empty.npz")
    with pytest.raises(GraspCacheError, match="empty.npz.*no grasps"):
        GraspCache.load(path)
    partial = tmp_path / "partial.npz"
    np.savez(partial, hand_q=cache.hand_q)
    with pytest.raises(GraspCacheError, match="partial.npz.*missing"):
        GraspCache.load(partial)
    mismatched = tmp_path / "mismatch.npz"
    arrays = {n: getattr(cache, n) for n in ("hand_q", "object_pos", "object_quat", "contact_points",
                                             "contact_normals", "finger_mask", "nfo_residual", "source")}
    arrays["object_pos"] = arrays["object_pos"][:2]
    np.savez(mismatched, **arrays)
    with pytest.raises(GraspCacheError, match="mismatch.npz"):
        GraspCache.load(mismatched)
