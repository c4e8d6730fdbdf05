"""The rig's node table: which nodes exist and how each one's bus endpoints follow from it (the mesh of BusConfig.for_node)."""
from __future__ import annotations

from dataclasses import dataclass, field

from teleop_app.bus import DEFAULT_BASE_PORT, BusConfig

# Order fixes the ports: node i listens on base_port + i. Append new nodes at the end so ports stay stable.
NODE_TABLE: tuple[str, ...] = ("robot", "input", "retargeter", "guidance", "recorder", "console", "driver")


@dataclass
class TopologyConfig:
    """Where the rig's nodes live: base port of the table, rig name, and node -> host for nodes on other machines."""

    rig: str = "default"
    base_port: int = DEFAULT_BASE_PORT
    hosts: dict[str, str] = field(default_factory=dict)

    def bus_for(self, node: str) -> BusConfig:
        """Bus config of a table node (listen on its port, dial the nodes before it)."""
        return BusConfig.for_node(node, NODE_TABLE, base_port=self.base_port, hosts=self.hosts, rig=self.rig)

    def bus_joining(self) -> BusConfig:
        """Bus config of a tool outside the table (ephemeral port, dials every table node)."""
        return BusConfig.joining(NODE_TABLE, base_port=self.base_port, hosts=self.hosts, rig=self.rig)


def parse_hosts(items: list[str] | None) -> dict[str, str]:
    """`node=ip` items from the command line -> {node: ip}."""
    hosts: dict[str, str] = {}
    for item in items or []:
        name, sep, ip = item.partition("=")
        if not sep or name not in NODE_TABLE or not ip:
            raise ValueError(f"--host {item!r}: expected NODE=IP with NODE in {NODE_TABLE}")
        hosts[name] = ip
    return hosts
