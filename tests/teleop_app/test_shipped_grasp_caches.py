"""Issue 25 item 6 / issue 23: the grasp caches behind the app's tasks and the evaluations ship with the code, so the
first trial on any object starts at once (it used to be refused while a cache was generated) and a fresh clone
starts every evaluation from the same grasps."""
import json
from pathlib import Path

import numpy as np
import pytest

from controller.grasps import SHIPPED_GRASP_DIR, GraspCache
from controller.world import OBJECTS
from teleop_app.tasks.catalog import TASKS
from teleop_app.tasks.scenes import TaskScenes, TaskScenesConfig


@pytest.mark.parametrize("name", sorted(OBJECTS))
def test_every_object_has_a_committed_hold_filtered_cache(name):
    path = Path(SHIPPED_GRASP_DIR) / f"{name}.npz"
    cache = GraspCache.load(path)
    assert cache.object_name == name and len(cache) >= 500
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["object_name"] == name


def test_every_app_task_starts_at_once_without_generating_grasps(tmp_path, monkeypatch):
    import controller.grasps as grasps

    def no_generation(*args, **kwargs):
        raise AssertionError("a task's grasps were generated: its cache should have shipped")

    monkeypatch.setattr(grasps, "generate_grasps", no_generation)
    scenes = TaskScenes(TaskScenesConfig(app_cache_dir=str(tmp_path / "app")))
    for task in TASKS:
        scenes.request(task)
    for task in TASKS:
        assert scenes.wait(task, 10.0), f"{task}: {scenes.status(task)}"
        assert scenes.start(task, np.random.default_rng(0)) is not None
    assert not list((tmp_path / "app").glob("*.npz"))
