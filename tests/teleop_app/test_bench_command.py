"""`dexgen bench NAME`: one exit-code rule for every bench (0 targets met, 1 one missed and named, 2 usage error),
the same `targets` shape everywhere, and every bench in teleop_app/benchmarks/ with a Config and run(cfg)."""
import dataclasses
import json
import subprocess
import sys

import pytest

from teleop_app.benchmarks import ALONE, BENCHES, module
from teleop_app.commands import bench


def run_cli(argv, parse=True):
    """`dexgen ARGV` as its own process: (exit status, the JSON it printed or its stderr)."""
    out = subprocess.run([sys.executable, "-m", "teleop_app.cli", "--log-level", "WARNING", *argv],
                         capture_output=True, text=True, timeout=120)
    return out.returncode, (json.loads(out.stdout) if parse else out.stderr)


@pytest.mark.parametrize("name", list(BENCHES) + list(ALONE))
def test_every_bench_has_a_config_dataclass_and_run(name):
    mod = module(name)
    assert dataclasses.is_dataclass(mod.Config) and callable(mod.run)
    fields = {f.name for f in dataclasses.fields(mod.Config)}
    assert set(mod.Config.SHORT) <= fields  # the `all` settings name real fields


def test_a_met_target_exits_0_and_a_missed_one_exits_1_naming_it():
    # A 1 Hz tick: every call fits, however loaded the machine (at 100 Hz a busy core can miss the 10 ms).
    rc, out = run_cli(["bench", "wrist_ik", "--json", "--set", "n=50", "--set", "rate_hz=1"])
    assert rc == 0 and out["missed"] == [] and out["ok"] is True
    assert set(out["targets"]["p99_ms"]) == {"value", "target", "met"}
    # A tick of 1 ns: no IK call fits, the target is missed and named.
    rc, out = run_cli(["bench", "wrist_ik", "--json", "--set", "n=50", "--set", "rate_hz=1e9"])
    assert rc == 1 and out["missed"] == ["p99_ms"] and out["targets"]["p99_ms"]["met"] is False


def test_usage_errors_exit_2():
    assert run_cli(["bench", "wrist_ik", "--set", "no_such_key=1"], parse=False)[0] == 2
    assert run_cli(["bench", "camera", "--json", "--set", "video="], parse=False)[0] == 2  # needs a video
    # A config's own checks hold for `--set` values too (they ran before the overrides only, once).
    for what in ("bus", "e2e"):
        assert run_cli(["bench", what, "--json", "--set", "secure=nope"], parse=False)[0] == 2
    assert run_cli(["bench", "all", "--set", "n_rtt=5"], parse=False)[0] == 2  # `all` needs NAME.KEY
    assert run_cli(["bench", "no_such_bench"], parse=False)[0] == 2  # argparse


def test_exit_status_of_all_is_1_when_any_bench_missed_a_target():
    assert bench.exit_status({"a": {"missed": []}, "b": {"missed": []}}) == 0
    assert bench.exit_status({"a": {"missed": []}, "b": {"missed": ["fps"]}}) == 1


def test_a_promise_target_prints_without_breaking_the_exit_status():
    """The faults bench's targets are promises (`target: True`): printing them beside numbers crashed after the
    JSON was out, and the command exited 1 with every promise held."""
    from teleop_app.benchmarks import format_targets

    text = format_targets({"targets": {"estop_out_of_order": {"value": True, "target": True, "met": True},
                                       "rtt_p99_us": {"value": 512.0, "target": "<= 1000.0", "met": True}}})
    assert "estop_out_of_order" in text and "target True" in text and "MISSED" not in text
