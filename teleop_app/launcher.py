"""Launcher: starts nodes as separate processes over Zenoh, restarts a crashed one, shuts all down on Ctrl-C."""
from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from teleop_app.bus.security import ensure_certificates, ensure_credentials
from teleop_app.nodes.lifecycle import SUPERVISOR_ENV
from teleop_app.topology import TopologyConfig

log = logging.getLogger(__name__)


@dataclass
class NodeSpec:
    """One node process: its table name, `--set` overrides of its config, and extra overrides for a restart
    (e.g. the recorder's `append=true`: a restarted recorder continues its file instead of failing on it).
    `standby`: keep a spare process started (imported, configured with the restart overrides, off the bus) that
    takes over at once when the node crashes, instead of a fresh process that needs a second or more to start on
    a loaded machine (the recorder: a hole in the recording)."""

    name: str
    overrides: list[str] = field(default_factory=list)
    restart_overrides: list[str] = field(default_factory=list)
    standby: bool = False


@dataclass
class LaunchConfig:
    nodes: list[NodeSpec]
    topology: TopologyConfig = field(default_factory=TopologyConfig)
    restart: bool = True
    # A node that crashes more often than this within restart_window_s is given up on (a real bug, not a hiccup).
    max_restarts: int = 5
    restart_window_s: float = 60.0
    log_level: str = "INFO"
    # Each node in a session of its own: Linux's autogroup scheduler then gives every node a CPU share of its own
    # beside a browser or a busy program, instead of one share for all of them and every thread of the terminal's
    # session (`dexgen bench holds`). The nodes then end with the launcher (SUPERVISOR_ENV), not with the terminal.
    own_sessions: bool = True


class Launcher:
    """Supervises one process per NodeSpec."""

    def __init__(self, cfg: LaunchConfig) -> None:
        self.cfg = cfg
        self.procs: dict[str, subprocess.Popen] = {}
        self.standbys: dict[str, subprocess.Popen] = {}  # spare processes of NodeSpecs with standby, waiting
        self.restarts: dict[str, list[float]] = {n.name: [] for n in cfg.nodes}
        self.given_up: list[str] = []  # nodes that crashed too often and were not restarted
        self._stop = threading.Event()

    def _command(self, spec: NodeSpec, restart: bool = False) -> list[str]:
        topo = self.cfg.topology
        cmd = [sys.executable, "-m", "teleop_app.cli", "--log-level", self.cfg.log_level, "node", spec.name,
               "--rig", topo.rig, "--base-port", str(topo.base_port)]
        for node, ip in topo.hosts.items():
            cmd += ["--host", f"{node}={ip}"]
        if not topo.secure:
            cmd.append("--insecure")
        elif not topo.tls:
            cmd.append("--no-tls")
        if topo.credentials_home:
            cmd += ["--credentials", topo.credentials_home]
        for item in [*spec.overrides, *(spec.restart_overrides if restart else [])]:
            cmd += ["--set", item]
        return cmd

    def _popen(self, cmd: list[str], **kw) -> subprocess.Popen:
        env = {**os.environ, SUPERVISOR_ENV: str(os.getpid())}
        return subprocess.Popen(cmd, env=env, start_new_session=self.cfg.own_sessions, **kw)

    def _spawn(self, spec: NodeSpec, restart: bool = False) -> None:
        self.procs[spec.name] = self._popen(self._command(spec, restart))
        log.info("launcher: started %s (pid %d)", spec.name, self.procs[spec.name].pid)

    def _spawn_standby(self, spec: NodeSpec) -> None:
        if spec.standby and self.cfg.restart:
            self.standbys[spec.name] = self._popen([*self._command(spec, restart=True), "--standby"],
                                                   stdin=subprocess.PIPE)

    def _restart(self, spec: NodeSpec) -> None:
        """Hand over to the node's standby if it has a live one (then start the next), else start a new process."""
        spare = self.standbys.pop(spec.name, None)
        if spare is not None and spare.poll() is None:
            try:
                spare.stdin.write(b"go\n")
                spare.stdin.flush()
            except OSError:  # it died meanwhile: start a fresh one below
                spare = None
            else:
                self.procs[spec.name] = spare
                log.info("launcher: %s taken over by its standby (pid %d)", spec.name, spare.pid)
        if spare is None or self.procs.get(spec.name) is not spare:
            self._spawn(spec, restart=True)
        self._spawn_standby(spec)

    def _drop_standby(self, name: str) -> None:
        spare = self.standbys.pop(name, None)
        if spare is not None and spare.poll() is None:
            spare.stdin.close()  # end of input: it exits
            try:
                spare.wait(5.0)
            except subprocess.TimeoutExpired:
                spare.kill()
                spare.wait()

    def start(self) -> None:
        topo = self.cfg.topology
        if topo.secure:  # made once here, before the nodes start, rather than raced for by all of them

            home_dir = Path(topo.credentials_home) if topo.credentials_home else None
            home = (ensure_certificates if topo.tls else ensure_credentials)(topo.rig, home_dir)
            log.info("launcher: bus identity on (Zenoh usrpwd%s + ACL); rig credentials in %s",
                     " + TLS" if topo.tls else "", home)
        for spec in self.cfg.nodes:
            self._spawn(spec)
            self._spawn_standby(spec)

    def stop(self) -> None:
        self._stop.set()

    def poll(self) -> bool:
        """Restart crashed nodes; False once every node has exited for good."""
        alive = False
        now = time.monotonic()
        for spec in self.cfg.nodes:
            p = self.procs.get(spec.name)
            if p is None:
                continue
            rc = p.poll()
            if rc is None:
                alive = True
                continue
            if rc == 0 or not self.cfg.restart:
                log.info("launcher: %s exited (rc %d)", spec.name, rc)
                del self.procs[spec.name]
                self._drop_standby(spec.name)
                continue
            recent = [t for t in self.restarts[spec.name] if now - t < self.cfg.restart_window_s]
            if len(recent) >= self.cfg.max_restarts:
                log.error("launcher: %s crashed %d times in %.0f s; not restarting", spec.name, len(recent),
                          self.cfg.restart_window_s)
                del self.procs[spec.name]
                self._drop_standby(spec.name)
                self.given_up.append(spec.name)
                continue
            recent.append(now)
            self.restarts[spec.name] = recent
            log.warning("launcher: %s crashed (rc %d); restarting", spec.name, rc)
            self._restart(spec)
            alive = True
        return alive

    def shutdown(self, timeout_s: float = 5.0) -> None:
        for name in list(self.standbys):
            self._drop_standby(name)
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for name, p in self.procs.items():
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("launcher: %s did not stop in %.0f s; killing it", name, timeout_s)
                p.kill()
                p.wait()
        self.procs.clear()
        log.info("launcher: all nodes stopped")

    def run(self, duration_s: float = 0.0, on_tick=None) -> None:
        """Start all nodes and supervise until stop(), Ctrl-C, duration_s, or every node has exited."""
        start = time.monotonic()
        self.start()
        try:
            while not self._stop.is_set():
                if not self.poll():
                    break
                if duration_s and time.monotonic() - start >= duration_s:
                    break
                if on_tick is not None:
                    on_tick()
                self._stop.wait(0.2)
        finally:
            self.shutdown()
