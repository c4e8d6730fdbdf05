"""Console node over a real Zenoh session (no browser): app_config out and republished, adopted and synced in, disconnect policy, recordings, CLI wiring."""
import argparse
import dataclasses
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from helpers import wait_for
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.nodes.console import ConsoleNode, ConsoleNodeConfig, list_recordings
from teleop_app.topology import NODE_TABLE, TopologyConfig
from web import ConsoleSettings
from web.viser_private import page_clicks

REPO = Path(__file__).resolve().parents[2]


class Collector:
    def __init__(self) -> None:
        self.msgs: list[dict] = []
        self.lock = threading.Lock()

    def __call__(self, msg: dict) -> None:
        with self.lock:
            self.msgs.append(msg)

    def snapshot(self) -> list[dict]:
        with self.lock:
            return list(self.msgs)


@pytest.fixture()
def rig():
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    test_bus = Bus(topo.bus_for("driver"), node="driver")
    console_bus = Bus(topo.bus_for("console"), node="console")
    yield topo, test_bus, console_bus
    console_bus.close()
    test_bus.close()


def make_node(console_bus, **kw) -> ConsoleNode:
    kw.setdefault("study", "")  # no trial panel unless a test asks for one (the default writes under studies/)
    kw.setdefault("state_file", "")
    cfg = ConsoleNodeConfig(port=0, adopt_wait_s=0.3, config_republish_hz=4.0, **kw)
    return ConsoleNode(cfg, console_bus)


def run_in_thread(node: ConsoleNode) -> threading.Thread:
    t = threading.Thread(target=node.run, daemon=True)
    t.start()
    return t


def test_publishes_and_republishes_app_config(rig):
    _, test_bus, console_bus = rig
    got = Collector()
    test_bus.subscribe(keys.APP_CONFIG, got)
    node = make_node(console_bus)
    thread = run_in_thread(node)
    try:
        assert wait_for(lambda: len(got.snapshot()) >= 3, 5.0), "app_config is not republished"
        msg = got.snapshot()[-1]
        assert msg["estop"] is False and msg["extra"]["origin"] == node.origin
        # A GUI change goes out at once.
        n = len(got.snapshot())
        node.app.panel.assist.value = True
        assert wait_for(lambda: any(m["assist"] for m in got.snapshot()[n:]), 2.0)
    finally:
        node.stop()
        thread.join(5)
        node.close()


def test_adopts_config_on_the_bus_and_follows_other_publishers(rig):
    _, test_bus, console_bus = rig
    pub = test_bus.publisher(keys.APP_CONFIG)
    other = ConsoleSettings(assist=True, guidance_strength=3.0, estop=True)
    stop = threading.Event()

    def keep_publishing():  # like another console's 1 Hz republish, faster
        while not stop.is_set():
            pub.publish(**other.app_config_fields("someone-else"))
            stop.wait(0.05)

    t = threading.Thread(target=keep_publishing, daemon=True)
    t.start()
    node = make_node(console_bus)
    try:
        s = node.app.panel.settings
        assert s.assist is True and s.estop is True and s.guidance_strength == 3.0, "a running estop must survive"
        stop.set()
        t.join(2)
        # A later change from elsewhere is shown (a second console, a trial logger).
        pub.publish(**dataclasses.replace(other, ddim_steps=7, estop=False).app_config_fields("someone-else"))
        assert wait_for(lambda: node.app.panel.ddim_steps.value == 7, 3.0)
        assert node.app.panel.settings.estop is False
        assert node.other_consoles() == []  # "someone-else" is not a console
        # Another console on the rig (issue 24.6): every tab of this one is told.
        pub.publish(**dataclasses.replace(other, ddim_steps=8).app_config_fields("console:999:other"))
        assert wait_for(lambda: node.other_consoles() == ["console:999:other"], 3.0)
        node.app.control.set_other_consoles(node.other_consoles())
        from web.control import control_html
        assert "another console" in control_html(0, 0, [], other_consoles=node.app.control.other_consoles)
    finally:
        stop.set()
        node.close()


def test_disconnect_policy(rig):
    _, test_bus, console_bus = rig
    got = Collector()
    test_bus.subscribe(keys.APP_CONFIG, got)
    node = make_node(console_bus, on_disconnect="hold")
    try:
        node.on_tab_count(0)  # no tab ever opened: nothing happens
        assert node.app.panel.settings.estop is False
        node.on_tab_count(1)
        node.on_tab_count(2)
        node.on_tab_count(1)  # one of two tabs closed: still nothing
        assert node.app.panel.settings.estop is False
        node.on_tab_count(0)
        assert node.app.panel.settings.estop is True
        assert wait_for(lambda: any(m["estop"] for m in got.snapshot()), 3.0), "estop was not published"
    finally:
        node.close()
    node = make_node(console_bus, on_disconnect="continue")
    try:
        node.on_tab_count(1)
        node.on_tab_count(0)
        assert node.app.panel.settings.estop is False
    finally:
        node.close()
    with pytest.raises(ValueError):
        ConsoleNode(ConsoleNodeConfig(on_disconnect="panic"), console_bus)


def test_restores_recent_settings_after_a_restart(rig, tmp_path):
    _, _, console_bus = rig
    state = tmp_path / "console.json"
    node = make_node(console_bus, state_file=str(state))
    node.app.panel.assist.value = True
    node.app.panel.estop_button.value = True
    node.close()
    assert state.is_file()
    node = ConsoleNode(ConsoleNodeConfig(port=0, state_file=str(state), adopt_wait_s=0.1), console_bus)
    try:
        assert node.app.panel.settings.assist is True and node.app.panel.settings.estop is True
    finally:
        node.close()


def test_list_recordings_marks_damage(tmp_path):
    good = (REPO / "recordings" / "pinch_regrasp.dgrec").read_bytes()
    (tmp_path / "good.dgrec").write_bytes(good)
    (tmp_path / "truncated.dgrec").write_bytes(good[: len(good) // 2])
    (tmp_path / "garbage.dgrec").write_bytes(b"not a recording at all")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "empty.dgrec").write_bytes(b"")
    entries = {e.name: e for e in list_recordings(tmp_path)}
    assert entries["good.dgrec"].ok and entries["good.dgrec"].status == "ok" and entries["good.dgrec"].frames > 100
    assert entries["truncated.dgrec"].ok and "damaged" in entries["truncated.dgrec"].status
    assert not entries["garbage.dgrec"].ok and "unreadable" in entries["garbage.dgrec"].status
    assert not entries["sub/empty.dgrec"].ok
    assert list_recordings(tmp_path / "nope") == []


def test_run_adds_the_console_unless_headless():
    from teleop_app.commands.run import add_arguments, build_nodes

    p = argparse.ArgumentParser()
    add_arguments(p)
    nodes = {n.name: n for n in build_nodes(p.parse_args(["--port", "8123", "--on-disconnect", "hold"]))}
    assert "console" in nodes
    assert "port=8123" in nodes["console"].overrides and "on_disconnect=hold" in nodes["console"].overrides
    assert "console" not in {n.name for n in build_nodes(p.parse_args(["--headless"]))}


def test_dexgen_node_console_starts_and_beats(tmp_path):
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    test_bus = Bus(topo.bus_for("driver"), node="driver")
    health = test_bus.latest(keys.health("console"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "teleop_app.cli", "node", "console", "--base-port", str(topo.base_port), "--insecure",
         "--set", "port=0", "--set", "state_file=", "--set", "adopt_wait_s=0", "--set", f"study={tmp_path / 'st'}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)  # read while it runs
    reader.start()
    try:
        hb = wait_for(lambda: health.get(2.0), 40.0)
        assert hb is not None, "the console node never sent a heartbeat"
        assert hb["status"].startswith("ok")
        # Its heartbeat starts before it serves the page and logs the address: wait for that line (a loaded
        # machine can take a while between the two), rather than stop it in between.
        wait_for(lambda: any("console: open http://" in ln for ln in lines), 20.0)
    finally:
        proc.terminate()
        proc.wait(timeout=15)
        reader.join(5.0)
        test_bus.close()
    out = "".join(lines)
    assert "console: open http://127.0.0.1:" in out
    assert proc.returncode == 0, out[-2000:]
    assert (tmp_path / "st" / "study.json").is_file(), "the missing study was not created"


def test_trial_panel_sets_assist_for_the_blinded_label_and_refuses_a_second_start(rig, tmp_path):
    from teleop_app.trials import Study, StudyConfig, read_log

    _, test_bus, console_bus = rig
    got = Collector()
    test_bus.subscribe(keys.APP_CONFIG, got)
    study = Study.create(tmp_path / "blind", StudyConfig(name="blind", tasks=["regrasp_ball", "screwdriver_use"],
                                                         participants=["P01"], blinded=True))
    node = make_node(console_bus, study=str(study.dir))
    panel = node.trial_panel
    try:
        assert tuple(panel.condition.options) == ("A", "B")  # labels only: the key stays in study.json
        dexgen = next(lab for lab, c in study.config.blind_key.items() if c == "teleop+dexgen")
        for label in (dexgen, next(lab for lab in ("A", "B") if lab != dexgen)):
            panel.condition.value = label
            panel.task.value = "screwdriver_use"
            n = len(got.snapshot())
            page_clicks(panel.start_button)
            assert node.trials.running, panel.message
            want = label == dexgen
            assert node.app.panel.settings.assist is want and node.app.panel.settings.task == "screwdriver_use"
            assert wait_for(lambda: any(m["assist"] is want for m in got.snapshot()[n:]), 3.0)  # noqa: B023 - polled now
            # A second start (another tab: the GUI is shared) is refused with the running trial's name.
            running = node.trials.status().trial_id
            panel.condition.value = "B" if label == "A" else "A"
            page_clicks(panel.start_button)
            assert "refused" in panel.message and running in panel.message
            assert node.app.panel.settings.assist is want, "a refused start changed assist"
            page_clicks(panel.success_button)
            assert not node.trials.running
        node.trial_controls.refresh_panel()
        assert "success" in panel.status_box.content and "teleop" not in panel.status_box.content
        trials = read_log(study.log_path).trials
        assert [t["outcome"] for t in trials] == ["success", "success"]
        assert not any(t["settings"]["assist_mismatch"] for t in trials)
        # Picked by hand, not through "Next in order": each still fills its slot of the order (issue 25.7).
        order = {(s.task, s.label): s.index for s in study.order("P01")}
        assert [t["slot_index"] for t in trials] == [order[("screwdriver_use", t["label"])] for t in trials]
    finally:
        node.close()


def test_a_one_off_node_leaves_the_status_table_once_it_is_gone(monkeypatch):
    """`dexgen record` run once must not stay in the Nodes table as STALE forever (issue 15, item 5)."""
    from teleop_app.nodes import console as console_mod

    now = [1000.0]
    monkeypatch.setattr(console_mod.time, "monotonic", lambda: now[0])
    tracker = console_mod.HeartbeatTracker()
    for node in ("robot", "record-cli"):
        tracker.on_heartbeat({"node": node, "t_s": time.time(), "status": "ok", "rate_hz": 2.0, "pid": 1})
    now[0] += 5.0
    rows = {r.node: r for r in tracker.rows(2.5)}
    assert rows["record-cli"].stale and rows["robot"].stale
    now[0] += 30.0
    names = [r.node for r in tracker.rows(2.5)]
    assert "record-cli" not in names and "robot" in names  # core nodes stay, marked stale


def test_record_session_button_records_the_bus_until_stopped(rig, tmp_path):
    """Issue 15: a session record button in the console."""
    from teleop_app.recording import read_recording

    _, test_bus, console_bus = rig
    node = make_node(console_bus, recordings_root=str(tmp_path))
    state = test_bus.publisher(keys.TRIAL_EVENT)
    try:
        panel = node.record_panel
        panel.button.value = True  # a click
        assert panel.recording and node.session_recorder is not None and "recording to" in panel.status.content
        assert state.wait_matched(5.0)
        for i in range(5):
            state.publish(trial_id="t", participant="P", condition="A", task="x", event="note", data={"i": i})
        time.sleep(0.3)
        panel.button.value = True  # stop
        assert not panel.recording and node.session_recorder is None and "saved" in panel.status.content
        files = list(tmp_path.glob("session-*.dgrec"))
        assert len(files) == 1
        rec = read_recording(files[0])
        assert rec.records[0].topic == keys.APP_CONFIG and len(rec.messages(keys.TRIAL_EVENT)) == 5
        assert any(e.name == files[0].name for e in node.app.panel.recordings.values())  # listed for replay
    finally:
        node.close()


def test_a_republish_racing_a_release_sends_the_release(rig):
    """CI 2026-12-16: a republish that read the settings (e-stop on) before a release and sent after it engaged the
    e-stop again. The settings are read under the publish lock, so the later message carries the release."""
    _, test_bus, console_bus = rig
    got = Collector()
    test_bus.subscribe(keys.APP_CONFIG, got)
    node = make_node(console_bus)
    node.app.apply_settings(dataclasses.replace(node.app.panel.settings, estop=True))
    node.publish()
    sent: list[dict] = []
    with node.publish_lock:  # the republish thread waits here, as when a release is being sent
        racer = threading.Thread(target=lambda: sent.append(node.publish()))
        racer.start()
        time.sleep(0.2)
        node.app.apply_settings(dataclasses.replace(node.app.panel.settings, estop=False))
    racer.join(5.0)
    assert sent and sent[0] is not None
    last = wait_for(lambda: next((m for m in got.snapshot() if m["seq"] == sent[0]["seq"]), None), 5.0)
    assert last is not None and last["estop"] is False, "a republish sent the e-stop after it was released"


def test_a_release_set_but_not_yet_sent_is_not_undone_by_the_robot_report(rig):
    """The console shows a robot-held e-stop as engaged only once the robot has seen our newest message and that
    message released it; a release set on the page whose message is not out yet is left alone."""
    _, _, console_bus = rig
    node = make_node(console_bus)
    node.app.apply_settings(dataclasses.replace(node.app.panel.settings, estop=True))
    sent = node.publish()
    node.app.apply_settings(dataclasses.replace(node.app.panel.settings, estop=False))  # the click, before its send
    report = {"safety": {"estop": True, "config_origin": node.origin, "config_seq": int(sent["seq"])}}
    node.follow_robot_estop(report)
    assert node.app.panel.settings.estop is False, "the robot's report of the old e-stop undid the release"
    # Once the release is sent and the robot has seen it but still holds (another console's e-stop), show it.
    sent = node.publish()
    node.follow_robot_estop({"safety": {"estop": True, "config_origin": node.origin,
                                         "config_seq": int(sent["seq"])}})
    assert node.app.panel.settings.estop is True
