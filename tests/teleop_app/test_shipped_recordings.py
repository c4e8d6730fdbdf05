"""Every recording shipped in recordings/ reads whole: no damage, its close record present (the picker would show
it as damaged, and the console warned about it at every start)."""
from pathlib import Path

import pytest

from teleop_app.recording import read_recording

SHIPPED = sorted((Path(__file__).resolve().parents[2] / "recordings").glob("*.dgrec"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_a_shipped_recording_reads_without_issues(path):
    rec = read_recording(path, resync=True)
    assert not rec.issues, f"{path.name}: {rec.issues[0]}"
    assert rec.messages("glove/frame")


def test_recordings_are_shipped():
    assert len(SHIPPED) >= 4
