"""`dexgen bench camera --json` prints one JSON object with the figures docs/benchmarks.md names (a short run)."""
import json
import subprocess
import sys

import pytest


def test_bench_camera_prints_its_figures(hand_clips):
    out = subprocess.run([sys.executable, "-m", "teleop_app.cli", "bench", "camera", "--json", "--video",
                          str(hand_clips["right"]), "--max-frames", "15"],
                         capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout)
    assert r["frame_size"] == [640, 480] and len(r["cpus"]) == 1 and r["frames"] == 15
    for k in ("fps", "p50_ms", "p99_ms", "track_p99_ms", "capture_to_publish_p99_ms", "fps_cpu", "cpu_ms_per_frame"):
        assert r[k] > 0, k
    assert r["p99_ms"] >= r["p50_ms"] and r["tracked_fraction"] > 0.9
    assert r["counts"]["captured"] == 25  # 10 warm-up frames, then the 15 timed


def test_bench_camera_without_a_video_says_what_it_needs():
    out = subprocess.run([sys.executable, "-m", "teleop_app.cli", "bench", "camera", "--json"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "needs --video FILE" in out.stderr


@pytest.mark.heavy
def test_e2e_bench_from_a_video_times_capture_to_applied(hand_clips, capfd):
    from teleop_app import cli

    rc = cli.main(["--log-level", "WARNING", "bench", "e2e", "--json", "--no-arm", "--video", str(hand_clips["right"]),
                   "--e2e-raw-seconds", "3", "--e2e-assisted-seconds", "0"])
    assert rc == 0
    result = json.loads(capfd.readouterr().out)
    assert result["glove"].startswith("camera: right.avi")
    total = result["raw"]["total"]
    assert total["n"] > 0 and 0 < total["p50_ms"] <= total["p99_ms"]
    # t0 is the capture: the frame's glove transit includes tracking, so it is not faster than MediaPipe.
    assert result["raw"]["glove_transit"]["p50_ms"] > 1.0
    assert result["assisted"]["total"]["n"] == 0
