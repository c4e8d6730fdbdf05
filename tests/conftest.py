"""Shared fixtures: the real right-hand video (shipped beside the repository, not in it) and short clips cut from it,
a viser server, a Ray session.

The shared plain helpers (`wait_for`, `write_toy_dataset`) are in tests/helpers.py; this folder goes on sys.path
here, so `from helpers import ...` works from any test folder and in any pytest import mode. (A conftest is not
importable by name: pytest unloads `conftest` before each folder's own, e.g. tests/faults/conftest.py.)
"""
import os
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
if str(Path(__file__).parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).parent))
VIDEO_NAME = "human_hand_video.mp4"


@pytest.fixture(scope="session", autouse=True)
def _bus_credentials_home(tmp_path_factory):
    """Rig credentials that a test makes (a secured topology, a CLI node) go to a folder of the run, never to
    ~/.config/dexgen; set in os.environ so spawned nodes find the same folder."""
    old = os.environ.get("DEXGEN_CONFIG_HOME")
    os.environ["DEXGEN_CONFIG_HOME"] = str(tmp_path_factory.mktemp("dexgen-config"))
    yield
    if old is None:
        os.environ.pop("DEXGEN_CONFIG_HOME", None)
    else:
        os.environ["DEXGEN_CONFIG_HOME"] = old


def find_hand_video() -> Path | None:
    """$DEXGEN_HAND_VIDEO, else the copy shipped in recordings/video/ (dex-retargeting's MIT-licensed example)."""
    env = os.environ.get("DEXGEN_HAND_VIDEO")
    candidates = [Path(env)] if env else []
    candidates.append(REPO / "recordings" / "video" / VIDEO_NAME)
    return next((p for p in candidates if p.is_file()), None)


@pytest.fixture(autouse=True)
def rig_state_dir(tmp_path_factory, monkeypatch):
    """Each test its own rig state folder (the robot's e-stop file): nothing a test engages outlives it. Node
    processes a test starts inherit it."""
    path = tmp_path_factory.mktemp("rig-state")
    monkeypatch.setenv("DEXGEN_STATE_DIR", str(path))
    return path


@pytest.fixture(scope="session")
def hand_video() -> Path:
    path = find_hand_video()
    if path is None:
        pytest.fail(f"the real hand video ({VIDEO_NAME}, dex-retargeting's example, shipped in recordings/video/) is "
                    "missing: neither recordings/video/ nor $DEXGEN_HAND_VIDEO has it")
    return path


def _write_clip(path: Path, frames: list[np.ndarray], fps: float = 30.0) -> Path:
    import cv2

    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert writer.isOpened(), "OpenCV cannot write MJPG here"
    for f in frames:
        writer.write(f)
    writer.release()
    return path


@pytest.fixture(scope="session")
def hand_clips(hand_video, tmp_path_factory) -> dict[str, Path]:
    """Short clips from the video's first second: the right hand as shot, mirrored (a left hand), and both side
    by side (the hand's neighbourhood and its mirror image); plus a clip with no hand at all."""
    import cv2

    cap = cv2.VideoCapture(str(hand_video))
    frames = []
    while len(frames) < 30:
        ok, img = cap.read()
        assert ok, "the hand video is shorter than one second"
        frames.append(cv2.resize(img, (640, 360), interpolation=cv2.INTER_AREA))
    cap.release()
    out = tmp_path_factory.mktemp("clips")
    crop = [f[:, 160:480] for f in frames]  # the hand is in the middle of the picture
    rng = np.random.default_rng(0)
    empty = [np.clip(f[200:, :] * 0 + 90 + rng.normal(0, 8, (160, 640, 3)), 0, 255).astype(np.uint8)
             for f in frames]
    return {
        "right": _write_clip(out / "right.avi", frames),
        "left": _write_clip(out / "left.avi", [cv2.flip(f, 1) for f in frames]),
        "two": _write_clip(out / "two.avi", [np.hstack([c, cv2.flip(c, 1)]) for c in crop]),
        "no_hand": _write_clip(out / "no_hand.avi", empty),
    }


@pytest.fixture()
def server():
    """A viser server on a free local port, for the console's panels and views to draw into; stopped after the test.
    (tests/web/test_web_scene.py keeps one per module: its scene is built once.)"""
    import viser

    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def ray_session():
    """One small Ray instance per test module (2 CPUs, as on this machine); shut down after it."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, logging_level="WARNING", log_to_driver=False)
    yield ray
    ray.shutdown()
