"""Process-local worker state is one helper (issue 27): built once per key, rebuilt for another, named when unset."""
import pytest

from controller.process_local import ProcessLocal


def test_built_once_per_key_and_again_for_another():
    built = []
    state = ProcessLocal("the test worker")

    def build():
        built.append(1)
        return len(built)

    assert state.get("cfg-a", build) == 1 and state.get("cfg-a", build) == 1  # a Ray worker's second unit
    assert state.get("cfg-b", build) == 2  # the same process reused for a run with another config
    assert len(built) == 2


def test_reading_before_set_up_names_it():
    state = ProcessLocal("the eval noisy worker")
    with pytest.raises(RuntimeError, match="the eval noisy worker: not set up"):
        _ = state.value
    state.set({"policy": 1})
    assert state.is_set and state.value == {"policy": 1}
    state.clear()
    assert not state.is_set


def test_a_ray_worker_runs_its_setup_once_per_setup():
    from teleop_app.evaluation import pool

    calls = []
    for item in (1, 2, 3):
        pool.ray_job(calls.append, ("setup",), lambda x: x, item)  # the Ray task body
    assert calls == ["setup"]
