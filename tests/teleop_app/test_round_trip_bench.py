"""`dexgen bench round_trip` prints fingertip errors for stream poses and random poses."""
import numpy as np

from teleop_app.benchmarks import BENCHES
from teleop_app.benchmarks.glove_streams import sample_glove_streams
from teleop_app.benchmarks.round_trip import measure, stream_poses


def test_round_trip_bench_reports_both_pose_sets():
    streams = [s[:121] for s in sample_glove_streams()[:1]]
    assert "round_trip" in BENCHES
    poses = stream_poses(streams, every=60)
    assert poses.shape == (3, 16)
    result = measure(streams, n_random=2, every=60)
    assert result["streams"]["poses"] == 3 and result["random"]["poses"] == 2
    s = result["streams"]
    assert s["median_mm"] <= s["p90_mm"] <= s["max_mm"]
    assert len(s["median_mm_per_finger"]) == 4
    assert s["median_mm"] < 10.0  # poses a human hand asked for come back close (the test of record asserts ≤ 5)
    assert np.isfinite(result["random"]["max_mm"])
