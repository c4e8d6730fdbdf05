import numpy as np
import pytest

from teleop_app.bus import keys
from teleop_app.glove.replay import load_glove_recording
from teleop_app.glove.samples import SAMPLES, write_synthetic_recording
from teleop_app.recording import DEFAULT_RECORDINGS_ROOT, SUFFIX, read_recording

STALE = "samples are stale: python -m teleop_app.glove.samples"


def _assert_close(a, b, where="header"):
    """Equal structure, equal ints/strings, floats and arrays equal up to round-off (another machine's libm)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), f"{where}: keys differ; {STALE}"
        for k in a:
            _assert_close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), f"{where}: lengths differ; {STALE}"
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_close(x, y, f"{where}[{i}]")
    elif isinstance(a, (float, np.ndarray)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6, err_msg=f"{where}; {STALE}")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}; {STALE}"


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_sample_recordings_are_present_intact_long_and_small(name):
    path = DEFAULT_RECORDINGS_ROOT / f"{name}{SUFFIX}"
    assert path.stat().st_size < 1.5e6
    frames, recv, rec = load_glove_recording(path.name)
    assert rec.ok and rec.header.topics == [keys.GLOVE_FRAME] and rec.header.rate_hz == 60.0
    assert frames[-1].t_s - frames[0].t_s >= 30.0
    assert 0.95 * 60 * 30 < len(frames) and frames[0].keypoints.dtype == np.float32
    assert np.all(np.diff(recv) > 0)


def test_sample_recording_regenerates_to_the_same_frames(tmp_path):
    # Decoded values with a tolerance, not bytes: float round-off may differ across machines and BLAS builds.
    name = "pinch_regrasp"
    description, script, config = SAMPLES[name]
    write_synthetic_recording(tmp_path / "x.dgrec", script, config, description, created_unix_s=0.0)
    new = read_recording(tmp_path / "x.dgrec")
    old = read_recording(DEFAULT_RECORDINGS_ROOT / f"{name}{SUFFIX}")
    _assert_close(vars(new.header), vars(old.header))
    assert [r.message["seq"] for r in new.records] == [r.message["seq"] for r in old.records], STALE
    for field in ("keypoints", "wrist_pos", "wrist_quat", "joint_angles"):
        np.testing.assert_allclose(np.stack([r.message[field] for r in new.records]),
                                   np.stack([r.message[field] for r in old.records]), atol=1e-5, err_msg=STALE)
    np.testing.assert_allclose([r.recv_s for r in new.records], [r.recv_s for r in old.records], atol=1e-9)
