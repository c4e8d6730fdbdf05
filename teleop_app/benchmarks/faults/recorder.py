"""Recording and supervision (issue 16 items 8-10): a killed recorder is respawned onto its file and nothing is lost,
a cut file reads as unclosed, a full disk is reported and recovered from, and the launcher gives up on a node that
crashes at every start."""
from __future__ import annotations

import os
import resource
import signal
import subprocess
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from teleop_app.benchmarks.faults.report import elapsed_ms, fault_result, round_ms
from teleop_app.benchmarks.faults.rig import HealthLog, ProcessRig, node_command
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.bus.examples import example
from teleop_app.launcher import NodeSpec
from teleop_app.nodes.lifecycle import Pacer
from teleop_app.recording import RecordingHeader, RecordingReader, RecordingWriter, read_recording
from teleop_app.topology import NODE_TABLE, TopologyConfig

RESTART_PROMISE_MS = 1000.0  # the launcher polls at 10 Hz: a killed node is respawned well within a second
# Killed to writing again: respawn, a fresh process (imports, bus) and continuing its file, however long (a study's
# recording read through took 27 s).
WRITES_AGAIN_PROMISE_MS = 1000.0
PREFILL_RECORDS = 100_000  # the session's recording before the kill: a long study recording (~17 MB)


def _prefill(path: Any, session: str, n: int) -> None:
    """A recording of session `session` with n small records, as the recorder leaves it after a long session."""
    header = RecordingHeader(source="recorder", topics=[keys.ALL], meta={"session": session, "prefill": n})
    beat = example("heartbeat")
    with RecordingWriter(path, header) as w:
        for i in range(n):
            w.write(keys.health("prefill"), {**beat, "seq": i})


def fault_recorder_killed(root: str, observe_s: float = 1.0, prefill_records: int = PREFILL_RECORDS,
                          writes_again_ms: float = WRITES_AGAIN_PROMISE_MS) -> list[dict[str, Any]]:
    """`dexgen run --record`'s recorder under the Launcher, continuing a long recording of its session and fed robot
    state at 100 Hz by the robot's bus slot (the recorder dials it, as on a rig): kill -9 it (item 8: the restart
    appends and writes again within a second, nothing before the kill is lost, the file ends closed; item 10:
    restart delay); then the file cut at a record boundary must read as unclosed (item 9)."""
    session = uuid.uuid4().hex[:12]
    path = Path(root) / "session.dgrec"
    _prefill(path, session, prefill_records)
    spec = NodeSpec("recorder", ["out=session.dgrec", f"session={session}", f"root={root}", "append=true"],
                    restart_overrides=["append=true"], standby=True)  # as commands/run.py builds it (a long file)
    rig = ProcessRig([spec], max_restarts=3)
    health = HealthLog(rig.bus, "recorder")
    feeder_bus = Bus(rig.topo.bus_for("robot"), node="bench-robot")
    pub = feeder_bus.publisher(keys.ROBOT_STATE)
    stop, seq_lock, sent = threading.Event(), threading.Lock(), [0]

    def feed() -> None:
        pacer = Pacer(100.0)
        while not stop.is_set():
            with seq_lock:
                pub.put(example("robot_state", seq=sent[0]))
                sent[0] += 1
            stop.wait(pacer.delay())

    def records_after(seq: int, offset: int) -> bool:
        """A robot_state record with a seq above `seq` at or after byte `offset` (read from there, not through)."""
        try:
            with RecordingReader(path) as reader:
                return any(r.topic == keys.ROBOT_STATE and r.message.get("seq", -1) > seq
                           for r in reader.records_from(offset))
        except (OSError, ValueError):
            return False

    feeder = threading.Thread(target=feed, daemon=True)
    results: list[dict[str, Any]] = []
    try:
        if not pub.wait_matched(60.0):
            raise RuntimeError("the recorder process never subscribed")
        feeder.start()
        time.sleep(observe_s)  # past the recorder's 100 ms flush
        first = rig.pid("recorder")
        with seq_lock:
            seq_at_kill = sent[0]
        t_kill = time.monotonic()
        os.kill(first, signal.SIGKILL)
        # The new records go after the killed recorder's last intact one: at most a torn record before this size.
        from_offset = max(0, path.stat().st_size - 64 * 1024)
        writes = None
        deadline = time.monotonic() + 30.0
        while writes is None and time.monotonic() < deadline:
            if records_after(seq_at_kill + 5, from_offset):
                writes = time.monotonic()
            else:
                time.sleep(0.01)
        respawn = next((t for t, p in rig.respawned["recorder"] if p != first), None)
        beat = health.wait(lambda b: b.get("pid") not in (None, first), t_kill, 5.0)
        alive = rig.pid("recorder") is not None and not rig.launcher.given_up
    finally:
        stop.set()
        if feeder.is_alive():
            feeder.join(2.0)
        health.close()
        pub.close()
        feeder_bus.close()
        rig.close()  # stops the recorder: it closes its file
    rec = read_recording(path)
    seqs = [r.message["seq"] for r in rec.messages(keys.ROBOT_STATE)]
    prefilled = sum(1 for r in rec.records if r.topic == keys.health("prefill"))
    before_kept = set(range(0, max(0, seq_at_kill - 5))) <= set(seqs)  # records go to the OS as they arrive
    respawn_ms = elapsed_ms(respawn, t_kill)
    writes_ms = elapsed_ms(writes, t_kill)
    results.append(fault_result(8, "recorder_killed_restart_appends", f"a killed recorder is restarted onto its file "
                                f"({prefill_records} records before) and writes again within "
                                f"{writes_again_ms:.0f} ms; nothing before the kill is lost; the file ends closed",
                                bool(writes_ms is not None and writes_ms <= writes_again_ms and alive and rec.ok
                                     and rec.closed and before_kept and prefilled == prefill_records
                                     and seqs == sorted(seqs)), writes_ms,
                                records=len(seqs), sent=sent[0], before_kill_kept=before_kept, file_ok=rec.ok,
                                closed=rec.closed, prefilled_kept=prefilled, heartbeat_again_ms=round_ms(elapsed_ms(beat, t_kill))))
    results.append(fault_result(10, "launcher_restarts_killed_node", f"the launcher respawns a killed node within "
                                f"{RESTART_PROMISE_MS:.0f} ms", respawn_ms is not None and respawn_ms <= RESTART_PROMISE_MS,
                                respawn_ms))
    # Item 9: the same recording cut exactly at a record boundary (no torn bytes) must not read as "ok".
    cut = path.with_name("cut.dgrec")
    cut.write_bytes(path.read_bytes()[:rec.records[len(rec.records) // 2].offset] if rec.records else b"")
    cut_rec = read_recording(cut)
    kinds = [i.kind for i in cut_rec.issues]
    results.append(fault_result(9, "truncated_recording_detected", "a recording cut at a record boundary reads as "
                                "unclosed, not ok", not cut_rec.ok and not cut_rec.closed and kinds == ["unclosed"], None,
                                records_read=len(cut_rec.records), issues=kinds))
    return results


def start_recorder_with_file_limit(base_port: int, root: str, name: str, limit_bytes: int,
                                   log_path: str) -> Any:
    """A recorder process (`dexgen node recorder`) whose files may not grow past limit_bytes (RLIMIT_FSIZE: writes
    beyond fail, as on a full disk); `resource.prlimit` on its pid lifts it again (space freed)."""
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))

    cmd = node_command("recorder", base_port, [f"root={root}", f"out={name}"])
    with open(log_path, "wb") as out:
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, preexec_fn=limit)


def fault_recorder_disk_full(root: str, limit_bytes: int = 48 * 1024) -> dict[str, Any]:
    """The recorder's disk fills (its file may not grow past limit_bytes) while it is fed robot state at 100 Hz:
    its heartbeat must say error within a second, the file keep every record before the fault (none torn), and
    when space is back the records received meanwhile are written too (none lost)."""
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    robot_bus = Bus(topo.bus_for("robot"), node="bench-robot")  # the recorder dials it, as on a rig
    health = HealthLog(robot_bus, "recorder")
    path = Path(root) / "full.dgrec"
    proc = start_recorder_with_file_limit(topo.base_port, root, path.name, limit_bytes, str(Path(root) / "full.log"))
    pub = robot_bus.publisher(keys.ROBOT_STATE)
    sent, t_full, prefix_ok, prefix = 0, None, False, 0
    try:
        if not pub.wait_matched(60.0) or health.wait(lambda b: True, 0.0, 30.0) is None:
            raise RuntimeError("the recorder process never subscribed")
        t0 = time.monotonic()
        for _ in range(100):
            pub.put(example("robot_state", seq=sent))
            sent += 1
            if t_full is None and path.stat().st_size > limit_bytes - 2048:  # the next record cannot fit
                t_full = time.monotonic()
            time.sleep(0.01)
        error = health.wait(lambda b: str(b.get("status", "")).startswith("error"), t0, 3.0)
        status = health.latest().get("status", "")
        during = read_recording(path)
        seqs = [r.message["seq"] for r in during.messages(keys.ROBOT_STATE)]
        prefix, prefix_ok = len(seqs), seqs == list(range(len(seqs))) and [i.kind for i in during.issues] == [
            "unclosed"]
        resource.prlimit(proc.pid, resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
        t_space = time.monotonic()
        for _ in range(20):
            pub.put(example("robot_state", seq=sent))
            sent += 1
            time.sleep(0.01)
        recovered = health.wait(lambda b: str(b.get("status", "")).startswith("recording"), t_space, 3.0)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(10)
        health.close()
        pub.close()
        robot_bus.close()
    rec = read_recording(path)
    kept = [r.message["seq"] for r in rec.messages(keys.ROBOT_STATE)] == list(range(sent))
    reaction = elapsed_ms(error, t_full) if t_full is not None else None
    return fault_result(8, "recorder_disk_full_reported", "a recorder that cannot write says error in its heartbeat "
                        "within 1 s; every record before the fault stays, none torn; none is lost once space is back",
                        bool(reaction is not None and reaction <= 1000.0 and prefix_ok and recovered is not None
                             and kept and rec.ok), reaction, status=status[:120], records_before_fault=prefix,
                        prefix_intact=prefix_ok, recovered_ms=round_ms(elapsed_ms(recovered, t_space)), all_kept=kept, sent=sent)


def fault_launcher_gives_up(root: str, max_restarts: int = 2) -> dict[str, Any]:
    """A node that crashes at every start (a recorder asked for a topic without a schema) is restarted
    max_restarts times, then given up; it leaves no empty recording."""
    spec = NodeSpec("recorder", ['topics=["no/such/topic"]', f"root={root}", "out=crash.dgrec"])
    t0 = time.monotonic()
    rig = ProcessRig([spec], max_restarts=max_restarts, restart_window_s=300.0)
    try:
        deadline = time.monotonic() + 60.0 * (max_restarts + 1)
        while "recorder" not in rig.launcher.given_up and time.monotonic() < deadline:
            time.sleep(0.05)
        t_given_up = time.monotonic() if "recorder" in rig.launcher.given_up else None
        time.sleep(0.5)  # nothing more is started
        starts = 1 + len(rig.respawned["recorder"])
    finally:
        rig.close()
    held = t_given_up is not None and starts == max_restarts + 1 and rig.pid("recorder") is None \
        and not (Path(root) / "crash.dgrec").exists()
    return fault_result(10, "launcher_gives_up", f"a node crashing at every start is given up after {max_restarts} "
                        "restarts", held, elapsed_ms(t_given_up, t0), starts=starts, given_up=list(rig.launcher.given_up))
