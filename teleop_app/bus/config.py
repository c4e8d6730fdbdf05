"""The one module that owns Zenoh configuration: endpoints, mode, scouting, and the node port table that forms a mesh."""
from __future__ import annotations

import json
import re
import socket
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import zenoh

from controller.process_local import ProcessLocal

from .security import BusAuth

DEFAULT_RIG = "default"
# First port of the node port table; node i of the table listens on DEFAULT_BASE_PORT + i.
# 7447 is Zenoh's router default, so we stay clear of it.
DEFAULT_BASE_PORT = 7450
LOOPBACK = "127.0.0.1"

_ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|unixsock-stream)/.+$")
_NAME_RE = re.compile(r"^[A-Za-z0-9_\-]+$")
_MODES = ("peer", "client", "router")


@dataclass
class BusConfig:
    """Where one node listens and whom it dials; scouting is always off, so `connect` must name every peer it needs."""

    rig: str = DEFAULT_RIG
    listen: list[str] = field(default_factory=lambda: [f"tcp/{LOOPBACK}:0"])
    connect: list[str] = field(default_factory=list)
    mode: str = "peer"
    # Fast first retries: nodes of one rig start in any order and should find each other in well under a second.
    retry_init_ms: int = 50
    retry_max_ms: int = 1000
    # Identity on a secured rig (usrpwd + ACL, see security.py); None: no authentication, no ACL (tests, benches).
    auth: BusAuth | None = None
    # Zenoh's scouting/delay: how long open() waits for the peers it dials before it returns, so that what is
    # published right after reaches them. A node that only listens at first (the recorder) takes 0: a restarted
    # one is back half a second sooner.
    open_delay_ms: int = 500

    def __post_init__(self) -> None:
        if isinstance(self.auth, Mapping):  # from to_dict(), through a file or a process argument
            self.auth = BusAuth.from_dict(self.auth)
        if not _NAME_RE.match(self.rig):
            raise ValueError(f"rig name {self.rig!r} must match {_NAME_RE.pattern} (it is a key-expression segment)")
        if self.mode not in _MODES:
            raise ValueError(f"mode {self.mode!r} not in {_MODES}")
        self.listen = list(self.listen)
        self.connect = list(self.connect)
        for ep in self.listen + self.connect:
            if not isinstance(ep, str) or not _ENDPOINT_RE.match(ep):
                raise ValueError(f"endpoint {ep!r} is not '<proto>/<address>' (e.g. tcp/127.0.0.1:7450)")
        if self.retry_init_ms <= 0 or self.retry_max_ms < self.retry_init_ms:
            raise ValueError("need 0 < retry_init_ms <= retry_max_ms")
        if self.open_delay_ms < 0:
            raise ValueError("open_delay_ms must be >= 0")

    @classmethod
    def for_node(
        cls,
        name: str,
        nodes: Sequence[str],
        *,
        base_port: int = DEFAULT_BASE_PORT,
        hosts: Mapping[str, str] | None = None,
        rig: str = DEFAULT_RIG,
    ) -> BusConfig:
        """Config for node `name` of the port table `nodes`: listen on base_port + index, dial every node listed before it.

        `hosts` maps node name -> IP address for nodes on other machines (default 127.0.0.1).
        Each pair of nodes gets exactly one link, opened by the later node in the table.
        """
        _check_table(nodes, base_port)
        if name not in nodes:
            raise ValueError(f"node {name!r} is not in the port table {list(nodes)}")
        hosts = dict(hosts or {})
        i = list(nodes).index(name)
        listen = [f"tcp/{hosts.get(name, LOOPBACK)}:{base_port + i}"]
        connect = [f"tcp/{hosts.get(other, LOOPBACK)}:{base_port + j}" for j, other in enumerate(nodes[:i])]
        return cls(rig=rig, listen=listen, connect=connect)

    @classmethod
    def joining(
        cls,
        nodes: Sequence[str],
        *,
        base_port: int = DEFAULT_BASE_PORT,
        hosts: Mapping[str, str] | None = None,
        rig: str = DEFAULT_RIG,
        listen_host: str = LOOPBACK,
    ) -> BusConfig:
        """Config for a transient node outside the table (a CLI tool, a bench): ephemeral port, dials every table node."""
        _check_table(nodes, base_port)
        hosts = dict(hosts or {})
        connect = [f"tcp/{hosts.get(n, LOOPBACK)}:{base_port + j}" for j, n in enumerate(nodes)]
        return cls(rig=rig, listen=[f"tcp/{listen_host}:0"], connect=connect)

    def to_zenoh(self) -> zenoh.Config:
        """Build the zenoh.Config; every key we rely on is set explicitly rather than trusting Zenoh's defaults."""
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        # Zenoh's default scouts by multicast on every interface: off, so a rig never joins a stranger's on the LAN.
        conf.insert_json5("scouting/multicast/enabled", "false")
        # Gossip off: the mesh is exactly what `connect` says, nothing learnt second hand.
        conf.insert_json5("scouting/gossip/enabled", "false")
        retry = {"period_init_ms": self.retry_init_ms, "period_max_ms": self.retry_max_ms, "period_increase_factor": 2}
        conf.insert_json5("connect/retry", json.dumps(retry))
        conf.insert_json5("scouting/delay", json.dumps(self.open_delay_ms))
        # A peer that is not up yet must not fail our start-up (start order is free); the session keeps retrying.
        conf.insert_json5("connect/exit_on_failure", "false")
        # But a listen port we cannot bind is a configuration error: fail loudly instead of running deaf.
        conf.insert_json5("listen/exit_on_failure", "true")
        if self.auth is not None:
            for path, value in self.auth.zenoh_entries().items():
                conf.insert_json5(path, value)
        return conf

    @property
    def role(self) -> str | None:
        """The authenticated role this config opens a session as (None on an unsecured bus)."""
        return None if self.auth is None else self.auth.user

    def secured(self, auth: BusAuth) -> BusConfig:
        """This config with `auth`; a program without a dictionary cannot check peers, so it listens nowhere (it
        dials every table node itself). With auth.tls the endpoints are TLS ones."""
        listen = list(self.listen) if auth.dictionary_file else []
        connect = list(self.connect)
        if auth.tls is not None:  # every link over TLS: tcp/<addr> -> tls/<addr>
            listen, connect = ([_over_tls(e) for e in eps] for eps in (listen, connect))
        return BusConfig(rig=self.rig, listen=listen, connect=connect, mode=self.mode,
                         retry_init_ms=self.retry_init_ms, retry_max_ms=self.retry_max_ms, auth=auth,
                         open_delay_ms=self.open_delay_ms)

    def to_dict(self) -> dict[str, object]:
        return {
            "rig": self.rig, "listen": list(self.listen), "connect": list(self.connect), "mode": self.mode,
            "retry_init_ms": self.retry_init_ms, "retry_max_ms": self.retry_max_ms,
            "auth": None if self.auth is None else self.auth.to_dict(),
            "open_delay_ms": self.open_delay_ms,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> BusConfig:
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown bus config keys: {sorted(unknown)}")
        return cls(**d)  # type: ignore[arg-type]


def _over_tls(endpoint: str) -> str:
    return "tls/" + endpoint[len("tcp/"):] if endpoint.startswith("tcp/") else endpoint


def _check_table(nodes: Sequence[str], base_port: int) -> None:
    if len(set(nodes)) != len(nodes) or not nodes:
        raise ValueError(f"port table must be a non-empty list of distinct names, got {list(nodes)}")
    for n in nodes:
        if not _NAME_RE.match(n):
            raise ValueError(f"node name {n!r} must match {_NAME_RE.pattern}")
    if not (1024 <= base_port and base_port + len(nodes) - 1 <= 65535):
        raise ValueError(f"ports {base_port}..{base_port + len(nodes) - 1} out of range")


_ZENOH_LOG: ProcessLocal[None] = ProcessLocal("Zenoh's log")  # started once per process


def open_session(cfg: BusConfig) -> zenoh.Session:
    """Open a Zenoh session for `cfg`; returns before the peers are reachable (they are dialled in the background).

    With RUST_LOG set, Zenoh's own log goes to stdout: that is where its refusals are written (docs/bus.md, "Identity
    on the bus"), since zenoh-python exposes no counter of them."""
    start_zenoh_log()
    return zenoh.open(cfg.to_zenoh())


def start_zenoh_log() -> None:
    """Start Zenoh's own log from RUST_LOG, once per process (later RUST_LOG changes have no effect)."""
    _ZENOH_LOG.get(None, zenoh.try_init_log_from_env)


def find_free_base_port(n: int, host: str = LOOPBACK, lo: int = 20000, hi: int = 60000, tries: int = 200) -> int:
    """A base port with n consecutive free TCP ports on host (for tests and benches that must not collide)."""
    import random

    rng = random.Random()
    for _ in range(tries):
        base = rng.randrange(lo, hi - n)
        socks: list[socket.socket] = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                socks.append(s)
                s.bind((host, p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {n} consecutive free ports found on {host}")
