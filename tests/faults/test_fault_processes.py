"""Items 1, 2 and 14 of issue 16 the way a user meets them: node processes under the Launcher (as `dexgen run`
starts them), killed with SIGKILL; the glove stopping and resuming; a console process killed and relaunched.
The measurements are `dexgen bench faults`'s own (teleop_app/benchmarks/faults/), asserted here."""
import os
import signal
import subprocess

import pytest

from faults_helpers import faults_rig, wait_for
from teleop_app.benchmarks.faults import degenerate, docs_match, exposure, ordering, restarts, stale_input
from teleop_app.benchmarks.faults.rig import node_command
from teleop_app.bus import Bus, keys


@pytest.fixture(scope="module")
def rig():
    with faults_rig(with_arm=True) as r:
        yield r


def _check(results):
    for r in results:
        assert r["held"], f"{r['fault']}: {r['promise']} — measured {r}"


def test_glove_stop_holds_200ms_after_the_last_frame_and_resume_ramps(rig):
    # The suite shares 2 cores with the rig's node processes and other runs: 60 ms of slack for the hold state's
    # arrival here and 20 ms for the median of its own stamp after the frame's, where the bench (a quiet machine)
    # allows 20 and 10. (Issue 24 item 7, the hold a state period late and blind to the hops glove -> retargeter ->
    # robot, is told apart strictly by test_fault_limits.py's stamp test.)
    _check(stale_input.fault_glove_stops(rig, repeats=3, stop_s=1.0, slack_ms=60.0, stamp_slack_ms=20.0))


def test_robot_killed_and_respawned_holds_until_configured_and_the_retargeter_reanchors(rig):
    _check(restarts.fault_robot_restart(rig, observe_s=2.0))


def test_console_killed_and_relaunched_estop_is_honoured(rig, tmp_path):
    """A console process runs a while, is killed with SIGKILL and relaunched (here: in this process, so the test can
    press its E-STOP); the robot takes the relaunched console's E-STOP and the console shows the robot's report."""
    from teleop_app.nodes.console import ConsoleNode, ConsoleNodeConfig

    topo = rig.topo
    state_file = tmp_path / "console_settings.json"
    overrides = ["port=0", f"state_file={state_file}", "adopt_wait_s=0", "study=", "config_republish_hz=20"]
    cmd = node_command("console", topo.base_port, overrides, log_level="WARNING", rig=topo.rig)
    seqs = []
    sub = rig.bus.subscribe(keys.APP_CONFIG, lambda m: seqs.append(m["seq"]))
    proc = subprocess.Popen(cmd)
    try:
        # It publishes its settings (20 Hz here, so its seq is well above 0 when it dies).
        assert wait_for(lambda: seqs and seqs[-1] >= 20, 60.0), "the console process published no settings"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    cfg = ConsoleNodeConfig(port=0, state_file=str(state_file), adopt_wait_s=0.0, study="")
    node = ConsoleNode(cfg, Bus(topo.bus_for("console"), node="console"))
    try:
        assert node.config_pub.wait_matched(10.0)  # connected to the robot (a click before that is republished)
        node.app.panel.edit(estop=True)  # what the E-STOP button's click does
        assert wait_for(lambda: (s := rig.log.latest()) is not None and s["command_source"] == "estop", 2.0), \
            "the relaunched console's E-STOP was refused"
        # The console's banner follows the robot's own report (its state reader gets it a moment later).
        assert wait_for(lambda: node.tick() is not None and "robot reports" in node.app.panel.estop_banner.content, 2.0)
        node.app.panel.edit(estop=False)
        assert wait_for(lambda: rig.log.latest()["command_source"] != "estop", 2.0)
    finally:
        node.close()
        node.bus.close()
        sub.close()


# The bench's own replays of items 5, 12 and 15 on the same rig (a few seconds each), so the bench cannot rot.
def test_bench_zero_wrist_quaternion_is_refused_by_the_retargeter_process(rig):
    _check([degenerate.fault_zero_wrist_quaternion(rig, seconds=0.5)])


def test_bench_stranger_glove_frames_never_drive_the_hand(rig):
    _check([exposure.fault_stranger_glove(rig, seconds=1.0)])


def test_bench_docs_match_the_running_rig(rig):
    _check([docs_match.fault_docs_match_the_rig(rig)])


def test_bench_stale_release_from_the_same_console_is_refused_after_a_delay(rig):
    _check([ordering.fault_stale_release_after_delay(rig, wait_s=1.2, hold_s=0.5)])


def test_headless_robot_killed_during_an_estop_sent_once_comes_back_in_estop():
    """Issue 24 item 2: `dexgen run --headless` (the robot with require_config=false, no console republishing); the
    E-STOP is sent once, the robot is killed with SIGKILL and the Launcher respawns it: it holds from its first
    state, and the client that engaged it releases it."""
    with faults_rig(with_arm=True, headless=True) as headless:
        _check([restarts.fault_headless_robot_restart(headless, observe_s=1.5)])
