"""`dexgen bench faults`'s replays of items 8-11 and 13 (issue 16), run here so the bench cannot silently rot:
each must measure its promise as held on today's code. The rig-based items run in test_fault_processes.py."""
import pytest

from teleop_app.benchmarks import faults as faults_bench
from teleop_app.benchmarks.faults import degenerate, exposure, recorder


def _check(results):
    for r in results:
        assert r["held"], f"{r['fault']}: {r['promise']} — measured {r}"
        assert set(r) >= {"item", "fault", "promise", "held", "reaction_ms"}


def test_bench_picker_lists_only_what_replay_opens(tmp_path):
    _check([exposure.fault_picker_symlinks(str(tmp_path))])


def test_bench_killed_recorder_restarts_appends_and_a_cut_file_reads_unclosed(tmp_path):
    # Issue 24 item 5: it continues a 100 000-record recording and writes again within a second (its standby takes
    # over: 215-245 ms at load 13 on 2 cores). Before, the restart read the file through (3.6 s for this one, 27 s for
    # a study's) in a fresh process (1.4-1.6 s to start at that load).
    results = recorder.fault_recorder_killed(str(tmp_path), prefill_records=100_000)
    assert [r["item"] for r in results] == [8, 10, 9]
    _check(results)


def test_bench_recorder_disk_full_is_reported_and_nothing_is_lost(tmp_path):
    _check([recorder.fault_recorder_disk_full(str(tmp_path))])


def test_bench_launcher_gives_up_on_a_node_that_always_crashes(tmp_path):
    _check([recorder.fault_launcher_gives_up(str(tmp_path))])


@pytest.mark.heavy
def test_bench_guidance_refuses_oversized_traces_and_out_of_range_settings():
    _check(degenerate.fault_guidance_inputs())


@pytest.mark.heavy
def test_bench_console_process_refuses_foreign_origins_and_tokenless_dials(tmp_path):
    _check(exposure.fault_console_exposure(str(tmp_path)))


def test_a_missed_promise_is_named_with_its_item_and_measure():
    results = [{"item": 14, "fault": "glove_stops_stale_hold", "promise": "hold within 200 ms", "held": False,
                "reaction_ms": 225.0, "reactions_ms": [225.0]},
               {"item": 1, "fault": "estop_out_of_order", "promise": "honoured", "held": True, "reaction_ms": 5.0}]
    missed = faults_bench.missed_items(results)
    assert len(missed) == 1 and missed[0].startswith("#14 glove_stops_stale_hold: hold within 200 ms")
    assert "225.0" in missed[0]
    text = faults_bench.format_text({"startup_s": 1.0, "held": 1, "measured": 2, "faults": results,
                                     "missed_items": missed})
    assert "MISSED 1:" in text and "#14 glove_stops_stale_hold" in text.split("MISSED 1:")[1]
