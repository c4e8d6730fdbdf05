"""Camera benchmark: MediaPipe tracking + glove-frame publishing per frame of a hand video, as fast as it goes.

Each frame: decode and fit to the stream size (640x480), track, build the glove frame, publish it on a real
loopback bus. `fps` is frames per second of that whole loop, `p99_ms` the per-frame time, `capture_to_publish`
the time from the decoded frame to its `put` returning (the camera's share of the capture -> robot latency),
`fps_cpu` the rate from the CPU time the process used (what a core of its own would give on a shared machine).
The process is pinned to `cores` CPUs (MediaPipe's own threads included), one by default.
"""
from __future__ import annotations

import dataclasses
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from teleop_app.benchmarks import UsageError, at_least, with_targets
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.glove.camera import CameraConfig, FrameReader, HandFramer, HandTracker, source_name
from teleop_app.recording.paths import SHIPPED_HAND_VIDEO
from teleop_app.topology import NODE_TABLE, TopologyConfig

log = logging.getLogger(__name__)

FPS_TARGET = 30.0  # a 30 fps camera, on one core at 640x480 (docs/camera.md)


def _pin(cores: int) -> list[int]:
    cpus = sorted(os.sched_getaffinity(0))
    chosen = cpus[-cores:] if cores > 0 else cpus
    os.sched_setaffinity(0, chosen)
    return chosen


@dataclass
class Config:
    video: str = SHIPPED_HAND_VIDEO  # the hand video to track (default: dex-retargeting's, shipped in recordings/video)
    cores: int = 1  # pin to this many CPUs (0 = all)
    max_frames: int = 0  # time only the first N frames (0 = all)
    warmup_frames: int = 10
    camera: CameraConfig = field(default_factory=CameraConfig)  # e.g. --set camera.model_complexity=1
    SHORT: ClassVar[dict] = {}  # not in `dexgen bench all` (it needs a video)


def run(bench: Config) -> dict[str, Any]:
    """Track `video` (every frame, or the first max_frames) and report fps, per-frame times and tracking counts."""
    if not bench.video:
        raise UsageError("needs --set video=FILE (a hand video, e.g. recordings/video/human_hand_video.mp4)")
    if not Path(bench.video).is_file():
        raise UsageError(f"no video file {bench.video}")
    video, cores, max_frames, warmup_frames = bench.video, bench.cores, bench.max_frames, bench.warmup_frames
    cfg = dataclasses.replace(bench.camera, video=video, realtime=False, loop=False)
    pinned = _pin(cores)
    reader = FrameReader(cfg)
    tracker = HandTracker(cfg)
    framer = HandFramer(cfg, source_name(cfg))
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    frame_ms, track_ms, publish_ms = [], [], []
    n = 0
    cpu0 = wall0 = 0.0
    try:
        with Bus(topo.bus_for("input"), node="input") as bus:
            pub = bus.publisher(keys.GLOVE_FRAME)
            while not max_frames or n < max_frames + warmup_frames:
                if n == warmup_frames:
                    cpu0, wall0 = time.process_time(), time.perf_counter()
                t0 = time.perf_counter()
                image = reader.read()
                if image is None:
                    break
                t1 = time.perf_counter()
                result = tracker.process(image)
                t2 = time.perf_counter()
                glove = framer.frame(result, time.monotonic(), n, (t2 - t1) * 1e3)
                if glove is not None:
                    msg = glove.to_message()
                    msg["t_s"] = time.time()
                    pub.put(msg)
                t3 = time.perf_counter()
                if n >= warmup_frames:  # the first calls set up TFLite's delegates
                    frame_ms.append((t3 - t0) * 1e3)
                    track_ms.append((t2 - t1) * 1e3)
                    if glove is not None:
                        publish_ms.append((t3 - t1) * 1e3)
                n += 1
            cpu_s, wall_s = time.process_time() - cpu0, time.perf_counter() - wall0
    finally:
        tracker.close()
        reader.close()
    if not frame_ms:
        raise ValueError(f"{video!r} has no more than {warmup_frames} frames to time")
    ms = np.asarray(frame_ms)
    st = framer.stats
    cap = np.asarray(publish_ms) if publish_ms else np.zeros(1)
    result = {
        "video": os.path.basename(video),
        "frame_size": [cfg.width, cfg.height],
        "model_complexity": cfg.model_complexity,
        "two_hands": cfg.two_hands,
        "cpus": pinned,
        "frames": int(len(ms)),
        "fps": float(1e3 / ms.mean()),
        # CPU seconds this process used (all its threads): on a machine shared with other work, 1 / this per frame
        # is the rate one core of our own would give, where `fps` also counts the time others held the core.
        "cpu_ms_per_frame": float(cpu_s / len(ms) * 1e3),
        "fps_cpu": float(len(ms) / cpu_s) if cpu_s > 0 else None,
        "cpu_utilisation": float(cpu_s / wall_s) if wall_s > 0 else None,
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "track_p50_ms": float(np.percentile(track_ms, 50)),
        "track_p99_ms": float(np.percentile(track_ms, 99)),
        "capture_to_publish_p50_ms": float(np.percentile(cap, 50)),
        "capture_to_publish_p99_ms": float(np.percentile(cap, 99)),
        "tracked_fraction": st.tracked_fraction,
        "counts": st.as_dict(),
    }
    return with_targets(result, {"fps": at_least(result["fps"], FPS_TARGET)})
