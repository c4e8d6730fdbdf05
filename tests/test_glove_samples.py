import numpy as np
import pytest

from teleop_app.glove.frame import GLOVE_TOPIC
from teleop_app.glove.replay import load_glove_recording
from teleop_app.glove.samples import SAMPLES, write_synthetic_recording
from teleop_app.recording import DEFAULT_RECORDINGS_ROOT, SUFFIX, read_recording


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_sample_recordings_are_present_intact_long_and_small(name):
    path = DEFAULT_RECORDINGS_ROOT / f"{name}{SUFFIX}"
    assert path.stat().st_size < 1.5e6
    frames, recv, rec = load_glove_recording(path.name)
    assert rec.ok and rec.header.topics == [GLOVE_TOPIC] and rec.header.rate_hz == 60.0
    assert frames[-1].t_s - frames[0].t_s >= 30.0
    assert 0.95 * 60 * 30 < len(frames) and frames[0].keypoints.dtype == np.float32
    assert np.all(np.diff(recv) > 0)


def test_sample_recording_regenerates_to_the_same_frames(tmp_path):
    name = "pinch_regrasp"
    description, script, config = SAMPLES[name]
    write_synthetic_recording(tmp_path / "x.dgrec", script, config, description, created_unix_s=0.0)
    new = read_recording(tmp_path / "x.dgrec")
    old = read_recording(DEFAULT_RECORDINGS_ROOT / f"{name}{SUFFIX}")
    assert new.header == old.header and len(new.records) == len(old.records)
    for a, b in zip(new.records[::50], old.records[::50]):
        assert a.message["seq"] == b.message["seq"]
        np.testing.assert_allclose(a.message["keypoints"], b.message["keypoints"], atol=1e-6,
                                   err_msg="samples are stale: python -m teleop_app.glove.samples")
