"""The sample glove recordings in recordings/ as keypoint streams: the input of the retarget and round_trip benches."""
from __future__ import annotations


def glove_streams(real: bool = False) -> dict:
    """{name: (keypoints (N, 21, 3), rate_hz)} of the synthetic sample recordings in recordings/, or (`real`) of
    the ones of a real hand (any other source: `camera:...` tracked from a video, `leap:...` from a Leap Motion
    recording)."""
    import numpy as np

    # deferred: they pull in mujoco, which importing this module does not need
    from teleop_app.glove.replay import load_glove_recording
    from teleop_app.recording import DEFAULT_RECORDINGS_ROOT

    out = {}
    for p in sorted(DEFAULT_RECORDINGS_ROOT.glob("*.dgrec")):
        frames, _, rec = load_glove_recording(p.name)
        if (not rec.header.source.startswith("synthetic")) == real and frames:
            out[p.stem] = (np.stack([f.keypoints for f in frames]), float(rec.header.rate_hz or 60.0))
    return out


def sample_glove_streams() -> list:
    """Keypoint streams (N, 21, 3) of every synthetic sample recording in recordings/."""
    streams = [kps for kps, _ in glove_streams().values()]
    if not streams:
        # looked up at call time: tests patch it where it is defined
        from teleop_app.recording import DEFAULT_RECORDINGS_ROOT

        raise SystemExit(f"no sample recordings in {DEFAULT_RECORDINGS_ROOT}")
    return streams
