"""The sample glove recordings in `recordings/`, regenerated deterministically: `python -m teleop_app.glove.samples [DIR]`."""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from controller.grasps.cache import SHIPPED_GRASP_DIR
from teleop_app.bus import keys
from teleop_app.glove.synthetic import GloveScript, SyntheticGloveConfig, SyntheticSource
from teleop_app.recording import SUFFIX, RecordingHeader, RecordingWriter
from teleop_app.recording.paths import DEFAULT_RECORDINGS_ROOT
from teleop_app.tasks.catalog import TaskStart
from teleop_app.tasks.operator import task_demo_glove
from teleop_app.tasks.scenes import TaskScenes, TaskScenesConfig

log = logging.getLogger(__name__)

# A mildly imperfect operator and tracker: 30 ms latency, 1 % drops, a hand 5 % larger than the model.
_OPERATOR = dict(rate_hz=60.0, latency_s=0.03, drop_prob=0.01, scale=1.05, bone_jitter=0.02)

SAMPLES: dict[str, tuple[str, GloveScript, SyntheticGloveConfig]] = {
    "cube_rotate_palm_up": (
        "reorient a cube held palm up: grasp, roll it, gait the fingers around it, release",
        GloveScript((("open", 2.0), ("cube_grasp", 2.0), ("rolling", 10.0), ("finger_gaiting", 10.0),
                     ("rolling", 6.0), ("release", 1.5), ("open", 0.5)), wrist_motion="palm_up"),
        SyntheticGloveConfig(seed=1, **_OPERATOR),
    ),
    "cube_rotate_palm_down": (
        "reorient a cube held palm down (gravity pulls it out of the hand): grasp, gait, roll, release",
        GloveScript((("open", 2.0), ("cube_grasp", 2.0), ("finger_gaiting", 12.0), ("rolling", 10.0),
                     ("cube_grasp", 2.0), ("release", 1.5), ("open", 2.5)), wrist_motion="palm_down"),
        SyntheticGloveConfig(seed=2, **_OPERATOR),
    ),
    "pinch_regrasp": (
        "pick with a precision pinch while reaching, regrasp to a tripod and a power grasp, release, repeat",
        GloveScript((("open", 2.0), ("precision_pinch", 4.0), ("tripod", 4.0), ("power_grasp", 4.0),
                     ("release", 1.5), ("open", 1.5), ("precision_pinch", 4.0), ("release", 1.5),
                     ("tripod", 4.0), ("power_grasp", 3.0), ("release", 1.5), ("open", 1.0)), wrist_motion="reaching"),
        SyntheticGloveConfig(seed=3, **_OPERATOR),
    ),
}


# Scene recordings: the task operator (`dexgen run`'s "task" script) working on a task's object from one recorded
# start, which the header carries (`meta.task_start`), so a replay starts the robot there and its hand meets the object.
SCENE_SAMPLES: dict[str, tuple[str, str, int]] = {
    "cube_reorient_palm_up": ("reorient_large_up", "turn the 7 cm cube held palm up from its start grasp to a target "
                              "grasp and back, over and over", 11),
    "cube_reorient_palm_down": ("reorient_large_down", "the same palm down (only the fingers keep the cube up)", 12),
}
SCENE_MIN_S = 30.0  # a scene recording is a whole number of the operator's cycles, at least this long


def write_synthetic_recording(path: str | Path, script: GloveScript, config: SyntheticGloveConfig,
                              description: str = "", created_unix_s: float | None = None, *,
                              duration_s: float | None = None, overwrite: bool = True, progress: bool = False) -> int:
    """Record `duration_s` (default: one pass) of `script` to `path`; returns the number of frames written.

    `overwrite=False` refuses an existing file (FileExistsError); `progress` shows a tqdm bar on a terminal.
    """
    duration = script.duration_s if duration_s is None else float(duration_s)
    meta = {"description": description, "generator": "teleop_app.glove.samples", "duration_s": duration,
            "script": dataclasses.asdict(script), "synthetic_config": dataclasses.asdict(config)}
    return _write_source(path, SyntheticSource(script, config), duration, meta, created_unix_s, overwrite, progress)


def write_scene_recording(path: str | Path, start: dict, seed: int, description: str = "",
                          created_unix_s: float | None = None, *, overwrite: bool = True,
                          progress: bool = False) -> int:
    """Record the task operator working from `start` (`TaskStart.to_dict()`): start grasp -> target grasp and back,
    a whole number of times (>= SCENE_MIN_S); the header's `meta.task_start` is `start`. Returns the frame count."""
    scene = TaskStart.from_dict(start)  # ValueError on a bad start, before anything is written
    glove = task_demo_glove(scene.hand_q_target, scene.target_hand_q_target, seed=seed)
    period = glove.cycle_s
    duration = period * max(1, int(np.ceil(SCENE_MIN_S / period)))
    meta = {"description": description, "generator": "teleop_app.glove.samples", "duration_s": duration,
            "task_start": scene.to_dict(), "operator_seed": int(seed), "cycle_s": period,
            "synthetic_config": dataclasses.asdict(glove.config)}
    return _write_source(path, glove, duration, meta, created_unix_s, overwrite, progress)


def _write_source(path: str | Path, source: SyntheticSource, duration: float, meta: dict,
                  created_unix_s: float | None, overwrite: bool, progress: bool) -> int:
    config = source.config
    header = RecordingHeader(source=config.source, rate_hz=config.rate_hz, hand_model=source.hand_model.to_dict(),
                             topics=[keys.GLOVE_FRAME], meta=meta)
    if created_unix_s is not None:
        header.created_unix_s = created_unix_s
    n = 0
    if overwrite:
        Path(path).unlink(missing_ok=True)  # the writer itself never overwrites
    total = int(round(duration * config.rate_hz))
    # disable=None: the bar shows on a terminal only, so logs and CI output stay clean.
    with RecordingWriter(path, header) as writer, tqdm(total=total, unit="frame", disable=None if progress else True,
                                                       desc=Path(path).name) as bar:
        last_k = -1
        for recv_s, frame in source.frames(duration):
            writer.write(keys.GLOVE_FRAME, frame.to_message(), recv_s=recv_s)
            n += 1
            bar.update(frame.seq - last_k)  # dropped frames count as done too
            last_k = frame.seq
        bar.update(total - 1 - last_k)
    return n


def scene_start(task: str, seed: int, grasp_cache_dir: str = SHIPPED_GRASP_DIR,
                app_cache_dir: str = "runs/grasps") -> dict:
    """A start of `task` drawn as the robot node draws one (its grasp cache loaded, or generated once)."""
    scenes = TaskScenes(TaskScenesConfig(grasp_cache_dir=grasp_cache_dir, app_cache_dir=app_cache_dir))
    if not scenes.wait(task, 600.0):
        raise RuntimeError(f"no grasps for task {task}: {scenes.status(task)}")
    start = scenes.start(task, np.random.default_rng([seed, 15]))
    return start.to_dict()


def make_sample_recordings(out_dir: str | Path = DEFAULT_RECORDINGS_ROOT) -> dict[str, Path]:
    """Regenerate every sample recording into `out_dir`; the same code and numpy give the same frames."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for name, (description, script, config) in SAMPLES.items():
        path = out / f"{name}{SUFFIX}"
        # A fixed creation time keeps the files byte-stable across regenerations.
        n = write_synthetic_recording(path, script, config, description, created_unix_s=0.0)
        log.info("wrote %s: %d frames, %.1f s, %d bytes", path, n, script.duration_s, path.stat().st_size)
        paths[name] = path
    for name, (task, description, seed) in SCENE_SAMPLES.items():
        path = out / f"{name}{SUFFIX}"
        n = write_scene_recording(path, scene_start(task, seed), seed, description, created_unix_s=0.0)
        log.info("wrote %s: %d frames, task %s, %d bytes", path, n, task, path.stat().st_size)
        paths[name] = path
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("out_dir", nargs="?", default=str(DEFAULT_RECORDINGS_ROOT))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    make_sample_recordings(args.out_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
