"""Identity on the bus (issue 24, item 1): Zenoh's own usrpwd authentication and ACL refuse a peer without the rig's
credentials, and a credentialed peer of the wrong role, on the keys that drive the robot; the legitimate chain
(input -> retargeter -> robot, each its own process) still works.

Every node and every stranger is its own process on loopback. Each stranger sends *valid* messages (what the robot
or the retargeter would take from the right role) and bypasses our own Publisher's role check (`put_raw`), so only
Zenoh stands between it and the node.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import queue
import stat
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from helpers import wait_for
from node_process import REPO, Heartbeats, stop_node
from teleop_app.bus import Bus, BusConfig, encode, find_free_base_port, keys
from teleop_app.bus.examples import example
from teleop_app.bus.node import ZENOH_LINKS
from teleop_app.bus.security import ADMIN, PUT_OWNERS, ROLES, acl_config, ensure_credentials, may_put
from teleop_app.glove.scripts import named_script
from teleop_app.glove.synthetic import SyntheticSource
from teleop_app.topology import NODE_TABLE, TopologyConfig

CTX = mp.get_context("spawn")
START_S = 60.0  # node processes import MuJoCo / torch: slow on a loaded 2-core machine
MARK = 424242  # glove_seq of every stranger's command: the robot's state must never show it


def _frame(seq: int) -> dict[str, Any]:
    msg = SyntheticSource(named_script("power_grasp")).sample(0.5, seq=seq, t_s=time.time()).to_message()
    msg["session"] = "stranger"
    return msg


def _stranger(cfg: dict[str, Any], wait_peers: int, q: Any) -> None:
    """A peer of its own process: for 3 s puts valid teleop commands and glove frames (raw: no local check), after
    waiting (10 s at most) for `wait_peers` links; reports whether any subscriber ever matched and how many Zenoh
    peers it reached."""
    bus = Bus(BusConfig.from_dict(cfg), node="stranger")
    deadline = time.monotonic() + 10.0
    while len(bus.session.info.peers_zid()) < wait_peers and time.monotonic() < deadline:
        time.sleep(0.05)
    cmd, glove = bus.publisher(keys.TELEOP_COMMAND), bus.publisher(keys.GLOVE_FRAME)
    matched = False
    end = time.monotonic() + 3.0
    seq = 10**6
    while time.monotonic() < end:
        seq += 1
        cmd.put_raw(encode(example("teleop_command", seq=seq, glove_seq=MARK, t_s=time.time())))
        glove.put_raw(encode(_frame(seq)))
        matched = matched or cmd.matched or glove.matched
        time.sleep(0.01)
    q.put({"matched": matched, "peers": len(bus.session.info.peers_zid())})
    bus.close()


def _start_node(topo: TopologyConfig, name: str, overrides: list[str], log_path: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "teleop_app.cli", "--log-level", "INFO", "node", name, "--rig", topo.rig,
           "--base-port", str(topo.base_port), "--credentials", str(topo.credentials_home)]
    cmd += [] if topo.tls else ["--no-tls"]
    for item in overrides:
        cmd += ["--set", item]
    return subprocess.Popen(cmd, cwd=REPO, stdout=open(log_path, "wb"), stderr=subprocess.STDOUT)


def _run_stranger(cfg: BusConfig, wait_peers: int = 0) -> dict[str, Any]:
    q: Any = CTX.Queue()
    p = CTX.Process(target=_stranger, args=(cfg.to_dict(), wait_peers, q), daemon=True)
    p.start()
    try:
        return q.get(timeout=START_S)
    except queue.Empty:
        raise AssertionError("the stranger process said nothing") from None
    finally:
        p.join(5.0)
        if p.is_alive():
            p.terminate()


def _topic_counts(beats: Heartbeats, topic: str) -> dict[str, Any]:
    m = beats.latest
    return {} if m is None else (m.get("counters") or {}).get(topic, {})


@pytest.fixture(scope="module")
def secure_rig(tmp_path_factory):
    """A secured rig: robot and retargeter nodes as processes; the test process holds a monitor (reads only)."""
    home = tmp_path_factory.mktemp("creds")
    logs = tmp_path_factory.mktemp("logs")
    topo = TopologyConfig(rig=f"ident{os.getpid()}", base_port=find_free_base_port(len(NODE_TABLE)), secure=True,
                          credentials_home=str(home))
    ensure_credentials(topo.rig, home)
    procs = [
        _start_node(topo, "robot", ["world.with_arm=false", "require_config=false", "heartbeat_hz=5"],
                    logs / "robot.log"),
        _start_node(topo, "retargeter", ["with_arm=false", "heartbeat_hz=5"], logs / "retargeter.log"),
    ]
    monitor = Bus(topo.bus_joining(), node="monitor")
    robot_beats, ret_beats = Heartbeats(monitor, "robot"), Heartbeats(monitor, "retargeter")
    state = monitor.latest(keys.ROBOT_STATE)
    try:
        assert wait_for(lambda: robot_beats.latest is not None and ret_beats.latest is not None, START_S), (
            f"nodes not heard; logs in {logs}")
        yield topo, robot_beats, ret_beats, state, logs
    finally:
        monitor.close()
        for p in procs:
            stop_node(p)


def test_credentials_are_private_and_outside_the_repository(tmp_path):
    d = ensure_credentials("rigx", tmp_path)
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    files = sorted(p.name for p in d.iterdir())
    assert files == sorted(["dictionary", *(f"{r}.json" for r in ROLES)])
    assert all(stat.S_IMODE((d / f).stat().st_mode) == 0o600 for f in files)
    before = (d / "dictionary").read_text()
    assert ensure_credentials("rigx", tmp_path) == d and (d / "dictionary").read_text() == before  # kept
    assert REPO not in d.parents
    os.chmod(d / "dictionary", 0o644)
    with pytest.raises(PermissionError):
        ensure_credentials("rigx", tmp_path)


def test_acl_gives_each_protected_key_to_its_roles_only():
    acl = acl_config("r")
    denied = {r["id"].removeprefix("deny-"): set(r["key_exprs"]) for r in acl["rules"]}
    for topic, owners in PUT_OWNERS.items():
        for role in ROLES:
            assert may_put(role, topic) == (role in owners)
            assert (keys.key(topic, "r") in denied.get(role, set())) == (role not in owners)
    assert ADMIN not in denied  # the fault injector's role: every key
    assert may_put("console", keys.APP_CONFIG) and not may_put("console", keys.TELEOP_COMMAND)
    assert not may_put("device", keys.GLOVE_FRAME) and may_put("device", keys.GLOVE_LIVE)


def test_our_publisher_refuses_another_roles_key_visibly(tmp_path, caplog):
    topo = TopologyConfig(rig="own", base_port=find_free_base_port(len(NODE_TABLE)), secure=True,
                          credentials_home=str(tmp_path))
    with Bus(topo.bus_joining("console"), node="console-tool") as bus:
        assert bus.publisher(keys.TELEOP_COMMAND).put(example("teleop_command")) is None
        assert bus.counters()[keys.TELEOP_COMMAND]["publish_failed"] == {"acl.role": 1}
        assert "acl.role" in caplog.text


def test_strangers_are_refused_and_the_chain_still_works(secure_rig):
    topo, robot_beats, ret_beats, state, logs = secure_rig
    unsecured = BusConfig.joining(NODE_TABLE, base_port=topo.base_port, rig=topo.rig)
    wrong_password = topo.bus_joining("retargeter")
    wrong_password.auth.password = "guessed"  # the retargeter's name, not its password
    console_role = topo.bus_joining("console")  # real credentials, another role's keys

    # A console-role program in the free input slot: the retargeter dials *it* (the slot is before it in the table),
    # so only TLS tells the retargeter who is there (usrpwd names the dialler only: see
    # test_only_tls_names_the_peer_a_node_dialled).
    squatter = topo.bus_for("input", role="console")
    # (who, its config, the links it gets: the robot and the retargeter; the squatter also the test's monitor)
    for who, cfg, links in [("no credentials", unsecured, 0), ("wrong password", wrong_password, 0),
                            ("console role", console_role, 2), ("console role in the input slot", squatter, 3)]:
        report = _run_stranger(cfg, wait_peers=links)
        assert report["peers"] == links, (who, report)  # the credentialed are let in, the others never are ...
        assert links or not report["matched"], (who, report)
    done = time.time()
    assert wait_for(lambda: all(b.latest["t_s"] > done + 0.2 for b in (robot_beats, ret_beats)), 10.0)
    # ... and Zenoh dropped every one of its commands and frames before our subscriptions saw them.
    assert _topic_counts(robot_beats, keys.TELEOP_COMMAND).get("received", 0) == 0, robot_beats.latest
    assert _topic_counts(ret_beats, keys.GLOVE_FRAME).get("received", 0) == 0, ret_beats.latest
    # The refusals are visible where they happened: the refusing node's heartbeat counts them by topic and role,
    # and the links it refused by reason (zenoh-python has no counter: `zenoh_refusals` reads Zenoh's log).
    assert _topic_counts(robot_beats, keys.TELEOP_COMMAND).get("zenoh_refused", {}).get("console", 0) > 50, (
        robot_beats.latest)
    assert _topic_counts(ret_beats, keys.GLOVE_FRAME).get("zenoh_refused", {}).get("console", 0) > 50, (
        ret_beats.latest)
    links = (robot_beats.latest["counters"].get(ZENOH_LINKS) or {}).get("refused", {})
    assert links.get("invalid_password", 0) > 0 and links.get("not_tls" if topo.tls else "no_credentials", 0) > 0, (
        links)
    robot_log = (logs / "robot.log").read_text(errors="replace")
    assert f"Zenoh refused a Put on {keys.key(keys.TELEOP_COMMAND, topo.rig)} from role console" in robot_log
    assert "is authorized to" not in robot_log  # Zenoh's own trace lines are counted, not printed
    s = state.get()
    assert s is not None and s["command_source"] != "teleop"

    # The legitimate chain: the input role's frames -> the retargeter process -> the robot process follows.
    with Bus(topo.bus_for("input"), node="input") as glove_bus:
        pub = glove_bus.publisher(keys.GLOVE_FRAME)
        assert pub.wait_matched(10.0)
        source = SyntheticSource(named_script("power_grasp"))
        t0, seq = time.monotonic(), [0]

        def following() -> bool:
            seq[0] += 1
            pub.put(source.sample(time.monotonic() - t0, seq=seq[0], t_s=time.time()).to_message())
            m = state.get(max_age_s=0.5)
            return m is not None and m["command_source"] == "teleop"

        assert wait_for(following, 20.0, period_s=0.02), state.get()
        assert wait_for(lambda: _topic_counts(ret_beats, keys.GLOVE_FRAME).get("accepted", 0) > 0
                        and _topic_counts(robot_beats, keys.TELEOP_COMMAND).get("accepted", 0) > 0, 5.0)


@pytest.mark.parametrize("tls", [True, False])
def test_only_tls_names_the_peer_a_node_dialled(tmp_path, tls):
    """A console-role program in the free input slot: the retargeter (later in the table) dials it. With TLS the
    retargeter knows it by its certificate and its ACL drops its glove frames; with usrpwd alone (--no-tls) the
    dialling side learns no username, so the frames pass — the documented limit of --no-tls."""
    topo = TopologyConfig(rig=f"dial{int(tls)}", base_port=find_free_base_port(len(NODE_TABLE)), secure=True,
                          credentials_home=str(tmp_path), tls=tls)
    with Bus(topo.bus_for("input", role="console"), node="squatter") as squatter, \
            Bus(topo.bus_for("retargeter"), node="retargeter") as ret:
        got = []
        ret.subscribe(keys.GLOVE_FRAME, got.append)
        pub = squatter.publisher(keys.GLOVE_FRAME)
        assert pub.wait_matched(10.0)
        roles = set(ret.peer_roles().values())
        assert roles == ({"console"} if tls else {None}), roles
        for i in range(20):
            pub.put_raw(encode(_frame(i)))
            time.sleep(0.01)
        time.sleep(0.3)
    assert (len(got) == 0) if tls else (len(got) == 20), len(got)


def test_an_exported_role_joins_from_its_own_files(tmp_path):
    """`dexgen credentials --export device --to DIR`: the device's files alone (no dictionary, no CA key) join the
    rig; it may put glove/live, not glove/frame."""
    from teleop_app.commands.credentials import export_role

    rig = "exp"
    home, handed = tmp_path / "rig-home", tmp_path / "handed"
    topo = TopologyConfig(rig=rig, base_port=find_free_base_port(len(NODE_TABLE)), secure=True,
                          credentials_home=str(home))
    with Bus(topo.bus_for("input"), node="input") as node_bus:
        export_role(home / rig, "device", handed / rig)
        assert sorted(p.name for p in (handed / rig).iterdir()) == ["ca.pem", "device.json", "device.key",
                                                                     "device.pem"]
        device_topo = TopologyConfig(rig=rig, base_port=topo.base_port, secure=True, credentials_home=str(handed))
        live = []
        node_bus.subscribe(keys.GLOVE_LIVE, live.append)
        with Bus(device_topo.bus_joining("device"), node="glove") as device:
            pub = device.publisher(keys.GLOVE_LIVE)
            assert pub.wait_matched(10.0)
            assert "device" in node_bus.peer_roles().values()
            assert pub.put(_frame(1)) is not None
            assert wait_for(lambda: live, 5.0)
            assert device.publisher(keys.GLOVE_FRAME).put(_frame(2)) is None  # not its key
    assert not (handed / rig / "dictionary").exists() and not (handed / rig / "ca.key").exists()


def _read_password(home: str, q: Any) -> None:
    from teleop_app.bus.security import role_auth

    q.put(role_auth("race", "robot", Path(home), tls=True).password)


def test_nodes_starting_at_once_agree_on_one_set_of_credentials(tmp_path):
    """Four processes make the rig's credentials at the same moment (`dexgen node` started by hand, in parallel):
    one set wins, every process reads it."""
    q: Any = CTX.Queue()
    procs = [CTX.Process(target=_read_password, args=(str(tmp_path), q)) for _ in range(4)]
    for p in procs:
        p.start()
    passwords = {q.get(timeout=START_S) for _ in procs}
    for p in procs:
        p.join(10.0)
    d = tmp_path / "race"
    assert len(passwords) == 1 and f"robot:{passwords.pop()}" in (d / "dictionary").read_text()
    assert not [f for f in tmp_path.iterdir() if f.name.endswith(".tmp")] and not list(d.glob(".tls.*.tmp"))
    # one certificate set: every role's certificate is signed by the CA that is there
    check = subprocess.run(["openssl", "verify", "-CAfile", str(d / "ca.pem"), *(str(d / f"{r}.pem") for r in ROLES)],
                           capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr
