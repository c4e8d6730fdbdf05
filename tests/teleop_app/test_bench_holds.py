"""`dexgen bench holds`' counting (the whole bench starts the app and Chromium: docs/benchmarks.md): holds per minute
per reason from robot/state's counters, and a phase spent holding is not a phase without holds."""
import itertools

from teleop_app.benchmarks import holds


class States:
    """robot/state as a LatestValue reader would give it: holds counted up, then a continuous hold."""

    def __init__(self, script):
        self.script = script

    def get(self, _max_age_s=None):
        return next(self.script)


def state(t, holds_input_old, holds_missing, source="teleop"):
    causes = {"teleop_input_old": {"holds": holds_input_old, "late": "input"},
              "teleop_missing": {"holds": holds_missing, "late": "input or retargeter"}}
    return {"sim_time_s": t, "stale_holds": holds_input_old + holds_missing, "command_source": source,
            "safety": {"stale_causes": {k: v for k, v in causes.items() if v["holds"]}}}


class Procs:
    def snapshot(self):
        return {"robot": 0.0}


def test_holds_per_minute_by_reason_and_the_late_node(monkeypatch):
    clock = itertools.count(0.0, 0.05)  # each call of time.monotonic 50 ms later
    monkeypatch.setattr(holds.time, "monotonic", lambda: next(clock))
    monkeypatch.setattr(holds.time, "sleep", lambda s: None)
    first = state(0.0, 2, 1)
    samples = itertools.chain([first], itertools.repeat(state(1.0, 2, 1)))
    out = holds.measure(States(itertools.chain(samples)), Procs(), seconds=3.0)
    assert out["holds"] == 0 and out["followed_fraction"] == 1.0
    later = itertools.chain([first], itertools.repeat(state(30.0, 5, 2)))
    out = holds.measure(States(later), Procs(), seconds=3.0)
    minutes = out["holds"] / out["holds_per_min"]
    assert out["holds"] == 4 and out["per_min_by_reason"]["teleop_input_old"] == round(3 / minutes, 2)
    assert out["late_node_by_reason"] == {"teleop_input_old": "input", "teleop_missing": "input or retargeter"}


def test_a_phase_spent_holding_misses_the_followed_target(monkeypatch):
    clock = itertools.count(0.0, 0.05)
    monkeypatch.setattr(holds.time, "monotonic", lambda: next(clock))
    monkeypatch.setattr(holds.time, "sleep", lambda s: None)
    held = itertools.repeat(state(0.0, 1, 0, source="hold"))
    out = holds.measure(States(held), Procs(), seconds=3.0)
    assert out["holds"] == 0 and out["followed_fraction"] == 0.0  # no new hold onset, yet nothing followed
    assert not holds.at_least(out["followed_fraction"], holds.FOLLOWED_TARGET)["met"]


def test_the_app_settings_are_passed_to_dexgen_run_and_checked_before_anything_starts(monkeypatch):
    import pytest

    from teleop_app.benchmarks import UsageError
    from teleop_app.commands.run import build_nodes

    fk = ("guidance.command_motion=fk", "guidance.command_filter=0", "guidance.command_squeeze=0")
    nodes = {n.name: n.overrides for n in build_nodes(holds.app_args(8080, 27000, "bench-holds", fk))}
    assert set(fk) <= set(nodes["guidance"])
    monkeypatch.setattr(holds, "CHROMIUM", __file__)  # a file that exists: the check under test comes next
    started = []
    monkeypatch.setattr(holds, "Launcher", lambda *a, **k: started.append(1))
    with pytest.raises(UsageError, match="app_set"):
        holds.run(holds.Config(app_set=("speed=0",)))
    assert not started


def test_the_action_age_budget_adds_up_to_the_age_the_robot_judges(monkeypatch):
    """Each action: its frame's age at the tick, the tick's work, the transit, the gap to the next action; the age
    just before the next one replaces it is their sum, and the share past 200 ms counts those the robot held for."""
    ages = holds.ActionAges()
    ms = 1_000_000
    arrivals = iter([1000 * ms, 1100 * ms, 1260 * ms])  # the 2nd action 100 ms after the 1st, the 3rd 160 ms after
    monkeypatch.setattr(holds.time, "monotonic_ns", lambda: next(arrivals))
    for tick_ms, work_ms in ((900, 60), (1000, 90), (1180, 70)):
        age_s = (10 + work_ms) / 1e3  # the command was 10 ms old when the tick took it
        ages.on_action({"glove_age_s": age_s, "trace": {"command_rx_ns": (tick_ms - 5) * ms, "tick_ns": tick_ms * ms,
                                                         "action_ns": (tick_ms + work_ms) * ms}})
    out = ages.budget(0)
    assert out["actions"] == 3
    assert out["work_ms"]["max"] == 90.0 and out["input_age_at_tick_ms"]["p50"] == 10.0
    assert out["transit_ms"]["max"] == 40.0  # 1000 ms arrival of an action sent at 960 ms
    # ages just before the next action: 70 + 40 + 100 = 210 (past 200), 100 + 10 + 160 = 270 (past 200)
    assert out["age_at_next_ms"]["max"] == 270.0 and out["share_past_200ms"] == 1.0
    assert ages.budget(2)["actions"] == 1 and ages.budget(2)["share_past_200ms"] is None
