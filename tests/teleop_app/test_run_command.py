"""`dexgen run`'s command line: the nodes it names, the tasks and objects it lists, a --record path checked before
anything starts (issue 15)."""
import argparse
import logging

import pytest

from controller.world import OBJECTS
from teleop_app import cli
from teleop_app.commands import run as run_cmd
from teleop_app.tasks.catalog import TASKS


def parse(*argv):
    p = argparse.ArgumentParser()
    run_cmd.add_arguments(p)
    return p.parse_args(list(argv))


def test_help_names_every_node_run_starts_and_lists_tasks_and_objects(capsys):
    names = {n.name for n in run_cmd.build_nodes(parse("--record", "x.dgrec"))}
    assert names == {"robot", "input", "retargeter", "guidance", "recorder", "console"}
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    top = capsys.readouterr().out
    assert all(n in top for n in names), top
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert all(n in text for n in names)
    assert set(run_cmd.TASK_NAMES) == {"free", *TASKS} and all(t in text for t in TASKS)
    assert set(run_cmd.OBJECT_NAMES) == set(OBJECTS) and all(o in text for o in OBJECTS)
    with pytest.raises(SystemExit):
        parse("--object", "no_such_thing")


def test_the_default_run_starts_in_a_task_with_the_task_operator():
    nodes = {n.name: n.overrides for n in run_cmd.build_nodes(parse())}
    assert f"task={run_cmd.DEFAULT_TASK}" in nodes["robot"] and run_cmd.DEFAULT_TASK in TASKS
    assert "script=task" in nodes["input"]
    assert f"settings.task={run_cmd.DEFAULT_TASK}" in nodes["console"] and "settings.gesture=task" in nodes["console"]


def test_a_replay_run_starts_the_console_on_that_replay():
    """The console's first app_config names the replay `dexgen run` started (else the input node would switch to the
    console's default source as soon as the console is up)."""
    from teleop_app.nodes.console import ConsoleNodeConfig
    from teleop_app.overrides import apply_overrides

    nodes = {n.name: n.overrides for n in run_cmd.build_nodes(parse("--input", "replay", "pinch_regrasp.dgrec",
                                                                      "--speed", "2"))}
    sent = apply_overrides(ConsoleNodeConfig(), nodes["console"]).settings.app_config_fields()
    assert sent["input_source"] == "replay"
    assert (sent["extra"]["recording"], sent["extra"]["replay_speed"], sent["extra"]["replay_loop"]) == (
        "pinch_regrasp.dgrec", 2.0, True)


@pytest.mark.parametrize("path, why", [("/tmp/elsewhere.dgrec", "inside"), ("../up.dgrec", "inside")])
def test_a_bad_record_path_exits_nonzero_with_one_line_before_anything_starts(path, why, caplog, monkeypatch):
    started = []
    monkeypatch.setattr("teleop_app.launcher.Launcher.run", lambda *a, **k: started.append(1))
    with caplog.at_level(logging.INFO):
        rc = run_cmd.main(parse("--record", path, "--headless"))
    assert rc != 0 and not started
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and why in errors[0].getMessage() and "nothing started" in errors[0].getMessage()
    assert not any("http://" in r.getMessage() for r in caplog.records)  # no console URL for a console not started


def test_an_existing_recording_is_refused(tmp_path, monkeypatch, caplog):
    monkeypatch.setattr("teleop_app.recording.paths.DEFAULT_RECORDINGS_ROOT", tmp_path)
    (tmp_path / "taken.dgrec").write_bytes(b"x")
    assert "already exists" in run_cmd.record_path_problem("taken.dgrec")
    assert run_cmd.record_path_problem("new/session.dgrec") == ""


def test_set_guidance_reaches_the_guidance_node_and_the_console_and_bad_settings_start_nothing(caplog):
    """`dexgen run --set guidance.KEY=V` configures the guidance node as `dexgen node guidance --set` does, and
    the console's first app_config carries the live ones (else it would put its defaults back in force)."""
    from teleop_app.nodes.console import ConsoleNodeConfig
    from teleop_app.nodes.guidance import GuidanceNodeConfig
    from teleop_app.overrides import apply_overrides

    sets = ["--set", "guidance.command_filter=0.5", "--set", "guidance.command_motion=fk", "--set",
            "guidance.command_squeeze=0", "--set", "guidance.ddim_steps=6"]
    nodes = {n.name: n.overrides for n in run_cmd.build_nodes(parse(*sets))}
    g = apply_overrides(GuidanceNodeConfig(), nodes["guidance"]).guidance
    assert (g.command_filter, g.command_motion, g.command_squeeze, g.ddim_steps) == (0.5, "fk", 0.0, 6)
    c = apply_overrides(ConsoleNodeConfig(), nodes["console"]).settings
    assert (c.command_filter, c.command_motion, c.ddim_steps) == (0.5, "fk", 6)
    assert run_cmd.guidance_overrides_problem(parse(*sets).set, "") == ""
    for bad, why in ((["guidance.command_filter=1.5"], "command_filter"), (["speed=0"], "guidance.KEY=VALUE only"),
                     (["guidance.checkpoint=/nonexistent"], "no checkpoint.json")):
        assert why in run_cmd.guidance_overrides_problem(bad, "")
    with caplog.at_level(logging.ERROR):
        assert cli.main(["run", "--set", "guidance.command_filter=1.5"]) == 2
    assert "command_filter" in caplog.text and "nothing started" in caplog.text
