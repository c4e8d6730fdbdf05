"""The launcher supervising real node processes (issue 16, items 8 and 10): a killed node is restarted, one that
keeps crashing is given up, and a killed recorder is restarted onto its own file and continues it."""
from __future__ import annotations

import os
import signal
import threading
import time

from helpers import wait_for
from node_process import Heartbeats
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.bus.examples import example
from teleop_app.launcher import LaunchConfig, Launcher, NodeSpec
from teleop_app.recording import read_recording
from teleop_app.topology import NODE_TABLE, TopologyConfig


def _start(launcher: Launcher) -> threading.Thread:
    t = threading.Thread(target=launcher.run, daemon=True)
    t.start()
    return t


def _pid(launcher: Launcher, name: str) -> int | None:
    p = launcher.procs.get(name)
    return None if p is None or p.poll() is not None else p.pid


def test_a_node_that_keeps_crashing_is_given_up_after_max_restarts(tmp_path):
    # A recorder asked for a topic without a schema exits with an error at start, every time.
    spec = NodeSpec("recorder", ["topics=[\"no/such/topic\"]", f"root={tmp_path}", "out=x.dgrec"])
    launcher = Launcher(LaunchConfig(nodes=[spec], topology=TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE))),
                                     max_restarts=2, restart_window_s=120.0))
    t = _start(launcher)
    t.join(90.0)
    assert not t.is_alive(), "the launcher kept restarting a node that always crashes"
    assert launcher.given_up == ["recorder"]
    assert len(launcher.restarts["recorder"]) == 2  # started once, restarted twice, then given up
    assert not (tmp_path / "x.dgrec").exists()  # the refused topic left no empty recording


def test_killed_recorder_is_restarted_onto_its_file_and_continues_it(tmp_path):
    """`dexgen run --record`'s recorder spec: kill -9 it mid-session; the restart appends, nothing is lost
    before the kill, and the file ends closed when the session ends."""
    from teleop_app.commands.run import build_nodes

    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    args = type("Args", (), dict(no_arm=True, input="scripted", input_file="", script="demo", speed=1.0,
                                 object="cube_large", record="session.dgrec", headless=True, no_guidance=True,
                                 port=0, on_disconnect="continue"))()
    spec = next(n for n in build_nodes(args) if n.name == "recorder")
    assert any(o == "append=true" for o in spec.restart_overrides)
    spec.overrides.append(f"root={tmp_path}")
    launcher = Launcher(LaunchConfig(nodes=[spec], topology=topo, max_restarts=3))
    bus = Bus(topo.bus_joining(), node="faults")
    t = _start(launcher)
    try:
        beats = Heartbeats(bus, "recorder")
        pub = bus.publisher(keys.ROBOT_STATE)
        assert pub.wait_matched(30.0), "the recorder never subscribed"
        seq = 0

        def send(n: int) -> None:
            nonlocal seq
            for _ in range(n):
                pub.put(example("robot_state", seq=seq))
                seq += 1
                time.sleep(0.01)

        send(50)
        time.sleep(0.5)  # past the recorder's 100 ms flush: what it received is in the file
        first = _pid(launcher, "recorder")
        assert first is not None
        spare = launcher.standbys["recorder"]  # run.py keeps a standby recorder: it takes over (issue 24 item 5)
        os.kill(first, signal.SIGKILL)
        assert wait_for(lambda: (_pid(launcher, "recorder") or first) != first, 15.0), "the recorder was not restarted"
        assert _pid(launcher, "recorder") == spare.pid, "the standby did not take over"
        assert wait_for(lambda: "recorder" in launcher.standbys, 5.0)
        next_spare = launcher.standbys["recorder"]
        assert wait_for(lambda: (beats.get() or {}).get("pid") not in (None, first), 30.0), "no heartbeat after restart"
        assert wait_for(lambda: pub.matched, 10.0)
        time.sleep(0.3)
        send(50)
        time.sleep(0.5)
        assert _pid(launcher, "recorder") is not None, "the restarted recorder died (FileExistsError?)"
        assert launcher.given_up == []
    finally:
        launcher.stop()
        t.join(30.0)
        bus.close()
    assert next_spare.poll() is not None and not launcher.standbys, "a standby outlived the launcher"
    rec = read_recording(tmp_path / "session.dgrec")
    assert rec.ok and rec.closed, rec.issues
    seqs = [r.message["seq"] for r in rec.messages(keys.ROBOT_STATE)]
    assert seqs == sorted(seqs)
    assert set(range(0, 45)) <= set(seqs), "records from before the kill were lost"
    assert max(seqs) >= 90, "nothing was recorded after the restart"


_LAUNCH_AND_REPORT = """
import json, sys, time
from teleop_app.launcher import LaunchConfig, Launcher, NodeSpec
from teleop_app.topology import TopologyConfig
root, base_port, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
launcher = Launcher(LaunchConfig(nodes=[NodeSpec("recorder", [f"root={root}", "out=x.dgrec"])],
                                 topology=TopologyConfig(base_port=base_port), restart=False))
launcher.start()
open(out, "w").write(json.dumps({"node": launcher.procs["recorder"].pid}))
time.sleep(600)
"""


def _autogroup(pid: int) -> str:
    """The process's autogroup name, or '' where the kernel has none (the file is missing or empty)."""
    try:
        with open(f"/proc/{pid}/autogroup") as f:
            words = f.read().split()
    except OSError:
        return ""
    return words[0] if words else ""


def test_each_node_runs_in_a_session_of_its_own_and_ends_with_a_killed_launcher(tmp_path):
    """Own sessions (so the kernel's autogroup scheduler gives each node a CPU share of its own, beside a browser or
    a busy program) must not leave orphans: a SIGKILLed launcher, which cannot stop anything, still takes its nodes
    along (PR_SET_PDEATHSIG), as a closed terminal did when they shared its session."""
    import json
    import subprocess
    import sys

    from node_process import REPO

    report = tmp_path / "pids.json"
    launcher = subprocess.Popen([sys.executable, "-c", _LAUNCH_AND_REPORT, str(tmp_path), str(find_free_base_port(
        len(NODE_TABLE))), str(report)], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert wait_for(report.exists, 60.0), "the launcher never started its node"
        node = json.loads(report.read_text())["node"]
        assert wait_for(lambda: (tmp_path / "x.dgrec").exists(), 60.0), "the node never ran"
        assert os.getsid(node) == node != os.getsid(launcher.pid)  # a session (and autogroup) of its own
        node_group, launcher_group = _autogroup(node), _autogroup(launcher.pid)
        if node_group and launcher_group:  # kernels without autogroup scheduling (CONFIG_SCHED_AUTOGROUP) show none
            assert node_group != launcher_group
        launcher.kill()  # SIGKILL: no shutdown runs
        launcher.wait(10.0)

        def gone() -> bool:
            try:
                os.kill(node, 0)
            except ProcessLookupError:
                return True
            return open(f"/proc/{node}/stat").read().split(")")[1].split()[0] == "Z"
        assert wait_for(gone, 15.0), "the node outlived its launcher"
    finally:
        if launcher.poll() is None:
            launcher.kill()


def _thread_nices(pid: int) -> list[int]:
    """The nice value of each thread of a process (field 19 of /proc/PID/task/TID/stat)."""
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                out.append(int(f.read().rsplit(")", 1)[1].split()[16]))
        except (OSError, IndexError):  # a thread that ended meanwhile
            pass
    return out


def test_a_console_given_a_nice_runs_below_the_command_path_in_cpu_priority(tmp_path):
    """`console.nice=10` (off by default: it slows the page's E-STOP under load, docs/benchmarks.md) runs the console
    10 nice steps below the nodes the hand command passes through: every thread of it and, where the kernel
    schedules by autogroup, its session. The nodes on the path keep the launcher's priority."""
    from teleop_app.bus import find_free_base_port as free_port

    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    console = ["port=" + str(free_port(1)), "study=", "state_file=", f"token_file={tmp_path / 'token'}",
               f"recordings_root={tmp_path}", "nice=10"]
    launcher = Launcher(LaunchConfig(nodes=[NodeSpec("console", console), NodeSpec("guidance", [])], topology=topo,
                                     restart=False, log_level="WARNING"))
    launcher.start()
    try:
        with Bus(topo.bus_for("recorder"), node="test") as bus:
            beats = Heartbeats(bus, "console")
            assert wait_for(lambda: beats.get() is not None, 90.0), "the console never came up"
        console_pid, guidance_pid = launcher.procs["console"].pid, launcher.procs["guidance"].pid
        base = os.getpriority(os.PRIO_PROCESS, 0)
        nices = _thread_nices(console_pid)
        assert len(nices) > 1 and set(nices) == {min(19, base + 10)}, nices  # the bus's threads too
        assert set(_thread_nices(guidance_pid)) == {base}
        group = _autogroup(console_pid)
        if group:  # kernels without autogroup scheduling have no session weight to lower
            with open(f"/proc/{console_pid}/autogroup") as f:
                assert f.read().split()[-1] == "10"
            with open(f"/proc/{guidance_pid}/autogroup") as f:
                assert f.read().split()[-1] == "0"
    finally:
        launcher.shutdown()
