"""`dexgen bench e2e --json`: robot, retargeter and guidance as processes; both paths give positive latencies."""
import json

from teleop_app import cli
from teleop_app.commands import bench

STAGES = {
    "raw": ("total", "glove_to_command", "glove_transit", "retarget", "command_to_applied", "command_transit",
            "applied_to_step"),
    "assisted": ("total", "total_with_tick_wait", "from_tick", "glove_to_command", "command_transit", "tick_wait",
                 "command_to_action", "action_to_applied", "applied_to_step"),
}


def test_e2e_bench_json_has_both_paths(capfd):
    rc = cli.main(["--log-level", "WARNING", "bench", "e2e", "--json",
                   "--e2e-raw-seconds", "2", "--e2e-assisted-seconds", "3"])
    assert rc == 0
    out = capfd.readouterr().out
    result = json.loads(out)  # stdout is exactly one JSON object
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
    assert set(result["targets"]) == {"raw_p99_ms_max", "assisted_p99_ms_max"} and isinstance(result["ok"], bool)


def test_bench_all_takes_the_short_defaults():
    args = bench.resolve_defaults(type("A", (), {"what": "all", "seconds": None, "n_rtt": 50, "burst": None,
                                                 "n_ik": None, "datagen_seconds": None, "n_calls": None,
                                                 "e2e_raw_seconds": None, "e2e_assisted_seconds": None})())
    assert args.n_rtt == 50  # given on the command line: kept
    assert args.e2e_raw_seconds == bench.ALL_DEFAULTS["e2e_raw_seconds"] < bench.DEFAULTS["e2e_raw_seconds"]
    assert "e2e" in bench.BENCHES
