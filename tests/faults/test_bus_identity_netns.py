"""Identity on the bus across machines (issue 24, item 1): the robot and the retargeter in network namespaces of
their own (veth pairs on a bridge, addresses of the test's own, `--host` tables), a stranger in a third namespace and
one on the robot's own "host" (its namespace). Needs root and `ip netns`; skipped elsewhere."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from node_process import REPO, stop_node
from teleop_app.bus import BusConfig, find_free_base_port, keys
from teleop_app.bus.node import ZENOH_LINKS
from teleop_app.bus.security import ensure_credentials
from teleop_app.topology import NODE_TABLE, TopologyConfig

PEER = Path(__file__).with_name("netns_peer.py")
TAG = f"{os.getpid() % 100000}"
NET = f"10.{200 + os.getpid() % 50}.{os.getpid() % 250}"
# namespace -> its address on the bridge
SPACES = {f"dg{TAG}r": f"{NET}.1", f"dg{TAG}t": f"{NET}.2", f"dg{TAG}s": f"{NET}.3"}
BRIDGE = f"dgbr{TAG}"


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


def _netns_works() -> bool:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return False
    probe = f"dg{TAG}p"
    try:
        _ip("netns", "add", probe)
        _ip("netns", "del", probe)
        return True
    except (subprocess.CalledProcessError, OSError):
        return False


pytestmark = pytest.mark.skipif(not _netns_works(), reason="needs root and `ip netns`")


def _up() -> None:
    _ip("link", "add", BRIDGE, "type", "bridge")
    _ip("link", "set", BRIDGE, "up")
    for i, (ns, addr) in enumerate(SPACES.items()):
        inner, outer = f"dgv{TAG}{i}", f"dgb{TAG}{i}"
        _ip("netns", "add", ns)
        _ip("link", "add", inner, "type", "veth", "peer", "name", outer)
        _ip("link", "set", inner, "netns", ns)
        _ip("link", "set", outer, "master", BRIDGE)
        _ip("link", "set", outer, "up")
        _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", inner)
        _ip("-n", ns, "link", "set", inner, "up")
        _ip("-n", ns, "link", "set", "lo", "up")


def _down() -> None:
    for ns in SPACES:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)  # takes its veth end (and the pair) along
    subprocess.run(["ip", "link", "del", BRIDGE], capture_output=True)


def _in(ns: str, cmd: list[str], **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(["ip", "netns", "exec", ns, *cmd], cwd=REPO, env=env, **kw)


def _peer(ns: str, mode: str, cfg: BusConfig, timeout_s: float = 90.0) -> dict:
    p = _in(ns, [sys.executable, str(PEER), mode, json.dumps(cfg.to_dict())], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)
    out, err = p.communicate(timeout=timeout_s)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert p.returncode == 0 and lines, f"{mode} in {ns}: rc={p.returncode}\n{err[-2000:]}"
    return json.loads(lines[-1])


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    home = tmp_path_factory.mktemp("creds")
    logs = tmp_path_factory.mktemp("logs")
    robot_ns, ret_ns, stranger_ns = SPACES
    hosts = {"robot": SPACES[robot_ns], "retargeter": SPACES[ret_ns], "input": SPACES[ret_ns]}
    topo = TopologyConfig(rig=f"netns{TAG}", base_port=find_free_base_port(len(NODE_TABLE)), hosts=hosts,
                          secure=True, credentials_home=str(home))
    ensure_credentials(topo.rig, home)
    _down()
    _up()
    procs = []
    try:
        for ns, name, sets in [(robot_ns, "robot", ["world.with_arm=false", "require_config=false", "heartbeat_hz=5"]),
                               (ret_ns, "retargeter", ["with_arm=false", "heartbeat_hz=5"])]:
            cmd = [sys.executable, "-m", "teleop_app.cli", "--log-level", "INFO", "node", name, "--rig", topo.rig,
                   "--base-port", str(topo.base_port), "--credentials", str(home)]
            cmd += [a for n, ip in hosts.items() for a in ("--host", f"{n}={ip}")]
            cmd += [a for s in sets for a in ("--set", s)]
            procs.append(_in(ns, cmd, stdout=open(logs / f"{name}.log", "wb"), stderr=subprocess.STDOUT))
        heard = _peer(robot_ns, "wait", topo.bus_joining())["heard"]
        assert heard == ["retargeter", "robot"], f"nodes not heard ({heard}); logs in {logs}"
        yield topo, logs
    finally:
        for p in procs:
            stop_node(p)
        _down()


def test_strangers_in_another_namespace_and_on_the_robots_host_are_refused(rig):
    topo, logs = rig
    robot_ns, ret_ns, stranger_ns = SPACES
    unsecured = BusConfig.joining(NODE_TABLE, base_port=topo.base_port, hosts=topo.hosts, rig=topo.rig)
    far = _peer(stranger_ns, "stranger", unsecured)  # a third machine, no credentials
    near = _peer(robot_ns, "stranger", unsecured)  # on the robot's host, no credentials
    wrong_role = _peer(stranger_ns, "stranger", topo.bus_joining("console"))  # real credentials, console's role
    assert far["peers"] == 0 and not far["matched"], far
    assert near["peers"] == 0 and not near["matched"], near
    assert wrong_role["peers"] >= 2, wrong_role  # it is let in, and its puts are dropped:

    # The legitimate chain, across namespaces: the input role's frames -> retargeter -> robot follows.
    out = _peer(ret_ns, "chain", topo.bus_for("input"))
    assert out["following"], (out, logs)
    robot_counts = (out["before"]["robot"] or {}).get(keys.TELEOP_COMMAND, {})
    ret_counts = (out["before"]["retargeter"] or {}).get(keys.GLOVE_FRAME, {})
    assert robot_counts.get("received", 0) == 0, robot_counts  # nothing of the strangers' reached the robot
    assert ret_counts.get("received", 0) == 0, ret_counts  # nor the retargeter
    # ... and each refusal is counted where it happened: the console role's puts, and the strangers' links
    # (they dial without TLS), in the robot's and the retargeter's heartbeats.
    assert robot_counts.get("zenoh_refused", {}).get("console", 0) > 0, robot_counts
    assert ret_counts.get("zenoh_refused", {}).get("console", 0) > 0, ret_counts
    links = (out["before"]["robot"] or {}).get(ZENOH_LINKS, {}).get("refused", {})
    assert links.get("not_tls", 0) > 0, out["before"]["robot"]
