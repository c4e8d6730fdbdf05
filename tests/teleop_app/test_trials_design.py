"""Counterbalanced orders and the study file: Latin squares, carry-over balance, blinding key round trip."""
import json

import pytest

from teleop_app.trials import (
    Study,
    StudyConfig,
    StudyError,
    carryover_counts,
    is_carryover_balanced,
    is_latin,
    resolve_study_dir,
    williams_design,
)


@pytest.mark.parametrize("n", range(1, 9))
def test_williams_design_is_latin_and_carryover_balanced(n):
    rows = williams_design(n)
    assert len(rows) == (n if n % 2 == 0 or n == 1 else 2 * n)
    # Each n×n square: every symbol once per row and once per column.
    for square in (rows[:n], rows[n:2 * n] or rows[:n]):
        assert is_latin(square)
    assert is_carryover_balanced(rows)
    if n % 2 == 0:  # even n: one square suffices, each ordered pair follows exactly once
        counts = carryover_counts(rows)
        assert all(counts[(a, b)] == 1 for a in range(n) for b in range(n) if a != b)


def test_an_odd_square_alone_is_not_balanced():
    # Why odd n needs the mirrored second square: a single 3×3 Latin square cannot balance carry-over.
    assert not is_carryover_balanced(williams_design(3)[:3])


def test_orders_cover_every_cell_and_rows_rotate(tmp_path):
    cfg = StudyConfig(name="s", tasks=["a", "b", "c", "d"], participants=[f"P{i}" for i in range(4)], design="cells")
    study = Study.create(tmp_path / "s", cfg)
    cells = {(t, c) for t in cfg.tasks for c in cfg.conditions}
    orders = [study.order(p) for p in cfg.participants]
    for order in orders:
        assert {(s.task, s.condition) for s in order} == cells and len(order) == len(cells)
        assert [s.index for s in order] == list(range(len(cells)))
    # Column 0: different first cells for different participants (a Latin square's columns).
    assert len({order[0].task + order[0].condition for order in orders}) == 4


def test_blocked_design_balances_the_condition_order(tmp_path):
    cfg = StudyConfig(name="s", tasks=["a", "b", "c"], participants=["P1", "P2", "P3", "P4"], repetitions=2)
    study = Study.create(tmp_path / "s", cfg)
    firsts = []
    for p in cfg.participants:
        order = study.order(p)
        assert len(order) == 3 * 2 * 2
        conds = [s.condition for s in order]
        # Blocked: all of one condition, then all of the other (one familiarization per condition).
        assert conds == [conds[0]] * 6 + [conds[-1]] * 6 and conds[0] != conds[-1]
        assert [s.repetition for s in order[:2]] == [0, 1] and order[0].task == order[1].task
        firsts.append(conds[0])
    assert firsts.count("teleop") == firsts.count("teleop+dexgen") == 2


def test_blinding_key_round_trip(tmp_path):
    cfg = StudyConfig(name="blind", tasks=["reorient"], participants=["P1", "P2"], blinded=True)
    assert sorted(cfg.blind_key) == ["A", "B"] and sorted(cfg.blind_key.values()) == ["teleop", "teleop+dexgen"]
    Study.create(tmp_path / "blind", cfg)
    study = Study.load(tmp_path / "blind")
    assert study.config.blind_key == cfg.blind_key
    for label, cond in cfg.blind_key.items():
        assert study.condition_of(label) == cond and study.label_of(cond) == label
        assert study.condition_of(cond) == cond
    assert study.labels == ["A", "B"]
    assert all(s.label in ("A", "B") for s in study.order("P1"))
    assert json.loads((tmp_path / "blind" / "study.json").read_text())["blind_key"] == cfg.blind_key
    with pytest.raises(StudyError, match="unknown condition 'C'"):
        study.condition_of("C")
    with pytest.raises(FileExistsError):
        Study.create(tmp_path / "blind", cfg)


def test_study_file_checks(tmp_path):
    with pytest.raises(StudyError, match="duplicate"):
        StudyConfig(name="s", tasks=["a", "a"])
    with pytest.raises(StudyError, match="letters, digits"):
        StudyConfig(name="s", tasks=["a"], participants=["../x"])
    with pytest.raises(StudyError, match="blind_key"):
        StudyConfig(name="s", tasks=["a"], blinded=True, blind_key={"A": "teleop", "B": "nope"})
    study = Study.create(tmp_path / "s", StudyConfig(name="s", tasks=["a"]))
    with pytest.raises(StudyError, match="unknown participant"):
        study.order("P9")
    assert study.add_participant("P9") == 0 and Study.load(tmp_path / "s").config.participants == ["P9"]
    (tmp_path / "s" / "study.json").write_text('{"format": "dexgen.study", "v": 1, "name": "s", "tasks": ["a"], "x": 1}')
    with pytest.raises(StudyError, match="unknown study keys"):
        Study.load(tmp_path / "s")
    assert resolve_study_dir("pilot", root=tmp_path) == (tmp_path / "pilot").resolve()
    assert resolve_study_dir(str(tmp_path / "s")) == (tmp_path / "s").resolve()
