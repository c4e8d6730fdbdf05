"""`dexgen bench guidance`: both command targets and both Jacobians are timed, and the written-out Jacobian is
autograd's (the bench would say so if it were not)."""
from teleop_app.benchmarks import guidance


def test_the_guidance_bench_times_both_targets_and_checks_the_jacobian():
    out = guidance.run(guidance.Config(n=3, warmup=1))
    for name in ("tick_default", "tick_fk", "jacobian_written_out", "jacobian_autograd"):
        assert out[name]["p50_ms"] > 0 and out[name]["p99_ms"] >= out[name]["p50_ms"]
    assert out["jacobian_max_rel_diff"] < 1e-5
    assert out["default_over_fk"] > 1.0  # the inverse-dynamics target adds its solve to the FK offset's tick
    assert set(out["targets"]) == {"tick_default_p99_ms"} and out["ok"] == (not out["missed"])
