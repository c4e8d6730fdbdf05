"""BusConfig tests: loopback defaults, scouting off, and the port-table mesh scheme."""
from __future__ import annotations

import json

import pytest

from teleop_app.bus import BusConfig, find_free_base_port


def test_defaults_are_loopback_and_quiet() -> None:
    cfg = BusConfig()
    assert cfg.rig == "default" and cfg.mode == "peer"
    assert all("127.0.0.1" in ep for ep in cfg.listen + cfg.connect)
    z = cfg.to_zenoh()
    assert json.loads(z.get_json("scouting/multicast/enabled")) is False
    assert json.loads(z.get_json("scouting/gossip/enabled")) is False
    assert json.loads(z.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(z.get_json("mode")) == "peer"


def test_for_node_dials_earlier_nodes_only() -> None:
    nodes = ["robot", "retargeter", "guidance", "console"]
    cfgs = {n: BusConfig.for_node(n, nodes, base_port=9000, rig="rigA") for n in nodes}
    assert cfgs["robot"].listen == ["tcp/127.0.0.1:9000"] and cfgs["robot"].connect == []
    assert cfgs["console"].listen == ["tcp/127.0.0.1:9003"]
    assert cfgs["console"].connect == ["tcp/127.0.0.1:9000", "tcp/127.0.0.1:9001", "tcp/127.0.0.1:9002"]
    # every unordered pair is dialled exactly once
    links = {(n, ep) for n, c in cfgs.items() for ep in c.connect}
    assert len(links) == len(nodes) * (len(nodes) - 1) // 2
    assert all(c.rig == "rigA" for c in cfgs.values())


def test_remote_hosts_and_joining() -> None:
    nodes = ["robot", "console"]
    hosts = {"robot": "192.168.1.10", "console": "192.168.1.20"}
    c = BusConfig.for_node("console", nodes, base_port=9000, hosts=hosts)
    assert c.listen == ["tcp/192.168.1.20:9001"] and c.connect == ["tcp/192.168.1.10:9000"]
    j = BusConfig.joining(nodes, base_port=9000, hosts=hosts)
    assert j.listen == ["tcp/127.0.0.1:0"] and j.connect == ["tcp/192.168.1.10:9000", "tcp/192.168.1.20:9001"]


@pytest.mark.parametrize(
    "kwargs",
    [{"rig": "a/b"}, {"rig": ""}, {"mode": "router2"}, {"listen": ["127.0.0.1:7000"]}, {"connect": [""]},
     {"retry_init_ms": 0}],
)
def test_bad_configs_raise(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        BusConfig(**kwargs)


def test_bad_tables_raise() -> None:
    with pytest.raises(ValueError):
        BusConfig.for_node("x", ["a", "b"])
    with pytest.raises(ValueError):
        BusConfig.for_node("a", ["a", "a"])
    with pytest.raises(ValueError):
        BusConfig.for_node("a", ["a"], base_port=65535 + 1)


def test_dict_round_trip_and_free_ports() -> None:
    c = BusConfig.for_node("b", ["a", "b"], base_port=9100, rig="r")
    assert BusConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError):
        BusConfig.from_dict({"rig": "r", "colour": 1})
    base = find_free_base_port(3)
    assert 20000 <= base < 60000


def test_the_recorder_opens_its_session_without_the_settling_wait():
    """A restarted recorder must write again within a second (issue 24 item 5): Zenoh's 500 ms scouting/delay is
    off for it; nodes that publish at once keep it, so their first messages reach the peers they dial."""
    from teleop_app.topology import TopologyConfig

    topo = TopologyConfig()
    assert topo.bus_for("recorder").open_delay_ms == 0
    assert topo.bus_for("robot").open_delay_ms == 500 and topo.bus_for("console").open_delay_ms == 500
    conf = topo.bus_for("recorder").to_zenoh()
    assert conf.get_json("scouting/delay") == "0"
