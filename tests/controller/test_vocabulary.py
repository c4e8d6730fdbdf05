"""One vocabulary: task names, modes, the batch keys and the default α each have one definition, and files written
under the console's old task names still load as the tasks they meant."""
import json

from controller import vocabulary
from controller.data import BATCH_KEYS, MODE_DEFAULT, MODE_PRECISION_ROTATION
from controller.model import DexGenConfig
from teleop_app.evaluation.noisy import NoisyEvalConfig
from teleop_app.evaluation.operator_episodes import TasksEvalConfig
from teleop_app.nodes.guidance import GuidanceNodeConfig
from teleop_app.tasks.catalog import TASKS
from teleop_app.trials import Study, StudyConfig, read_log, summarize
from teleop_app.trials.study import RENAMED_TASKS, current_task_name
from web import ConsoleSettings, PanelConfig


def test_one_default_alpha_and_one_mode_list():
    alpha = vocabulary.DEFAULT_GUIDANCE_STRENGTH
    assert ConsoleSettings().guidance_strength == alpha and GuidanceNodeConfig().guidance.guidance_strength == alpha
    assert TasksEvalConfig().guidance.guidance_strength == alpha and NoisyEvalConfig().guidance_strengths == (alpha,)
    # One settings object: the app, the operator tasks and the Anygrasp evaluations default to the same controller.
    assert GuidanceNodeConfig().guidance == TasksEvalConfig().guidance == NoisyEvalConfig().guidance
    assert DexGenConfig().modes is vocabulary.MODES and PanelConfig().modes is vocabulary.MODES
    assert vocabulary.MODES[MODE_DEFAULT] == "default" and vocabulary.MODES[MODE_PRECISION_ROTATION] == "precision_rotation"
    import controller.model.data as model_data

    assert model_data.BATCH_KEYS is BATCH_KEYS is vocabulary.BATCH_KEYS and not hasattr(model_data, "BATCH_FIELDS")


def test_old_task_names_map_onto_current_tasks():
    assert set(RENAMED_TASKS.values()) <= set(TASKS) and not set(RENAMED_TASKS) & set(TASKS)
    assert current_task_name("reorient_large_palm_up") == "reorient_large_up"
    assert current_task_name("functional_grasp_normal") == "func_grasp"
    assert current_task_name("regrasp_ball") == "regrasp_ball" and current_task_name("my_task") == "my_task"


def test_study_and_log_written_under_old_names_load_as_current_tasks(tmp_path):
    # A study.json and a trials.jsonl as the console wrote them before the task names were unified.
    study_dir = tmp_path / "old"
    study_dir.mkdir()
    cfg = StudyConfig(name="old", tasks=["reorient_large_up", "func_grasp"], participants=["P01"]).to_dict()
    cfg["tasks"] = ["reorient_large_palm_up", "functional_grasp_normal"]
    (study_dir / "study.json").write_text(json.dumps(cfg))
    trial = {"kind": "trial", "trial_id": "t0", "participant": "P01", "task": "reorient_large_palm_up",
             "label": "teleop", "condition": "teleop", "outcome": "success", "fell": False, "time_to_fall_s": None,
             "episode_length_s": 60.0, "notes": []}
    event = {"kind": "event", "trial_id": "t0", "event": "start", "participant": "P01", "condition": "teleop",
             "task": "reorient_large_palm_up"}
    (study_dir / "trials.jsonl").write_text(json.dumps(event) + "\n" + json.dumps(trial) + "\n")

    study = Study.load(study_dir)
    assert study.config.tasks == ["reorient_large_up", "func_grasp"]
    assert [s.task for s in study.order("P01")][:1] in (["reorient_large_up"], ["func_grasp"])
    log = read_log(study.log_path)
    assert log.trials[0]["task"] == "reorient_large_up" and log.events[0]["task"] == "reorient_large_up"
    summary = summarize(study)
    assert summary.cell("reorient_large_up", "teleop").n_success == 1 and summary.unknown == 0
