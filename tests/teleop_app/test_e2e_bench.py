"""`dexgen bench e2e --json`: robot, retargeter and guidance as processes; both paths give positive latencies."""
import json

import pytest

from teleop_app import cli
from teleop_app.commands import bench

STAGES = {
    "raw": ("total", "glove_to_command", "glove_transit", "retarget", "retarget_wake", "retarget_work",
            "command_to_applied", "command_transit", "robot_wake", "robot_apply", "applied_to_step"),
    "assisted": ("total", "total_with_tick_wait", "from_tick", "glove_to_command", "command_transit", "tick_wait",
                 "command_to_action", "action_to_applied", "applied_to_step"),
}


@pytest.mark.parametrize("secure", ["off", "tls"])  # tls: what `dexgen run` uses (the settings from a console role)
def test_e2e_bench_json_has_both_paths(capfd, secure):
    rc = cli.main(["--log-level", "WARNING", "bench", "e2e", "--json", "--set", f"secure={secure}",
                   "--set", "seconds_raw=2", "--set", "seconds_assisted=3"])
    captured = capfd.readouterr()
    out, err = captured.out, captured.err
    result = json.loads(out)  # stdout is exactly one JSON object
    assert rc == (1 if result["missed"] else 0)  # a missed latency target is exit status 1
    assert result["raw"]["frames_applied"] > 30
    assert result["assisted"]["actions_applied"] >= 5
    for path, stages in STAGES.items():
        for stage in stages:
            s = result[path][stage]
            assert s["n"] > 0 and set(s) == {"n", "p50_ms", "p99_ms", "max_ms"}, (path, stage, s)
        total = result[path]["total"]
        assert 0 < total["p50_ms"] <= total["p99_ms"] <= total["max_ms"] < 1000, (path, total)
    a = result["assisted"]
    assert a["total"]["p50_ms"] < a["total_with_tick_wait"]["p50_ms"]  # the tick wait is taken out
    # Issue 26: each raw stage over the work it must do, in the same run, beside its target of 2.
    ratios = {"retarget_over_work", "glove_transit_over_zenoh", "command_transit_over_zenoh"}
    assert set(result["targets"]) == {"raw_p99_ms", "assisted_p99_ms"} | ratios and isinstance(result["ok"], bool)
    assert result["missed"] == [k for k, t in result["targets"].items() if not t["met"]]
    raw, zenoh = result["raw"], result["zenoh"]
    assert zenoh["rtt"]["n"] > 100 and zenoh["one_way_p50_us"] == round(zenoh["rtt"]["p50_us"] / 2, 1)
    assert result["ratios"]["retarget_over_work"] == round(raw["retarget"]["p50_ms"] / raw["retarget_work"]["p50_ms"], 2)
    assert result["ratios"]["command_transit_over_zenoh"] == round(
        raw["command_transit"]["p50_ms"] / (zenoh["one_way_p50_us"] / 1e3), 2)
    for name in ratios:
        assert result["targets"][name] == {"value": result["ratios"][name], "target": "<= 2.0",
                                           "met": result["ratios"][name] <= 2.0}
    # The retargeter's own work is inside its stage; the wake-up is what is left.
    assert 0 < raw["retarget_work"]["p50_ms"] <= raw["retarget"]["p50_ms"]
    assert "[e2e] targets:" in err and "retarget_over_work" in err  # the figures beside their targets, on stderr


def test_bench_all_takes_the_short_settings():
    from teleop_app.benchmarks import BENCHES
    from teleop_app.benchmarks.e2e import Config

    cfgs = bench.configs("all", ["bus.n_rtt=50"])
    assert list(cfgs) == list(BENCHES) and "e2e" in cfgs and "camera" not in cfgs
    assert cfgs["bus"].n_rtt == 50  # given on the command line: kept
    assert cfgs["e2e"].seconds_raw == Config.SHORT["seconds_raw"] < Config().seconds_raw


def test_from_a_camera_the_raw_target_is_the_camera_issues_50_ms():
    from teleop_app.benchmarks.e2e import raw_target_ms

    assert raw_target_ms("") == 5.0 and raw_target_ms("hand.mp4") == 50.0
