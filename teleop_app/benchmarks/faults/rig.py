"""The fault rig, shared by `dexgen bench faults` and tests/faults/: node processes under a Launcher (as `dexgen run`
starts them), this process's bus as the operator's glove and the consoles, what it hears (robot state, commands,
heartbeats with their reject counters), and the messages a fault sends (app/config, teleop commands)."""
from __future__ import annotations

import os
import signal
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import numpy as np

from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.glove.scripts import named_script
from teleop_app.glove.synthetic import SyntheticGloveConfig, SyntheticSource
from teleop_app.launcher import LaunchConfig, Launcher, NodeSpec
from teleop_app.nodes.lifecycle import Pacer
from teleop_app.topology import NODE_TABLE, TopologyConfig
from web.settings import ConsoleSettings

GLOVE_RATE_HZ = 60.0
STATE_DT_S = 0.01  # the robot node's state period (100 Hz)
HEARTBEAT_HZ = 2.0  # the nodes' default heartbeat rate: a counter shows within one period
COUNTER_PROMISE_MS = 2000.0 / HEARTBEAT_HZ + 200.0  # two heartbeat periods plus delivery


def config_fields(estop: bool = False, assist: bool = False, origin: str = "") -> dict[str, Any]:
    """A fault rig's app_config: the core settings only, so the robot keeps its own task."""
    return ConsoleSettings(assist=assist, guidance_strength=1.0, input_source="live",
                           estop=estop).app_config_fields(origin, extra_fields=())


class Console:
    """One console process's worth of app/config: its own publisher session (origin) and seq counter."""

    def __init__(self, bus: Bus, name: str) -> None:
        self.origin = f"{name}:{uuid.uuid4().hex[:8]}"
        self.pub = bus.publisher(keys.APP_CONFIG)
        self.estop = False
        self.assist = False
        self._republish: threading.Thread | None = None
        self._stop = threading.Event()

    def send(self, estop: bool | None = None, assist: bool | None = None, **extra: Any) -> dict[str, Any]:
        if estop is not None:
            self.estop = estop
        if assist is not None:
            self.assist = assist
        return self.pub.publish(**config_fields(self.estop, self.assist, self.origin), **extra)

    def republish(self, rate_hz: float = 1.0) -> None:
        """Send the settings again at rate_hz, as the console does, until close()."""
        def run() -> None:
            while not self._stop.wait(1.0 / rate_hz):
                self.send()
        self._republish = threading.Thread(target=run, daemon=True)
        self._republish.start()

    def close(self) -> None:
        self._stop.set()
        if self._republish is not None:
            self._republish.join(2.0)
        self.pub.close()


class Glove:
    """Synthetic operator frames at rate_hz; `pause()` stops publishing (a SIGSTOPped glove) while the script's clock
    runs on, so the hand is elsewhere when it resumes."""

    def __init__(self, bus: Bus, rate_hz: float = GLOVE_RATE_HZ) -> None:
        self._src = SyntheticSource(named_script("demo", loop=True),
                                    SyntheticGloveConfig(rate_hz=rate_hz, source="bench:faults"))
        self.pub = bus.publisher(keys.GLOVE_FRAME)
        self.rate_hz = rate_hz
        self.publishing = threading.Event()
        self.last_put_mono = 0.0
        self.last_put_t_s = 0.0  # the last frame's own time stamp (its t_s)
        self.seq = 0  # the next frame's seq (frames put by `frame()` while paused continue it)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="faults-glove", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        pacer, k = Pacer(self.rate_hz), 0
        while not self._stop.is_set():
            if self.publishing.is_set():
                msg = self.frame(k / self.rate_hz)
                self.pub.put(msg)
                self.last_put_mono, self.last_put_t_s = time.monotonic(), msg["t_s"]
            k += 1
            self._stop.wait(pacer.delay())

    def frame(self, t: float, **override: Any) -> dict[str, Any]:
        """The glove's next frame (its source, this bus's session, the next seq) with fields overridden."""
        msg = {**self._src.sample(t, seq=self.seq, t_s=time.time()).to_message(), **override}
        self.seq += 1
        return msg

    def pause(self) -> float:
        """Stop publishing; returns the monotonic time of the last frame put."""
        self.publishing.clear()
        time.sleep(2.0 / self.rate_hz)  # a frame being put right now finishes
        return self.last_put_mono

    def resume(self) -> None:
        self.publishing.set()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


class StateLog:
    """Every robot/state (and teleop/command) this process receives, with its local arrival time."""

    def __init__(self, bus: Bus) -> None:
        self._lock = threading.Lock()
        self.states: list[tuple[float, dict[str, Any]]] = []
        self.commands: list[tuple[float, dict[str, Any]]] = []
        bus.subscribe(keys.ROBOT_STATE, lambda m: self._add(self.states, m))
        bus.subscribe(keys.TELEOP_COMMAND, lambda m: self._add(self.commands, m))

    def _add(self, into: list, msg: dict[str, Any]) -> None:
        with self._lock:
            into.append((time.monotonic(), msg))

    def since(self, t: float, commands: bool = False) -> list[tuple[float, dict[str, Any]]]:
        with self._lock:
            items = list(self.commands if commands else self.states)
        return [(a, m) for a, m in items if a >= t]

    def latest(self) -> dict[str, Any] | None:
        with self._lock:
            return self.states[-1][1] if self.states else None

    def wait(self, pred: Callable[[dict[str, Any]], bool], since: float, timeout_s: float) -> float | None:
        """Arrival time of the first state since `since` for which pred holds, waiting up to timeout_s."""
        deadline = time.monotonic() + timeout_s
        while True:
            for a, m in self.since(since):
                if pred(m):
                    return a
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.005)


def is_estop(m: dict[str, Any]) -> bool:
    return m["command_source"] == "estop"


def command_fields(hand_q: np.ndarray, arm_q: np.ndarray | None = None, wrist_pos=(0.45, 0.0, 0.5),
                   wrist_quat=(1.0, 0.0, 0.0, 0.0), keypoints: np.ndarray | None = None,
                   **extra: Any) -> dict[str, Any]:
    """A teleop command's fields (glove_seq 0; keypoints zeros unless given, as the bench's rogue sources send)."""
    fields: dict[str, Any] = dict(glove_seq=0, hand_q_target=np.asarray(hand_q, float),
                                  keypoints=np.zeros((8, 3)) if keypoints is None else keypoints,
                                  wrist_pos=np.asarray(wrist_pos, float), wrist_quat=np.asarray(wrist_quat, float),
                                  **extra)
    if arm_q is not None:
        fields["arm_q_target"] = np.asarray(arm_q, float)
    return fields


def node_command(name: str, base_port: int, overrides: list[str], log_level: str = "INFO",
                 rig: str | None = None) -> list[str]:
    """`python -m teleop_app.cli node NAME` on the node table at base_port (of rig `rig` if given), each override a
    `--set`; unsecured: the rig joins with unsecured buses (tests/faults/test_bus_identity.py runs secured)."""
    cmd = [sys.executable, "-m", "teleop_app.cli", "--log-level", log_level, "node", name,
           *(["--rig", rig] if rig else []), "--base-port", str(base_port), "--insecure"]
    for item in overrides:
        cmd += ["--set", item]
    return cmd


class Rig:
    """Robot (and retargeter) processes on a rig of their own, this process's bus, consoles and the glove."""

    def __init__(self, with_arm: bool = True, retargeter: bool = True, start_timeout_s: float = 90.0,
                 headless: bool = False) -> None:
        self.with_arm = with_arm
        self.topo = TopologyConfig(rig=f"faults{os.getpid()}{uuid.uuid4().hex[:4]}",
                                   base_port=find_free_base_port(len(NODE_TABLE)))
        arm = "true" if with_arm else "false"
        # The rig's e-stop state file in a folder of its own, gone with the rig.
        self._state_dir = tempfile.TemporaryDirectory(prefix="dexgen-faults-state-")
        robot = ["world.object_name=cube_large", f"world.with_arm={arm}",
                 f"estop_state_file={os.path.join(self._state_dir.name, 'estop.json')}"]
        if headless:  # as `dexgen run --headless` starts it: no console, so no app/config to wait for
            robot.append("require_config=false")
        nodes = [NodeSpec("robot", robot)]
        if retargeter:
            nodes.append(NodeSpec("retargeter", [f"with_arm={arm}"]))
        self.launcher = Launcher(LaunchConfig(nodes=nodes, topology=self.topo, restart=True, max_restarts=20,
                                              log_level="WARNING"))
        self.launcher.start()
        self.bus = Bus(self.topo.bus_joining(), node="bench-faults")
        self.log = StateLog(self.bus)
        self.glove = Glove(self.bus)
        self.teleop = self.bus.publisher(keys.TELEOP_COMMAND)
        self._consoles: list[Console] = []
        self._supervise = threading.Event()
        self._supervisor = threading.Thread(target=self._poll, daemon=True)
        self._supervisor.start()
        t0 = time.monotonic()
        if self.log.wait(lambda m: True, t0, start_timeout_s) is None:
            self.close()
            raise RuntimeError(f"the robot published no state within {start_timeout_s:.0f} s")
        self.startup_s = time.monotonic() - t0

    def _poll(self) -> None:
        while not self._supervise.wait(0.1):
            self.launcher.poll()  # restarts a killed node, as under `dexgen run`

    def console(self, name: str = "console") -> Console:
        c = Console(self.bus, name)
        c.pub.wait_matched(5.0)
        self._consoles.append(c)
        return c

    def kill(self, node: str) -> int:
        pid = self.launcher.procs[node].pid
        os.kill(pid, signal.SIGKILL)
        return pid

    def wait_following(self, timeout_s: float = 30.0) -> bool:
        """Until the robot applies teleop (the glove chain is live)."""
        return self.log.wait(lambda m: m["command_source"] == "teleop", time.monotonic(), timeout_s) is not None

    def close(self) -> None:
        self._supervise.set()
        self._supervisor.join(2.0)
        for c in self._consoles:
            c.close()
        self.glove.close()
        self.bus.close()
        self.launcher.shutdown()
        self._state_dir.cleanup()


def first_arrival(lock: threading.Lock, arrivals: list[tuple[float, dict[str, Any]]],
                   pred: Callable[[dict[str, Any]], bool], since: float, timeout_s: float) -> float | None:
    """Arrival time of the first (arrival, message) in `arrivals` since `since` whose message pred holds for, polling
    for up to timeout_s; None if none came. `lock` is the one the subscriber appends under."""
    deadline = time.monotonic() + timeout_s
    while True:
        with lock:
            hit = next((a for a, m in arrivals if a >= since and pred(m)), None)
        if hit is not None or time.monotonic() >= deadline:
            return hit
        time.sleep(0.01)


class HealthLog:
    """Every heartbeat of one node this process receives, with its arrival time."""

    def __init__(self, bus: Bus, node: str) -> None:
        self._lock = threading.Lock()
        self.beats: list[tuple[float, dict[str, Any]]] = []
        self._sub = bus.subscribe(keys.health(node), self._add)

    def _add(self, msg: dict[str, Any]) -> None:
        with self._lock:
            self.beats.append((time.monotonic(), msg))

    def latest(self) -> dict[str, Any]:
        with self._lock:
            return self.beats[-1][1] if self.beats else {}

    def wait(self, pred: Callable[[dict[str, Any]], bool], since: float, timeout_s: float) -> float | None:
        """Arrival time of the first heartbeat since `since` for which pred holds, waiting up to timeout_s."""
        return first_arrival(self._lock, self.beats, pred, since, timeout_s)

    def close(self) -> None:
        self._sub.close()


def rejected(beat: dict[str, Any], topic: str, reason: str) -> int:
    """A heartbeat's count of `topic` messages refused for `reason`."""
    return int(((beat.get("counters") or {}).get(topic) or {}).get("rejected", {}).get(reason, 0))


class ProcessRig:
    """Node processes under a Launcher on a topology of their own (polled as `dexgen run` does) and this process's
    bus; for the faults whose node the robot rig does not run (guidance, recorder, console)."""

    def __init__(self, nodes: list[NodeSpec], max_restarts: int = 5, restart_window_s: float = 60.0) -> None:
        self.topo = TopologyConfig(rig=f"faults{os.getpid()}{uuid.uuid4().hex[:4]}",
                                   base_port=find_free_base_port(len(NODE_TABLE)))
        self.launcher = Launcher(LaunchConfig(nodes=nodes, topology=self.topo, restart=True, max_restarts=max_restarts,
                                              restart_window_s=restart_window_s, log_level="WARNING"))
        self.bus = Bus(self.topo.bus_joining(), node="bench-faults")
        self.respawned: dict[str, list[tuple[float, int]]] = {n.name: [] for n in nodes}  # (when, new pid)
        self.launcher.start()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()

    def _poll(self) -> None:
        while not self._stop.wait(0.1):
            before = {n: p.pid for n, p in self.launcher.procs.items()}
            self.launcher.poll()
            for n, p in self.launcher.procs.items():
                if before.get(n) != p.pid:
                    self.respawned[n].append((time.monotonic(), p.pid))

    def pid(self, node: str) -> int | None:
        p = self.launcher.procs.get(node)
        return None if p is None or p.poll() is not None else p.pid

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.close()
        self.launcher.shutdown()


def state_rates(states: list[dict[str, Any]], field: str) -> tuple[np.ndarray, np.ndarray]:
    """Per consecutive state pair: |Δfield| / Δsim_time, and |Δfield| per state period."""
    out, steps = [], []
    for a, b in zip(states, states[1:]):
        dt = b["sim_time_s"] - a["sim_time_s"]
        if dt <= 0:
            continue
        d = np.abs(np.asarray(b[field]) - np.asarray(a[field]))
        out.append(d / dt)
        steps.append(d * (STATE_DT_S / dt))
    return np.array(out), np.array(steps)
