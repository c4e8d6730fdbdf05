"""The paper-style table from a hand-made log, the CSV export and the `dexgen trials` command."""
import argparse
import csv
import json

import pytest

from teleop_app.commands import trials as trials_cmd
from teleop_app.trials import Study, StudyConfig, export_csv, format_table, summarize

KEY = {"A": "teleop+dexgen", "B": "teleop"}


def _trial(i, task, label, outcome, ttf=None, ep=60.0, condition=None):
    return {"kind": "trial", "trial_id": f"t{i}", "participant": "P1", "task": task, "label": label,
            "condition": condition or KEY[label], "outcome": outcome, "fell": ttf is not None,
            "time_to_fall_s": ttf, "episode_length_s": ep, "notes": [f"n{i}"] if i == 0 else [],
            "settings": {"app_config": {"assist": KEY[label] == "teleop+dexgen", "guidance_strength": 2.0}},
            "software": {"version": "0.1.0", "commit": "abc"}}


@pytest.fixture
def study(tmp_path):
    cfg = StudyConfig(name="hand", tasks=["reorient", "screwdriver"], participants=["P1"], blinded=True,
                      blind_key=dict(KEY), episode_length_s=60.0)
    study = Study.create(tmp_path / "hand", cfg)
    rows = [
        # reorient, teleop (B): every trial drops the object early.
        _trial(0, "reorient", "B", "failure", ttf=6.0), _trial(1, "reorient", "B", "failure", ttf=12.0),
        _trial(2, "reorient", "B", "failure", ttf=30.0),
        # reorient, teleop + DexGen (A): two successes without a fall (TTF 1.0), one drop at 45 s.
        _trial(3, "reorient", "A", "success"), _trial(4, "reorient", "A", "success"),
        _trial(5, "reorient", "A", "failure", ttf=45.0),
        # screwdriver, A: a success, then the object fell after the success was marked: counts its fall time.
        _trial(6, "screwdriver", "A", "success", ttf=90.0), _trial(7, "screwdriver", "A", "aborted"),
        # A trial outside the study's tasks: reported, not counted.
        _trial(8, "juggle", "A", "success"),
    ]
    lines = [json.dumps(r) for r in rows]
    lines.insert(3, json.dumps({"kind": "event", "trial_id": "t9", "event": "start", "participant": "P1"}))
    study.log_path.write_text("\n".join(lines) + "\n" + '{"kind": "trial", "tri')
    return study


def test_summary_numbers_on_a_hand_made_log(study):
    s = summarize(study)
    b = s.cell("reorient", "teleop")
    assert (b.n, b.n_success, b.n_fall, b.success_rate) == (3, 0, 3, 0.0)
    assert b.ttf_norm_mean == pytest.approx((6 + 12 + 30) / 3 / 60)
    a = s.cell("reorient", "teleop+dexgen")
    assert (a.n, a.n_success, a.success_rate) == (3, 2, pytest.approx(2 / 3))
    assert a.ttf_norm_mean == pytest.approx((1 + 1 + 45 / 60) / 3) and a.label == "A"
    sd = s.cell("screwdriver", "teleop+dexgen")
    assert (sd.n, sd.n_aborted, sd.success_rate, sd.ttf_norm_mean) == (1, 1, 1.0, 1.0)  # 90 s clamps to L
    assert s.cell("screwdriver", "teleop").n == 0 and s.cell("screwdriver", "teleop").success_rate is None
    assert s.unknown == 1 and s.incomplete_trials == ["t9"] and len(s.log_issues) == 1
    table = format_table(s)
    lines = table.splitlines()
    assert "teleop: SR" in lines[0] and "teleop+dexgen: SR" in lines[0]  # unblinded through the key
    assert lines[1].split() == ["reorient", "0.00", "0.27", "3", "0.67", "0.92", "3"]
    assert lines[2].split() == ["screwdriver", "-", "-", "0", "1.00", "1.00", "1"]
    assert "1 aborted" in table and "never finished" in table and "damaged log lines" in table


def test_export_csv_has_a_row_per_finished_trial(study, tmp_path):
    assert export_csv(study.dir, tmp_path / "out" / "t.csv") == 9
    rows = list(csv.DictReader(open(tmp_path / "out" / "t.csv")))
    assert [r["trial_id"] for r in rows] == [f"t{i}" for i in range(9)]
    assert rows[0]["condition"] == "teleop" and rows[0]["label"] == "B" and rows[0]["notes"] == "n0"
    assert rows[3]["assist"] == "True" and rows[3]["time_to_fall_s"] == "" and rows[0]["commit"] == "abc"


def _run(*argv):
    parser = argparse.ArgumentParser()
    trials_cmd.add_arguments(parser)
    return trials_cmd.main(parser.parse_args(list(argv)))


def test_cli_new_order_summary_export(tmp_path, capsys):
    d = str(tmp_path / "pilot")
    assert _run("new", d, "--tasks", "reorient", "regrasp", "--participants", "P1", "P2", "--blind",
                "--episode-length", "30") == 0
    assert _run("new", d, "--tasks", "x") == 2  # an existing study is never replaced by accident
    capsys.readouterr()
    assert _run("order", d, "P2", "--json") == 0
    order = json.loads(capsys.readouterr().out)["order"]
    assert len(order) == 4 and all(o["label"] in ("A", "B") and "condition" not in o for o in order)
    assert _run("order", d, "P3") == 2
    assert _run("add-participant", d, "P3") == 0 and _run("order", d, "P3") == 0
    capsys.readouterr()
    assert _run("summary", d, "--json") == 0
    out = json.loads(capsys.readouterr().out)
    assert out["study"] == "pilot" and len(out["cells"]) == 4 and out["n_trials"] == 0
    assert _run("summary", d) == 0 and "reorient" in capsys.readouterr().out
    assert _run("export", d, str(tmp_path / "t.csv")) == 0 and (tmp_path / "t.csv").read_text().startswith("trial_id,")
    assert _run("summary", str(tmp_path / "nope")) == 2


def test_per_participant_export_writes_their_rows_and_their_summary(tmp_path):
    """Issue 15: a per-participant export (CSV + the summary table)."""
    cfg = StudyConfig(name="two", tasks=["reorient"], participants=["P1", "P2"], blinded=True, blind_key=dict(KEY),
                      episode_length_s=60.0)
    study = Study.create(tmp_path / "two", cfg)
    rows = [_trial(0, "reorient", "B", "failure", ttf=30.0), _trial(1, "reorient", "A", "success"),
            dict(_trial(2, "reorient", "A", "failure", ttf=15.0), participant="P2", trial_id="t2-P2")]
    study.log_path.write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    d = str(study.dir)
    assert _run("export", d, str(tmp_path / "p2.csv"), "--participant", "P2") == 0
    got = list(csv.DictReader(open(tmp_path / "p2.csv")))
    assert [r["trial_id"] for r in got] == ["t2-P2"]
    table = (tmp_path / "p2.summary.txt").read_text()
    assert "participant P2" in table and table.splitlines()[1].split()[:4] == ["reorient", "-", "-", "0"]
    assert "0.25" in table.splitlines()[1]  # P2's one trial: TTF 15/60
    s = summarize(study, participant="P1")
    assert s.n_trials == 2 and s.cell("reorient", "teleop").ttf_norm_mean == 0.5
    assert _run("summary", d, "--participant", "P9") == 2
