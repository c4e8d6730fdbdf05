"""A hand video turned into a glove recording: every frame tracked offline, stamped with video time."""
from __future__ import annotations

import dataclasses
import hashlib
import logging
from pathlib import Path

from tqdm import tqdm

from teleop_app.bus import keys
from teleop_app.glove.camera import CameraConfig, CameraStats, source_name, track_video
from teleop_app.recording import RecordingHeader, RecordingWriter

log = logging.getLogger(__name__)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_video_recording(cfg: CameraConfig, out: str | Path, *, meta: dict | None = None,
                          created_unix_s: float | None = None, progress: bool = False) -> CameraStats:
    """Track every frame of `cfg.video` and write its glove frames to `out` (which must not exist).

    `t_s` and `recv_s` are the frame's time in the video (index / fps), `seq` its index, so frames without a
    tracked hand are gaps. Returns the per-frame outcome counts; `meta` is added to the header's.
    """
    video = Path(cfg.video)
    reader, framer, frames = track_video(cfg)
    header = RecordingHeader(
        source=source_name(cfg), rate_hz=reader.fps, hand_model=None, topics=[keys.GLOVE_FRAME],
        meta={"generator": "dexgen record-video", "video": video.name, "video_sha256": _sha256(video),
              "video_fps": reader.fps, "video_frames": reader.frame_count,
              "camera_config": dataclasses.asdict(cfg) | {"video": video.name}, **(meta or {})},
    )
    if created_unix_s is not None:
        header.created_unix_s = created_unix_s
    with RecordingWriter(out, header) as writer, tqdm(total=reader.frame_count or None, unit="frame",
                                                      disable=None if progress else True,
                                                      desc=Path(out).name) as bar:
        for vf in frames:
            if vf.glove is not None:
                writer.write(keys.GLOVE_FRAME, vf.glove.to_message(), recv_s=vf.t_video_s)
            bar.update(1)
            bar.set_postfix(tracked=framer.stats.tracked, lost=framer.stats.captured - framer.stats.tracked,
                            refresh=False)
    return framer.stats


def summary(stats: CameraStats) -> str:
    lost = stats.captured - stats.tracked
    return (f"{stats.tracked}/{stats.captured} frames tracked ({100 * stats.tracked_fraction:.1f} %), {lost} lost: "
            f"no hand {stats.no_hand}, low confidence {stats.low_confidence}, wrong hand {stats.wrong_hand}; "
            f"frames with two hands {stats.two_hands}")
