"""The rig's node table: which nodes exist and how each one's bus endpoints follow from it (the mesh of BusConfig.for_node)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from teleop_app.bus import DEFAULT_BASE_PORT, BusConfig
from teleop_app.bus.security import MONITOR, role_auth

# Order fixes the ports: node i listens on base_port + i. Append new nodes at the end so ports stay stable.
NODE_TABLE: tuple[str, ...] = ("robot", "input", "retargeter", "guidance", "recorder", "console", "driver")
# What each table node runs: its config dataclass and its serve(cfg, bus), as "module:name" (imported on use, so the
# topology stays light). `dexgen node NAME` builds the config from defaults plus --set overrides and serves it.
NODE_SERVERS: dict[str, tuple[str, str]] = {
    "robot": ("teleop_app.nodes.robot:RobotNodeConfig", "teleop_app.nodes.robot:serve"),
    "input": ("teleop_app.nodes.input:InputNodeConfig", "teleop_app.nodes.input:serve"),
    "retargeter": ("teleop_app.nodes.retargeter:RetargeterNodeConfig", "teleop_app.nodes.retargeter:serve"),
    "guidance": ("teleop_app.nodes.guidance:GuidanceNodeConfig", "teleop_app.nodes.guidance:serve"),
    "recorder": ("teleop_app.nodes.recorder:RecorderNodeConfig", "teleop_app.nodes.recorder:serve"),
    "console": ("teleop_app.nodes.console:ConsoleNodeConfig", "teleop_app.nodes.console:serve"),
    "driver": ("teleop_app.nodes.scripted_driver:ScriptedDriverConfig", "teleop_app.nodes.scripted_driver:serve"),
}


# Nodes that only listen when they start: their session opens without Zenoh's settling wait (BusConfig.open_delay_ms),
# so a restarted recorder writes again within a second.
LISTEN_FIRST_NODES: frozenset[str] = frozenset({"recorder"})


def load_symbol(spec: str) -> Any:
    """"package.module:name" -> that object."""
    import importlib

    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass
class TopologyConfig:
    """Where the rig's nodes live: base port of the table, rig name, and node -> host for nodes on other machines.

    secure=True gives every bus an identity (Zenoh usrpwd + ACL, `teleop_app.bus.security`): the node's role and the
    rig's credentials under `credentials_home` (default ~/.config/dexgen), made on first use; with tls (the default
    when secure) every link is TLS with the role's certificate. The CLI turns both on; library callers (tests,
    benches on rigs of their own) choose."""

    rig: str = "default"
    base_port: int = DEFAULT_BASE_PORT
    hosts: dict[str, str] = field(default_factory=dict)
    secure: bool = False
    credentials_home: str | None = None
    tls: bool = True  # only with secure

    @property
    def uses_tls(self) -> bool:
        return self.secure and self.tls

    def _home(self) -> Path | None:
        return Path(self.credentials_home) if self.credentials_home else None

    def bus_for(self, node: str, role: str | None = None) -> BusConfig:
        """Bus config of a table node (listen on its port, dial the nodes before it), as `role` (default: the node's
        own) on a secure rig."""
        cfg = BusConfig.for_node(node, NODE_TABLE, base_port=self.base_port, hosts=self.hosts, rig=self.rig)
        if node in LISTEN_FIRST_NODES:
            cfg.open_delay_ms = 0
        if not self.secure:
            return cfg
        return cfg.secured(role_auth(self.rig, role or node, self._home(), tls=self.tls))

    def bus_joining(self, role: str = MONITOR) -> BusConfig:
        """Bus config of a tool outside the table (dials every table node), as `role` on a secure rig: then it holds
        only its own password, no dictionary, and listens nowhere (nobody can dial it unchecked)."""
        cfg = BusConfig.joining(NODE_TABLE, base_port=self.base_port, hosts=self.hosts, rig=self.rig)
        if not self.secure:
            return cfg
        return cfg.secured(role_auth(self.rig, role, self._home(), accept=False, tls=self.tls))


def parse_hosts(items: list[str] | None) -> dict[str, str]:
    """`node=ip` items from the command line -> {node: ip}."""
    hosts: dict[str, str] = {}
    for item in items or []:
        name, sep, ip = item.partition("=")
        if not sep or name not in NODE_TABLE or not ip:
            raise ValueError(f"--host {item!r}: expected NODE=IP with NODE in {NODE_TABLE}")
        hosts[name] = ip
    return hosts
