"""`dexgen bench camera --json` prints one JSON object with the figures docs/benchmarks.md names (a short run)."""
import json
import subprocess
import sys
from pathlib import Path

import pytest


def test_bench_camera_prints_its_figures(hand_clips):
    out = subprocess.run([sys.executable, "-m", "teleop_app.cli", "bench", "camera", "--json", "--set",
                          f"video={hand_clips['right']}", "--set", "max_frames=15"],
                         capture_output=True, text=True, timeout=180)
    assert out.returncode in (0, 1), out.stderr[-2000:]
    r = json.loads(out.stdout)
    assert out.returncode == (1 if r["missed"] else 0) and set(r["targets"]) == {"fps"}  # 30 fps on one core
    assert r["frame_size"] == [640, 480] and len(r["cpus"]) == 1 and r["frames"] == 15
    for k in ("fps", "p50_ms", "p99_ms", "track_p99_ms", "capture_to_publish_p99_ms", "fps_cpu", "cpu_ms_per_frame"):
        assert r[k] > 0, k
    assert r["p99_ms"] >= r["p50_ms"] and r["tracked_fraction"] > 0.9
    assert r["counts"]["captured"] == 25  # 10 warm-up frames, then the 15 timed


def test_bench_camera_without_a_video_says_what_it_needs():
    for video, why in (("", "needs --set video=FILE"), ("/no/such.mp4", "no video file /no/such.mp4")):
        out = subprocess.run([sys.executable, "-m", "teleop_app.cli", "bench", "camera", "--json", "--set",
                              f"video={video}"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and why in out.stderr


def test_bench_camera_defaults_to_the_shipped_hand_video():
    from teleop_app.benchmarks.camera import Config

    assert Path(Config().video).is_file() and Path(Config().video).parent.name == "video"


@pytest.mark.heavy
def test_e2e_bench_from_a_video_times_capture_to_applied(hand_clips, capfd):
    from teleop_app import cli

    rc = cli.main(["--log-level", "WARNING", "bench", "e2e", "--json", "--set", "with_arm=false", "--set",
                   f"camera_video={hand_clips['right']}", "--set", "seconds_raw=3", "--set", "seconds_assisted=0"])
    result = json.loads(capfd.readouterr().out)
    assert rc == (1 if result["missed"] else 0) and set(result["targets"]) == {"raw_p99_ms"}
    assert result["glove"].startswith("camera: right.avi")
    total = result["raw"]["total"]
    assert total["n"] > 0 and 0 < total["p50_ms"] <= total["p99_ms"]
    # t0 is the capture: the frame's glove transit includes tracking, so it is not faster than MediaPipe.
    assert result["raw"]["glove_transit"]["p50_ms"] > 1.0
    assert result["assisted"]["total"]["n"] == 0
