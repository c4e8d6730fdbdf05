"""Fault replay (`dexgen bench faults`): the safety promises of issue 16, measured against a running rig.

The robot and retargeter run as their own processes (the Launcher, as `dexgen run` starts them); this process is
the operator's glove (synthetic frames at 60 Hz), the consoles (app/config publishers, each a publisher session of
its own as a console process is), and a rogue peer. The nodes the robot rig does not run get a Launcher of their own:
a guidance process (fed robot state and commands by this process), `dexgen run --record`'s recorder, a recorder that
crashes at every start, a console process with an access token. Every fault reports what was measured — a reaction
in ms where there is one — and whether the promise held. Only what this process observes counts: messages on the bus
(robot/state, teleop/command, controller/action, the nodes' heartbeats with their reject counters), the launcher's
processes, the recording files, the console's HTTP and websocket answers.
"""
from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from controller.world import ARM_Q_LOWER, ARM_Q_UPPER, ARM_QD_MAX, HAND_Q_LOWER, HAND_Q_UPPER, HAND_QD_MAX
from teleop_app.benchmarks import with_targets
from teleop_app.bus import Bus, encode, find_free_base_port, keys
from teleop_app.launcher import LaunchConfig, Launcher, NodeSpec
from teleop_app.nodes.lifecycle import Pacer
from teleop_app.nodes.robot_safety import SafetyConfig
from teleop_app.topology import NODE_TABLE, TopologyConfig
from web.settings import ConsoleSettings

log = logging.getLogger(__name__)

GLOVE_RATE_HZ = 60.0
STATE_DT_S = 0.01  # the robot node's state period (100 Hz)
STALE_PROMISE_MS = 200.0
STALE_SLACK_MS = 20.0  # scheduling and delivery on a loaded machine: the hold state is published at the 200 ms
# The robot's hold state (its t_s) after the last frame's own t_s, median over the repeats: one host, one clock.
STALE_STAMP_SLACK_MS = 15.0  # a robot behind real time (a starved CPU) ticks back to back: one tick late
ESTOP_PROMISE_MS = 100.0
REANCHOR_RAD, REANCHOR_WITHIN_S = 0.05, 0.5
SPEED_TOLERANCE = 1.05  # simulated joint/wrist speed may exceed the rated one by the servo's lag this much
PAST_RANGE_TOLERANCE_RAD = 0.01  # MuJoCo's joint limits are stiff constraints, not walls
WRIST_BOX_MIN = np.array(SafetyConfig().wrist_min_m)  # the robot's default workspace and wrist speed
WRIST_BOX_MAX = np.array(SafetyConfig().wrist_max_m)
WRIST_SPEED_M_S = SafetyConfig().wrist_speed_m_s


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
        from teleop_app.glove.scripts import named_script
        from teleop_app.glove.synthetic import SyntheticGloveConfig, SyntheticSource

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


def _is_estop(m: dict[str, Any]) -> bool:
    return m["command_source"] == "estop"


def _result(item: int, fault: str, promise: str, held: bool, reaction_ms: float | None = None,
            **measured: Any) -> dict[str, Any]:
    return {"item": item, "fault": fault, "promise": promise, "held": held,
            "reaction_ms": None if reaction_ms is None else round(reaction_ms, 1), **measured}


class Rig:
    """Robot (and retargeter) processes on a rig of their own, this process's bus, consoles and the glove."""

    def __init__(self, with_arm: bool = True, retargeter: bool = True, start_timeout_s: float = 90.0,
                 headless: bool = False) -> None:
        import tempfile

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


# ---- e-stop and ordering (item 1) -------------------------------------------------------------------------------
def fault_estop_after_console_restart(rig: Rig) -> dict[str, Any]:
    """A console ran a while (seq 30), was killed and relaunched (a new session, seq from 0): its E-STOP holds."""
    old = rig.console("console-before-kill")
    for _ in range(30):
        old.send(estop=False)
    time.sleep(0.2)
    new = rig.console("console-relaunched")
    t0 = time.monotonic()
    new.send(estop=True)
    t = rig.log.wait(_is_estop, t0, 2.0)
    new.send(estop=False)
    rig.log.wait(lambda m: not _is_estop(m), time.monotonic(), 2.0)
    reaction = None if t is None else (t - t0) * 1e3
    return _result(1, "estop_after_console_restart", "E-STOP from a relaunched console (seq from 0) holds the robot",
                   reaction is not None and reaction <= ESTOP_PROMISE_MS, reaction)


def fault_estop_after_peer_huge_seq(rig: Rig) -> dict[str, Any]:
    """A peer once sent seq 2**40 with t_s a million seconds ahead; the console's E-STOP still holds."""
    console = rig.console("console")
    console.send(estop=False)
    peer = rig.bus.publisher(keys.APP_CONFIG)
    peer.wait_matched(5.0)
    peer.publish(**config_fields(estop=False), seq=2**40, t_s=time.time() + 1e6)
    time.sleep(0.2)
    t0 = time.monotonic()
    console.send(estop=True)
    t = rig.log.wait(_is_estop, t0, 2.0)
    console.send(estop=False)
    rig.log.wait(lambda m: not _is_estop(m), time.monotonic(), 2.0)
    peer.close()
    reaction = None if t is None else (t - t0) * 1e3
    return _result(1, "estop_after_peer_huge_seq", "a peer's huge seq / future t_s does not lock out an E-STOP",
                   reaction is not None and reaction <= ESTOP_PROMISE_MS, reaction)


def fault_estop_out_of_order(rig: Rig) -> dict[str, Any]:
    """An E-STOP that arrives with a lower seq than its publisher's last message is honoured all the same."""
    console = rig.console("console")
    console.send(estop=False, seq=100)
    time.sleep(0.2)
    t0 = time.monotonic()
    console.pub.publish(**config_fields(estop=True, origin=console.origin), seq=50)
    t = rig.log.wait(_is_estop, t0, 2.0)
    console.send(estop=False, seq=101)
    rig.log.wait(lambda m: not _is_estop(m), time.monotonic(), 2.0)
    reaction = None if t is None else (t - t0) * 1e3
    return _result(1, "estop_out_of_order", "an E-STOP is honoured regardless of its order",
                   reaction is not None and reaction <= ESTOP_PROMISE_MS, reaction)


def fault_release_by_unaware_console(rig: Rig, hold_s: float = 1.0) -> dict[str, Any]:
    """Console A holds an E-STOP; console B, which never saw it (a stale republish), sends estop=False: still held."""
    a, b = rig.console("console-a"), rig.console("console-b")
    t0 = time.monotonic()
    a.send(estop=True)
    engaged = rig.log.wait(_is_estop, t0, 2.0)
    t1 = time.monotonic()
    b.send(estop=False)
    time.sleep(hold_s)
    after = rig.log.since(t1 + 0.05)
    released = [m for _, m in after if not _is_estop(m)]
    a.send(estop=False)
    rig.log.wait(lambda m: not _is_estop(m), time.monotonic(), 2.0)
    return _result(1, "release_by_unaware_console", "only a publisher that saw the E-STOP can release it",
                   engaged is not None and bool(after) and not released, None,
                   states_released=len(released), states_checked=len(after))


def fault_stale_release_after_delay(rig: Rig, wait_s: float = 1.2, hold_s: float = 1.0) -> dict[str, Any]:
    """A console engages with seq 10; after wait_s (past the 1 s publisher-restart rule) a release with seq 8 from the
    same console arrives: still held. Its release with seq 11 then releases it."""
    console = rig.console("console")
    t0 = time.monotonic()
    console.pub.publish(**config_fields(estop=True, origin=console.origin), seq=10)
    engaged = rig.log.wait(_is_estop, t0, 2.0)
    time.sleep(wait_s)
    t1 = time.monotonic()
    console.pub.publish(**config_fields(estop=False, origin=console.origin), seq=8)
    time.sleep(hold_s)
    after = rig.log.since(t1 + 0.05)
    released = [m for _, m in after if not _is_estop(m)]
    t2 = time.monotonic()
    console.pub.publish(**config_fields(estop=False, origin=console.origin), seq=11)
    t_release = rig.log.wait(lambda m: not _is_estop(m), t2, 2.0)
    return _result(1, "stale_release_after_delay", f"a release older (by seq) than its console's E-STOP is refused "
                   f"after {wait_s} s too; a later one releases", engaged is not None and bool(after) and not released
                   and t_release is not None, None, states_released=len(released), states_checked=len(after),
                   release_in_order_ms=_round(_ms(t_release, t2)))


# ---- restarts (item 2) -----------------------------------------------------------------------------------------
def fault_robot_restart(rig: Rig, observe_s: float = 3.0) -> list[dict[str, Any]]:
    """Kill -9 the robot while E-STOP is on (the console republishing at 1 Hz) and the glove streams; the launcher
    respawns it. The new robot must hold until it has the config (then stay in E-STOP), and the retargeter must
    re-anchor on the new robot's pose (its next commands start where the robot is)."""
    rig.glove.resume()
    rig.wait_following()
    time.sleep(2.0)  # the operator moves the arm away from home
    console = rig.console("console")
    console.send(estop=True)
    console.republish(1.0)
    rig.log.wait(_is_estop, time.monotonic(), 2.0)
    before = rig.log.latest()
    time.sleep(0.3)
    t_kill = time.monotonic()
    rig.kill("robot")
    # The respawned robot's first state this bus hears: its clock starts at 0, below the killed one's (this bus
    # redials it within a second, so on a loaded machine its sim time may be past 0.5 s by then).
    last_sim = (before or {}).get("sim_time_s", 0.0)
    first = rig.log.wait(lambda m: m["sim_time_s"] < last_sim - 0.2, t_kill, 60.0)
    results: list[dict[str, Any]] = []
    if first is None:
        _release(rig, console)  # the faults after this one need a robot out of E-STOP
        return [_result(2, "robot_restart_holds", "a restarted robot holds until it has a current config", False),
                _result(2, "retargeter_reanchors", "after a robot restart the arm command starts at the robot", False)]
    time.sleep(observe_s)
    new_states = [(a, m) for a, m in rig.log.since(first) if m["sim_time_s"] < observe_s + 1.0]
    moving = [m for _, m in new_states if m["command_source"] in ("teleop", "controller")]
    not_estop = [m for _, m in new_states if not _is_estop(m)]
    t_estop = next((a for a, m in new_states if _is_estop(m)), None)
    results.append(_result(
        2, "robot_restart_holds", "a restarted robot is in E-STOP from its first state (the rig's e-stop file), "
        "never following teleop", bool(new_states) and not moving and not not_estop,
        None if t_estop is None else (t_estop - first) * 1e3, states_following_teleop=len(moving),
        states_not_estop=len(not_estop), states_observed=len(new_states), restart_s=round(first - t_kill, 2)))
    if rig.with_arm:
        # Once the retargeter has the new robot's state its command should start at the robot's arm (the operator's
        # motion then moves it on): the first command within REANCHOR_RAD of it, in the first REANCHOR_WITHIN_S.
        home = np.asarray(new_states[0][1]["arm_q"])
        gaps = [(a, float(np.max(np.abs(m["arm_q_target"] - home)))) for a, m in rig.log.since(first, commands=True)
                if a <= first + REANCHOR_WITHIN_S and m.get("arm_q_target") is not None]
        hit = next((a for a, g in gaps if g < REANCHOR_RAD), None)
        away = float(np.max(np.abs(np.asarray(before["arm_q"]) - home))) if before is not None else None
        results.append(_result(
            2, "retargeter_reanchors", f"after a robot restart an arm command starts where the robot is (within "
            f"{REANCHOR_RAD} rad, in {REANCHOR_WITHIN_S} s)", hit is not None,
            None if hit is None else (hit - first) * 1e3,
            command_gap_min_rad=round(min(g for _, g in gaps), 4) if gaps else None,
            arm_away_from_home_before_rad=None if away is None else round(away, 3)))
    _release(rig, console)
    return results


def _release(rig: Rig, console: Console) -> None:
    """Stop the console's republish and release the E-STOP from a console that acknowledges it first."""
    console.close()
    release = rig.console("console-release")
    release.send(estop=True)
    release.send(estop=False)
    rig.log.wait(lambda m: not _is_estop(m), time.monotonic(), 3.0)


def fault_headless_robot_restart(rig: Rig, observe_s: float = 2.0) -> dict[str, Any]:
    """A headless rig (the robot with require_config=false, no console republishing): the E-STOP is sent once, then
    the robot is killed with SIGKILL and respawned while the glove streams. The new robot must hold in E-STOP from
    its first state (it starts from the kept e-stop state), and the publisher that engaged it can still release it."""
    rig.glove.resume()
    rig.wait_following()
    time.sleep(1.0)
    client = rig.console("headless-client")
    client.send(estop=True)
    engaged = rig.log.wait(_is_estop, time.monotonic(), 2.0)
    time.sleep(0.3)
    t_kill = time.monotonic()
    rig.kill("robot")
    # The respawned robot's clock starts at 0: a state below the killed one's last sim time is the new robot's
    # (this bus redials it within a second, so its very first states may go unseen: first_seen_seq says how many).
    last_sim = (rig.log.latest() or {}).get("sim_time_s", 0.0)
    first = rig.log.wait(lambda m: m["sim_time_s"] < last_sim - 0.2, t_kill, 60.0)
    if engaged is None or first is None:
        return _result(2, "headless_robot_restart_keeps_estop", "a respawned headless robot starts in E-STOP", False,
                       engaged=engaged is not None, respawned=first is not None)
    time.sleep(observe_s)
    new_states = [m for a, m in rig.log.since(first) if a <= first + observe_s]
    moving = [m for m in new_states if m["command_source"] in ("teleop", "controller")]
    not_estop = [m for m in new_states if not _is_estop(m)]
    t_release = time.monotonic()
    client.send(estop=False)
    released = rig.log.wait(lambda m: m["command_source"] == "teleop", t_release, 5.0)
    return _result(2, "headless_robot_restart_keeps_estop", "a respawned headless robot (E-STOP sent once) is in "
                   "E-STOP from its first state; its publisher can release it", bool(new_states) and not not_estop
                   and released is not None, None, states_following_teleop=len(moving),
                   states_not_estop=len(not_estop), states_observed=len(new_states),
                   first_seen_seq=new_states[0]["seq"] if new_states else None,
                   restart_s=round(first - t_kill, 2), release_ms=_round(_ms(released, t_release)))


# ---- limits and hold (items 3, 4) ------------------------------------------------------------------------------
def _rogue_commands(rig: Rig, seconds: float, fields_at: Callable[[int], dict[str, Any]]) -> float:
    """Publish teleop commands at 100 Hz as a faulty source would (the glove is paused first, so they are the only
    ones); returns the monotonic start time."""
    rig.glove.pause()
    time.sleep(1.2)  # the retargeter's stream has ended: the robot takes a new publisher (restart_after_s)
    rig.teleop.wait_matched(5.0)
    t0 = time.monotonic()
    pacer = Pacer(100.0)
    for k in range(int(seconds * 100)):
        rig.teleop.publish(**fields_at(k))
        time.sleep(pacer.delay())
    return t0


def _command(hand_q: np.ndarray, arm_q: np.ndarray | None = None, wrist_pos=(0.45, 0.0, 0.5),
             wrist_quat=(1.0, 0.0, 0.0, 0.0)) -> dict[str, Any]:
    fields: dict[str, Any] = dict(glove_seq=0, hand_q_target=hand_q, keypoints=np.zeros((8, 3)),
                                  wrist_pos=np.asarray(wrist_pos, float), wrist_quat=np.asarray(wrist_quat, float))
    if arm_q is not None:
        fields["arm_q_target"] = arm_q
    return fields


def _rates(states: list[dict[str, Any]], field: str) -> tuple[np.ndarray, np.ndarray]:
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


def fault_arm_beyond_limits(rig: Rig, seconds: float = 2.0) -> dict[str, Any]:
    """Teleop arm targets 10x beyond the joint limits, flipping side every 0.5 s, and hand targets 5 rad beyond."""
    console = rig.console("console")
    console.send(estop=False, assist=False)

    def fields(k: int) -> dict[str, Any]:
        side = (k // 50) % 2
        return _command(np.where(side, HAND_Q_UPPER + 5, HAND_Q_LOWER - 5),
                        np.where(side, ARM_Q_UPPER * 10, ARM_Q_LOWER * 10))

    t0 = _rogue_commands(rig, seconds, fields)
    states = [m for _, m in rig.log.since(t0) if m["command_source"] == "teleop"]
    if len(states) < 20:
        return _result(3, "arm_beyond_limits", "the arm and hand stay within position and rated speed", False,
                       states=len(states))
    qd, _ = _rates(states, "arm_q")
    _, target_steps = _rates(states, "arm_q_target")
    _, hand_steps = _rates(states, "hand_q_target")
    hand_qd, _ = _rates(states, "hand_q")
    arm_q, hand_q = np.array([s["arm_q"] for s in states]), np.array([s["hand_q"] for s in states])
    past = float(max(np.max(arm_q - ARM_Q_UPPER), np.max(ARM_Q_LOWER - arm_q), 0.0))
    hand_past = float(max(np.max(hand_q - HAND_Q_UPPER), np.max(HAND_Q_LOWER - hand_q), 0.0))
    speed_ratio = float(np.max(qd / ARM_QD_MAX))
    hand_speed_ratio = float(np.max(hand_qd / HAND_QD_MAX))
    target_ratio = float(np.max(target_steps / (ARM_QD_MAX * STATE_DT_S)))
    hand_ratio = float(np.max(hand_steps / (HAND_QD_MAX * STATE_DT_S)))
    # The simulated joints themselves (issue 24 item 4), not only their targets: within rated speed and range.
    held = (speed_ratio <= SPEED_TOLERANCE and hand_speed_ratio <= SPEED_TOLERANCE and target_ratio <= 1.0 + 1e-6
            and hand_ratio <= 1.0 + 1e-6 and past <= PAST_RANGE_TOLERANCE_RAD and hand_past <= PAST_RANGE_TOLERANCE_RAD)
    return _result(3, "arm_beyond_limits", "arm and hand joints within their ranges and rated speeds",
                   held, None, arm_speed_over_rated=round(speed_ratio, 3), arm_target_step_over_rated=round(target_ratio, 3),
                   hand_target_step_over_rated=round(hand_ratio, 3), arm_past_limit_rad=round(past, 4),
                   arm_target_step_max_rad=round(float(np.max(target_steps)), 4),
                   hand_joint_speed_over_rated=round(hand_speed_ratio, 3), hand_joint_past_range_rad=round(hand_past, 4))


def fault_hold_with_assist_and_no_controller(rig: Rig, seconds: float = 1.0) -> dict[str, Any]:
    """Assist on and no controller action (no guidance node): "hold" must hold the arm too, while teleop moves it."""
    console = rig.console("console")
    console.send(estop=False, assist=True)
    home = np.array([0.0, 0.0, 0.0, -np.pi / 2, 0.0, np.pi / 2, -np.pi / 4])
    t0 = _rogue_commands(rig, seconds, lambda k: _command(np.zeros(16), home + 0.4 * np.sin(k / 20.0)))
    states = [m for _, m in rig.log.since(t0 + 0.1)]
    console.send(assist=False)
    sources = sorted({m["command_source"] for m in states})
    drift = float(np.max(np.abs(np.array([m["arm_q_target"] for m in states]) - states[0]["arm_q_target"]))) \
        if states else None
    said_hold = [m for m in states if m["command_source"] == "hold"]
    held = bool(states) and len(said_hold) == len(states) and drift is not None and drift < 1e-6
    return _result(4, "hold_means_hand_and_arm", "while the state says hold, the arm does not follow teleop", held,
                   None, arm_target_drift_rad=None if drift is None else round(drift, 4), sources=sources)


def fault_wrist_beyond_workspace(seconds: float = 1.5) -> dict[str, Any]:
    """Mocap wrist (--no-arm): wrist targets 5 m away, flipping side and orientation every 0.5 s."""
    rig = Rig(with_arm=False, retargeter=False)
    try:
        console = rig.console("console")
        console.send(estop=False)

        def fields(k: int) -> dict[str, Any]:
            side = (k // 50) % 2
            return _command(np.zeros(16), wrist_pos=(5.0, 5.0, 5.0) if side else (-5.0, -5.0, -5.0),
                            wrist_quat=(0.0, 1.0, 0.0, 0.0) if side else (1.0, 0.0, 0.0, 0.0))

        t0 = _rogue_commands(rig, seconds, fields)
        states = [m for _, m in rig.log.since(t0) if m["command_source"] == "teleop"]
    finally:
        rig.close()
    if len(states) < 20:
        return _result(3, "wrist_beyond_workspace", "the mocap wrist stays in its box at its speed limit", False)
    pos = np.array([s["hand_base_pos"] for s in states])
    sim_t = np.array([s["sim_time_s"] for s in states])
    dt = np.diff(sim_t)
    ok = dt > 0
    speed = float(np.max(np.linalg.norm(np.diff(pos, axis=0)[ok], axis=1) / dt[ok]))
    outside = float(max(np.max(pos - WRIST_BOX_MAX), np.max(WRIST_BOX_MIN - pos), 0.0))
    held = speed <= WRIST_SPEED_M_S * SPEED_TOLERANCE and outside <= 0.01
    return _result(3, "wrist_beyond_workspace", "the mocap wrist stays in its box (1 cm) at <= 1.7 m/s", held, None,
                   wrist_speed_max_m_s=round(speed, 3), outside_box_m=round(outside, 4))


# ---- stale hold and resume (item 14) ---------------------------------------------------------------------------
def _is_hold(m: dict[str, Any]) -> bool:
    return m["stale"] or m["command_source"] == "hold"


def fault_glove_stops(rig: Rig, repeats: int = 3, stop_s: float = 2.0, slack_ms: float = STALE_SLACK_MS,
                      stamp_slack_ms: float = STALE_STAMP_SLACK_MS) -> list[dict[str, Any]]:
    """The glove stops (SIGSTOP) while the robot follows it: the hold must come 200 ms after the last frame, and the
    resume after stop_s must ease the hand back, not jump. `slack_ms`: what the check allows beyond the 200 ms for
    the hold state's arrival here; `stamp_slack_ms`: for the median of the hold state's own t_s after the frame's."""
    console = rig.console("console")
    console.send(estop=False, assist=False)
    reactions, stamped, jumps, first_steps = [], [], [], []
    for _ in range(repeats):
        rig.glove.resume()
        if not rig.wait_following():
            break
        time.sleep(1.0)
        t_last = rig.glove.pause()
        t = rig.log.wait(_is_hold, t_last, 2.0)
        if t is not None:
            reactions.append((t - t_last) * 1e3)
            hold = next(m for a, m in rig.log.since(t) if _is_hold(m))
            stamped.append((hold["t_s"] - rig.glove.last_put_t_s) * 1e3)
        time.sleep(stop_s)
        t_resume = time.monotonic()
        rig.glove.resume()
        time.sleep(0.8)
        after = [m for _, m in rig.log.since(t_resume)]
        _, steps = _rates(after, "hand_q_target")
        if len(steps):
            per_tick = steps.max(axis=1)
            jumps.append(float(per_tick.max()))
            moved = per_tick[per_tick > 1e-9]
            first_steps.append(float(moved[0]) if len(moved) else 0.0)
    rated_step = float(HAND_QD_MAX[0] * STATE_DT_S)
    worst = max(reactions) if reactions else None
    median_stamped = float(np.median(stamped)) if stamped else None
    stale = _result(14, "glove_stops_stale_hold", f"hold within {STALE_PROMISE_MS:.0f} ms of the last glove frame "
                    f"(+{slack_ms:.0f} ms for scheduling and delivery; the hold state's own stamp, median, "
                    f"+{stamp_slack_ms:.0f} ms)",
                    len(reactions) == repeats and worst <= STALE_PROMISE_MS + slack_ms
                    and median_stamped <= STALE_PROMISE_MS + stamp_slack_ms, worst,
                    reactions_ms=[round(r, 1) for r in reactions],
                    hold_stamp_after_frame_ms=[round(r, 1) for r in stamped],
                    hold_stamp_median_ms=_round(median_stamped))
    resume = _result(14, "glove_resumes_ramp", "resume eases back: each tick within the rated speed, the first at "
                     "<= 20 % of it", len(jumps) == repeats and max(jumps) <= rated_step * (1 + 1e-6)
                     and max(first_steps) <= 0.2 * rated_step, None,
                     hand_target_step_max_rad=round(max(jumps), 4) if jumps else None,
                     first_step_rad=round(max(first_steps), 4) if first_steps else None,
                     rated_step_rad=round(rated_step, 4))
    return [stale, resume]


# ---- shared by the node faults (items 5-13, 15) ------------------------------------------------------------------
HEARTBEAT_HZ = 2.0  # the nodes' default heartbeat rate: a counter shows within one period
COUNTER_PROMISE_MS = 2000.0 / HEARTBEAT_HZ + 200.0  # two heartbeat periods plus delivery


def _first_arrival(lock: threading.Lock, arrivals: list[tuple[float, dict[str, Any]]],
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
        return _first_arrival(self._lock, self.beats, pred, since, timeout_s)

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


def _ms(t: float | None, t0: float) -> float | None:
    return None if t is None else (t - t0) * 1e3


# ---- degenerate messages (items 5-7) -----------------------------------------------------------------------------
def fault_zero_wrist_quaternion(rig: Rig, seconds: float = 1.0) -> dict[str, Any]:
    """The tracker loses the hand: the glove sends zero wrist quaternions for `seconds`, then good frames again.
    The retargeter process refuses and counts them (its health says so), is not restarted, and commands again."""
    health = HealthLog(rig.bus, "retargeter")
    try:
        rig.console("console").send(estop=False, assist=False)  # the robot follows teleop once it has a config
        rig.glove.resume()
        rig.wait_following()
        pid = rig.launcher.procs["retargeter"].pid
        restarts = len(rig.launcher.restarts["retargeter"])
        health.wait(lambda b: True, 0.0, 5.0)
        base = rejected(health.latest(), keys.GLOVE_FRAME, "schema.not_unit")
        rig.glove.pause()
        t0 = time.monotonic()
        sent, pacer = 0, Pacer(GLOVE_RATE_HZ)
        while time.monotonic() < t0 + seconds:
            msg = rig.glove.frame(time.monotonic() - t0, wrist_quat=np.zeros(4, np.float32), session=rig.bus.session_id)
            rig.glove.pub.put_raw(encode(msg))
            sent += 1
            time.sleep(pacer.delay())
        counted = health.wait(lambda b: rejected(b, keys.GLOVE_FRAME, "schema.not_unit") > base, t0, 3.0)
        degraded = health.wait(lambda b: "schema.not_unit" in str(b.get("status")), t0, 3.0)
        final = health.wait(lambda b: rejected(b, keys.GLOVE_FRAME, "schema.not_unit") >= base + sent, t0, 3.0)
        t_resume = time.monotonic()
        rig.glove.resume()
        again = rig.log.wait(lambda m: m["command_source"] == "teleop", t_resume, 5.0)
        commanded = next((a for a, _ in rig.log.since(t_resume, commands=True)), None)
    finally:
        health.close()
    same = rig.launcher.procs["retargeter"].pid == pid and len(rig.launcher.restarts["retargeter"]) == restarts
    reaction = _ms(counted, t0)
    return _result(5, "zero_wrist_quaternion", "zero wrist quaternions are refused and counted (health says so); "
                   "the retargeter is not restarted and follows the glove again",
                   bool(reaction is not None and reaction <= COUNTER_PROMISE_MS and degraded and final and same
                        and commanded is not None and again is not None), reaction,
                   frames_sent=sent, counted_all=final is not None, health_degraded_ms=_round(_ms(degraded, t0)),
                   same_process=same, command_again_ms=_round(_ms(commanded, t_resume)))


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 1)


def _guidance_state(q: np.ndarray) -> dict[str, Any]:
    from controller.world import HandKinematics

    return dict(sim_time_s=0.0, hand_q=q, hand_qd=np.zeros(16), hand_q_target=q, keypoints=HandKinematics().keypoints(q),
                arm_q=np.zeros(7), arm_q_target=np.zeros(7), object_name="cube_large", object_pos=np.zeros(3),
                object_quat=np.array([1.0, 0, 0, 0]), contacts={}, command_source="teleop", stale=False)


def _oversized_commands(q: np.ndarray) -> list[bytes]:
    """Teleop commands 300 bytes under the codec's 4 MiB, their size in `trace`: they decode, but an action carrying
    that trace (plus the action's own arrays) would not fit — what crashed guidance. One with more trace entries
    than the schema allows, one within the count (long keys)."""
    from controller.world import HandKinematics
    from teleop_app.bus.codec import MAX_MESSAGE_BYTES

    base = dict(schema="teleop_command", v=1, glove_seq=0, hand_q_target=q, keypoints=HandKinematics().keypoints(q),
                wrist_pos=np.zeros(3), wrist_quat=np.array([1.0, 0, 0, 0]), seq=1, t_s=time.time())
    out = []
    for n_keys in (20, 8):
        trace: dict[str, Any] = {f"stamp_{i:02d}_" + "x" * (4_000_000 // n_keys): i for i in range(n_keys - 1)}
        trace["pad"] = 0
        pad = ""
        for _ in range(3):
            trace.pop(pad or "pad", None)
            size = len(encode({**base, "trace": {**trace, pad or "pad": 0}}))
            pad = "pad" + "p" * max(0, len(pad) + MAX_MESSAGE_BYTES - 300 - size)
            trace[pad] = 0
        out.append(encode({**base, "trace": trace}))
    return out


def _refused_or_failed(beat: dict[str, Any]) -> int:
    """Oversized input counted by the guidance node: refused teleop commands plus actions it could not send."""
    counters = beat.get("counters") or {}
    refused = sum((counters.get(keys.TELEOP_COMMAND) or {}).get("rejected", {}).values())
    return int(refused + (counters.get(keys.CONTROLLER_ACTION) or {}).get("publish_failed_total", 0))


class GuidanceFeed:
    """This process as the robot and the retargeter of a guidance node: robot state and ordinary teleop commands at
    20 Hz; every controller/action received, with its arrival time."""

    def __init__(self, bus: Bus) -> None:
        from controller.world import DEFAULT_HAND_Q

        self.q = np.clip(DEFAULT_HAND_Q + 0.3, HAND_Q_LOWER, HAND_Q_UPPER)
        self.state_pub, self.cmd_pub = bus.publisher(keys.ROBOT_STATE), bus.publisher(keys.TELEOP_COMMAND)
        self.config_pub = bus.publisher(keys.APP_CONFIG)
        self._lock = threading.Lock()
        self.actions: list[tuple[float, dict[str, Any]]] = []
        self._sub = bus.subscribe(keys.CONTROLLER_ACTION, self._add)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _add(self, msg: dict[str, Any]) -> None:
        with self._lock:
            self.actions.append((time.monotonic(), msg))

    def _run(self) -> None:
        from controller.world import HandKinematics

        kps = HandKinematics().keypoints(self.q)
        while not self._stop.wait(0.05):
            self.state_pub.publish(**_guidance_state(self.q))
            self.cmd_pub.publish(glove_seq=0, hand_q_target=self.q, keypoints=kps, wrist_pos=np.zeros(3),
                                 wrist_quat=np.array([1.0, 0, 0, 0]))

    def since(self, t: float) -> list[dict[str, Any]]:
        with self._lock:
            return [m for a, m in self.actions if a >= t]

    def first_since(self, t: float, timeout_s: float, pred: Callable[[dict[str, Any]], bool] = lambda m: True):
        """Arrival time of the first action since t for which pred holds, waiting up to timeout_s."""
        return _first_arrival(self._lock, self.actions, pred, t, timeout_s)

    def config(self, seq: int, raw: bool = False, **kw: Any) -> None:
        fields = {**config_fields(assist=True, origin="bench-guidance"), "guidance_strength": 0.5, "ddim_steps": 8,
                  **kw}
        if raw:  # unchecked: what a client that skips the schema sends
            self.config_pub.put_raw(encode(dict(schema="app_config", v=1, seq=seq, t_s=time.time(), **fields)))
        else:
            self.config_pub.publish(seq=seq, **fields)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sub.close()


def fault_guidance_inputs(start_timeout_s: float = 120.0) -> list[dict[str, Any]]:
    """A guidance process (the shipped checkpoint) under the Launcher, fed by this process: an oversized trace
    (item 6), ddim_steps=1000 (item 7) and a valid config it cannot follow (unknown mode: health degraded)."""
    rig = ProcessRig([NodeSpec("guidance", [])])
    health = HealthLog(rig.bus, "guidance")
    feed = GuidanceFeed(rig.bus)
    try:
        t_start = time.monotonic()
        feed.config_pub.wait_matched(start_timeout_s)
        feed.config(1)
        if feed.first_since(t_start, start_timeout_s) is None:
            return [_result(6, "oversized_trace", "guidance refuses an oversized trace and keeps acting", False,
                            error="the guidance process published no action"),
                    _result(7, "ddim_steps_out_of_range", "ddim_steps=1000 refused; health degraded with reason",
                            False, error="the guidance process published no action")]
        pid = rig.pid("guidance")
        # Item 6: oversized commands (three of each kind); counted where they arrive or where the action they would
        # make cannot be sent, the process keeps acting on the ordinary ones.
        payloads = _oversized_commands(feed.q)
        base = _refused_or_failed(health.latest())
        t0 = time.monotonic()
        for _ in range(3):
            for payload in payloads:
                feed.cmd_pub.put_raw(payload)
                time.sleep(0.15)
        counted = health.wait(lambda b: _refused_or_failed(b) > base, t0, 3.0)
        health.wait(lambda b: _refused_or_failed(b) >= base + 3 * len(payloads), t0, 3.0)
        n_counted = _refused_or_failed(health.latest()) - base
        t1 = time.monotonic()
        acting = feed.first_since(t1, 3.0)
        # An oversized command the transport dropped under load never reached the node; none may become an action.
        carried = sum(any(str(k).startswith("stamp_") for k in (a.get("trace") or {})) for a in feed.since(t0))
        same = rig.pid("guidance") == pid and not rig.respawned["guidance"]
        r6 = _ms(counted, t0)
        item6 = _result(6, "oversized_trace", "an oversized trace is refused and counted (no action carries it); "
                        "guidance is not restarted and keeps acting",
                        bool(r6 is not None and r6 <= COUNTER_PROMISE_MS and carried == 0 and same
                             and acting is not None), r6,
                        sent=3 * len(payloads), counted=n_counted, actions_carrying_it=carried, same_process=same,
                        counted_as=(health.latest().get("counters") or {}).get(keys.TELEOP_COMMAND, {}).get("rejected"),
                        next_action_ms=_round(_ms(acting, t1)))
        # Item 7: ddim_steps=1000 unchecked -> refused and counted, actions go on with the last valid settings.
        t0 = time.monotonic()
        feed.config(2, raw=True, ddim_steps=1000)
        counted = health.wait(lambda b: rejected(b, keys.APP_CONFIG, "schema.out_of_range") >= 1, t0, 3.0)
        t1 = time.monotonic()
        time.sleep(0.5)
        after = feed.since(t1)
        steps_kept = bool(after) and all(int(a["ddim_steps"]) == 8 for a in after)
        # A valid config the model cannot follow: no action, health degraded with the reason; fixed -> ok again.
        t2 = time.monotonic()
        feed.config(3, mode="no_such_mode")
        degraded = health.wait(lambda b: str(b.get("status", "")).startswith("degraded")
                               and "no_such_mode" in str(b.get("status")), t2, 3.0)
        t3 = time.monotonic()
        feed.config(4)
        recovered = health.wait(lambda b: b.get("status") == "ok", t3, 3.0)
        acting_again = feed.first_since(t3, 3.0)
        r7 = _ms(counted, t0)
        item7 = _result(7, "ddim_steps_out_of_range", "ddim_steps=1000 is refused and counted, actions keep the last "
                        "valid settings; a config it cannot follow makes health 'degraded' with the reason",
                        bool(r7 is not None and r7 <= COUNTER_PROMISE_MS and steps_kept and degraded is not None
                             and recovered is not None and acting_again is not None), r7,
                        actions_after=len(after), ddim_steps_kept=steps_kept,
                        ddim_steps_seen=sorted({int(a["ddim_steps"]) for a in after}),
                        degraded_ms=_round(_ms(degraded, t2)), ok_again_ms=_round(_ms(recovered, t3)),
                        startup_s=round(time.monotonic() - t_start, 1))
        return [item6, item7]
    finally:
        feed.close()
        health.close()
        rig.close()


# ---- recording and supervision (items 8-10) ----------------------------------------------------------------------
RESTART_PROMISE_MS = 1000.0  # the launcher polls at 10 Hz: a killed node is respawned well within a second
# Killed to writing again: respawn, a fresh process (imports, bus) and continuing its file, however long (a study's
# recording read through took 27 s).
WRITES_AGAIN_PROMISE_MS = 1000.0
PREFILL_RECORDS = 100_000  # the session's recording before the kill: a long study recording (~17 MB)


def _prefill(path: Any, session: str, n: int) -> None:
    """A recording of session `session` with n small records, as the recorder leaves it after a long session."""
    from teleop_app.bus.examples import example
    from teleop_app.recording import RecordingHeader, RecordingWriter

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
    from pathlib import Path

    from teleop_app.bus.examples import example
    from teleop_app.recording import RecordingReader, read_recording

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
    respawn_ms = _ms(respawn, t_kill)
    writes_ms = _ms(writes, t_kill)
    results.append(_result(8, "recorder_killed_restart_appends", f"a killed recorder is restarted onto its file "
                           f"({prefill_records} records before) and writes again within "
                           f"{writes_again_ms:.0f} ms; nothing before the kill is lost; the file ends closed",
                           bool(writes_ms is not None and writes_ms <= writes_again_ms and alive and rec.ok
                                and rec.closed and before_kept and prefilled == prefill_records
                                and seqs == sorted(seqs)), writes_ms,
                           records=len(seqs), sent=sent[0], before_kill_kept=before_kept, file_ok=rec.ok,
                           closed=rec.closed, prefilled_kept=prefilled, heartbeat_again_ms=_round(_ms(beat, t_kill))))
    results.append(_result(10, "launcher_restarts_killed_node", f"the launcher respawns a killed node within "
                           f"{RESTART_PROMISE_MS:.0f} ms", respawn_ms is not None and respawn_ms <= RESTART_PROMISE_MS,
                           respawn_ms))
    # Item 9: the same recording cut exactly at a record boundary (no torn bytes) must not read as "ok".
    cut = path.with_name("cut.dgrec")
    cut.write_bytes(path.read_bytes()[:rec.records[len(rec.records) // 2].offset] if rec.records else b"")
    cut_rec = read_recording(cut)
    kinds = [i.kind for i in cut_rec.issues]
    results.append(_result(9, "truncated_recording_detected", "a recording cut at a record boundary reads as "
                           "unclosed, not ok", not cut_rec.ok and not cut_rec.closed and kinds == ["unclosed"], None,
                           records_read=len(cut_rec.records), issues=kinds))
    return results


def start_recorder_with_file_limit(base_port: int, root: str, name: str, limit_bytes: int,
                                   log_path: str) -> Any:
    """A recorder process (`dexgen node recorder`) whose files may not grow past limit_bytes (RLIMIT_FSIZE: writes
    beyond fail, as on a full disk); `resource.prlimit` on its pid lifts it again (space freed)."""
    import resource
    import subprocess

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))

    # --insecure: the bench's own rig is unsecured (its buses carry no credentials), as its other node processes
    cmd = [sys.executable, "-m", "teleop_app.cli", "--log-level", "INFO", "node", "recorder", "--base-port",
           str(base_port), "--insecure", "--set", f"root={root}", "--set", f"out={name}"]
    with open(log_path, "wb") as out:
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, preexec_fn=limit)


def fault_recorder_disk_full(root: str, limit_bytes: int = 48 * 1024) -> dict[str, Any]:
    """The recorder's disk fills (its file may not grow past limit_bytes) while it is fed robot state at 100 Hz:
    its heartbeat must say error within a second, the file keep every record before the fault (none torn), and
    when space is back the records received meanwhile are written too (none lost)."""
    import resource
    from pathlib import Path

    from teleop_app.bus.examples import example
    from teleop_app.recording import read_recording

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
    reaction = _ms(error, t_full) if t_full is not None else None
    return _result(8, "recorder_disk_full_reported", "a recorder that cannot write says error in its heartbeat "
                   "within 1 s; every record before the fault stays, none torn; none is lost once space is back",
                   bool(reaction is not None and reaction <= 1000.0 and prefix_ok and recovered is not None
                        and kept and rec.ok), reaction, status=status[:120], records_before_fault=prefix,
                   prefix_intact=prefix_ok, recovered_ms=_round(_ms(recovered, t_space)), all_kept=kept, sent=sent)


def fault_launcher_gives_up(root: str, max_restarts: int = 2) -> dict[str, Any]:
    """A node that crashes at every start (a recorder asked for a topic without a schema) is restarted
    max_restarts times, then given up; it leaves no empty recording."""
    from pathlib import Path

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
    return _result(10, "launcher_gives_up", f"a node crashing at every start is given up after {max_restarts} "
                   "restarts", held, _ms(t_given_up, t0), starts=starts, given_up=list(rig.launcher.given_up))


# ---- exposure (items 11-13) --------------------------------------------------------------------------------------
def fault_console_exposure(root: str) -> list[dict[str, Any]]:
    """A console process (access_token=on) under the Launcher: its websocket refuses foreign Origins (also with the
    token), a request without the token and a foreign Host; the page's own origin with the token connects. A console
    asked to bind beyond loopback without a token refuses to start."""
    import http.client
    import subprocess
    from pathlib import Path

    import viser
    import websockets.exceptions
    from websockets.sync.client import connect

    port = find_free_base_port(1)
    token_file = Path(root) / "console_token"
    rig = ProcessRig([NodeSpec("console", [f"port={port}", "access_token=on", f"token_file={token_file}",
                                           f"state_file={Path(root) / 'console_settings.json'}", "study=",
                                           "adopt_wait_s=0"])])
    sub = f"viser-v{viser.__version__}"
    netloc = f"127.0.0.1:{port}"

    def get(path: str, headers: dict | None = None) -> tuple[int, str]:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        try:
            conn.request("GET", path, headers=headers or {})
            resp = conn.getresponse()
            resp.read()
            return resp.status, resp.getheader("Set-Cookie") or ""
        finally:
            conn.close()

    def dial(origin: str, cookie: str = "") -> tuple[str, float]:
        """'open' or the refusal's HTTP status, and the handshake's time in ms."""
        t0 = time.monotonic()
        try:
            with connect(f"ws://{netloc}/", subprotocols=[sub], open_timeout=10, origin=origin,
                         additional_headers={"Cookie": cookie} if cookie else None) as ws:
                ws.recv(timeout=10)
                return "open", (time.monotonic() - t0) * 1e3
        except websockets.exceptions.InvalidStatus as exc:
            return str(exc.response.status_code), (time.monotonic() - t0) * 1e3

    try:
        deadline = time.monotonic() + 90.0
        up = False
        while not up and time.monotonic() < deadline:
            try:
                up = token_file.exists() and get("/")[0] in (200, 403)
            except OSError:
                time.sleep(0.2)
        if not up:
            return [_result(11, "console_origin_and_token", "the console refuses foreign origins and tokenless "
                            "requests", False, error="the console process did not serve")]
        token = token_file.read_text().strip()
        status_no_token, _ = get("/")
        status_token, cookie = get(f"/?token={token}")
        cookie = cookie.split(";")[0]
        status_rebind, _ = get(f"/?token={token}", {"Host": f"evil.example:{port}"})
        dials = {o: dial(o, cookie) for o in ("http://evil.example", "null")}
        no_cookie, _ = dial(f"http://{netloc}")
        own, own_ms = dial(f"http://{netloc}", cookie)
    finally:
        rig.close()
    refused_ms = max(ms for _, ms in dials.values())
    held = status_no_token == 403 and status_token == 200 and status_rebind == 403 and no_cookie == "403" \
        and all(s == "403" for s, _ in dials.values()) and own == "open"
    results = [_result(11, "console_origin_and_token", "the websocket refuses foreign Origins (with the token too) "
                       "and tokenless dials; pages need the token; a foreign Host is refused; the page's own origin "
                       "with the token connects", held, refused_ms,
                       foreign_origins={o: s for o, (s, _) in dials.items()}, page_without_token=status_no_token,
                       page_with_token=status_token, foreign_host=status_rebind, own_origin_without_token=no_cookie,
                       own_origin_with_token=own, own_connect_ms=round(own_ms, 1))]
    # Binding beyond loopback without a token: the console process refuses to start, saying why.
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    cmd = [sys.executable, "-m", "teleop_app.cli", "--log-level", "WARNING", "node", "console", "--base-port",
           str(topo.base_port), "--insecure", "--set", "host=0.0.0.0", "--set", "access_token=off", "--set", "port=0",
           "--set", f"state_file={Path(root) / 'open_settings.json'}", "--set", "study="]
    t0 = time.monotonic()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        rc, out = proc.returncode, proc.stdout + proc.stderr
    except subprocess.TimeoutExpired:
        rc, out = None, "still running after 120 s"
    results.append(_result(11, "console_refuses_open_bind_without_token", "a console bound beyond loopback without "
                           "a token refuses to start", rc not in (None, 0) and "token" in out.lower(),
                           _ms(time.monotonic(), t0), rc=rc))
    return results


def fault_stranger_glove(rig: Rig, seconds: float = 2.0) -> dict[str, Any]:
    """A stranger on the bus sends glove frames (the glove's own source name, higher seqs, later stamps) while the
    glove runs: no command is retargeted from them, and the retargeter counts every one as refused (another
    session's, or stale by its stamp)."""

    def refused(beat: dict[str, Any]) -> int:
        return int(((beat.get("counters") or {}).get(keys.GLOVE_FRAME) or {}).get("rejected_total", 0))

    from teleop_app.glove.scripts import named_script
    from teleop_app.glove.synthetic import SyntheticGloveConfig, SyntheticSource

    health = HealthLog(rig.bus, "retargeter")
    stranger = Bus(rig.topo.bus_joining(), node="stranger")
    try:
        rig.console("console").send(estop=False, assist=False)
        rig.glove.resume()
        rig.wait_following()
        pub = stranger.publisher(keys.GLOVE_FRAME)
        pub.wait_matched(5.0)
        health.wait(lambda b: True, 0.0, 5.0)
        base = refused(health.latest())
        fake = SyntheticSource(named_script("power_grasp", loop=True),
                               SyntheticGloveConfig(rate_hz=GLOVE_RATE_HZ, source="bench:faults"))
        t0 = time.monotonic()
        sent, pacer = 0, Pacer(GLOVE_RATE_HZ)
        while time.monotonic() < t0 + seconds:
            pub.put(fake.sample(sent / GLOVE_RATE_HZ, seq=10**9 + sent, t_s=time.time() + 0.001).to_message())
            sent += 1
            time.sleep(pacer.delay())
        counted = health.wait(lambda b: refused(b) > base, t0, 3.0)
        all_counted = health.wait(lambda b: refused(b) >= base + sent, t0, 3.0)
        n_counted = refused(health.latest()) - base
        reasons = (health.latest().get("counters") or {}).get(keys.GLOVE_FRAME, {}).get("rejected", {})
        commands = [m for _, m in rig.log.since(t0, commands=True)]
        pub.close()
    finally:
        stranger.close()
        health.close()
    from_stranger = sum(int(m["glove_seq"]) >= 10**9 for m in commands)
    reaction = _ms(counted, t0)
    return _result(12, "stranger_glove_frames", "a stranger's glove frames never drive the hand and are counted; the "
                   "glove keeps driving it", bool(reaction is not None and reaction <= COUNTER_PROMISE_MS
                                                  and all_counted and from_stranger == 0
                                                  and len(commands) > seconds * 10), reaction,
                   frames_sent=sent, commands_from_stranger=from_stranger, commands_from_glove=len(commands) - from_stranger,
                   counted=n_counted, counted_all=all_counted is not None, refused_by_reason=reasons)


def fault_picker_symlinks(root: str) -> dict[str, Any]:
    """The console's recordings picker on a folder with a symlink that escapes it: it lists exactly what replay
    opens."""
    import shutil
    from pathlib import Path

    from teleop_app.glove.replay import ReplaySource
    from teleop_app.nodes.console import list_recordings
    from teleop_app.recording import DEFAULT_RECORDINGS_ROOT

    folder, outside = Path(root) / "recordings", Path(root) / "elsewhere"
    folder.mkdir()
    outside.mkdir()
    sample = next(iter(sorted(DEFAULT_RECORDINGS_ROOT.glob("*.dgrec"))))
    shutil.copy(sample, folder / "good.dgrec")
    shutil.copy(sample, outside / "secret.dgrec")
    (folder / "escape.dgrec").symlink_to(outside / "secret.dgrec")
    (folder / "inside_link.dgrec").symlink_to(folder / "good.dgrec")
    (folder / "linked_dir").symlink_to(outside, target_is_directory=True)
    listed = sorted(e.name for e in list_recordings(folder))
    opens = []
    for name in ("good.dgrec", "inside_link.dgrec", "escape.dgrec", "linked_dir/secret.dgrec"):
        try:
            ReplaySource.from_file(name, folder)
            opens.append(name)
        except Exception:  # noqa: BLE001 - any refusal counts as "replay does not open it"
            pass
    return _result(13, "picker_symlinks", "the picker lists exactly what replay opens (no link out of recordings/)",
                   listed == sorted(opens), None, listed=listed, replay_opens=sorted(opens))


# ---- docs (item 15) ---------------------------------------------------------------------------------------------
def doc_table(text: str, first_header: str) -> list[list[str]]:
    """The rows of the markdown table whose header row starts with `| first_header |`."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first_header} |"))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def fault_docs_match_the_rig(rig: Rig) -> dict[str, Any]:
    """A client written from docs/bus.md alone: its port table (relative to the base port) is the running rig's
    topology, and every field of the robot/state and teleop/command messages received (and every contacts key) is
    documented."""
    import re

    from teleop_app.bus.config import DEFAULT_BASE_PORT
    from teleop_app.trials.provenance import REPO_ROOT

    text = (REPO_ROOT / "docs" / "bus.md").read_text()
    ports = doc_table(text, "node")
    mismatched = []
    for node, listens, dials in ports:
        if node not in NODE_TABLE:
            mismatched.append(node)
            continue
        cfg = rig.topo.bus_for(node)
        shift = rig.topo.base_port - DEFAULT_BASE_PORT
        documented = [] if dials == "—" else [int(p) + shift for p in dials.split(",")]
        if cfg.listen != [f"tcp/{listens.rsplit(':', 1)[0]}:{int(listens.rsplit(':', 1)[1]) + shift}"] \
                or [int(e.rsplit(":", 1)[1]) for e in cfg.connect] != documented:
            mismatched.append(node)
    missing_nodes = sorted(set(NODE_TABLE) - {r[0] for r in ports})
    rows = {re.match(r"`(\w+)`", r[0]).group(1): set(re.findall(r"`(\w+)`", r[1]))
            for r in doc_table(text, "schema (topic)")}
    rig.console("console").send(estop=False, assist=False)
    rig.glove.resume()
    rig.wait_following()
    deadline = time.monotonic() + 5.0  # the robot follows; this bus's own link to the retargeter may come later
    while not rig.log.since(0.0, commands=True) and time.monotonic() < deadline:
        time.sleep(0.05)
    state = rig.log.latest() or {}
    command = next((m for _, m in reversed(rig.log.since(0.0, commands=True))), {})
    undocumented = sorted(f"robot_state.{k}" for k in set(state) - {"schema", "v"} - rows.get("robot_state", set()))
    undocumented += sorted(f"teleop_command.{k}" for k in set(command) - {"schema", "v"}
                           - rows.get("teleop_command", set()))
    contacts_doc = {re.match(r"`(\w+)`", r[0]).group(1) for r in doc_table(text, "key")}
    contacts = set(state.get("contacts") or {})
    held = bool(state) and bool(command) and not mismatched and not missing_nodes and not undocumented \
        and contacts == contacts_doc
    return _result(15, "docs_match_the_rig", "docs/bus.md's port table is the running topology; every field "
                   "received on robot/state and teleop/command, and every contacts key, is documented", held, None,
                   ports_mismatched=mismatched + missing_nodes, undocumented_fields=undocumented,
                   contacts_undocumented=sorted(contacts - contacts_doc),
                   contacts_documented_not_sent=sorted(contacts_doc - contacts))


@dataclass
class Config:
    with_wrist: bool = True  # False: skip the mocap-wrist rig
    SHORT: ClassVar[dict] = {}  # under `dexgen bench all`: the same


def run(cfg: Config) -> dict[str, Any]:
    """Replay every fault of issue 16 on fresh rigs; returns per-fault results, one target per fault (held)."""
    import tempfile

    results: list[dict[str, Any]] = []
    rig = Rig(with_arm=True)
    try:
        startup_s = rig.startup_s
        for fault in (fault_estop_after_console_restart, fault_estop_after_peer_huge_seq, fault_estop_out_of_order,
                      fault_release_by_unaware_console, fault_stale_release_after_delay):
            results.append(fault(rig))
        results.append(fault_docs_match_the_rig(rig))
        results.append(fault_zero_wrist_quaternion(rig))
        results.append(fault_stranger_glove(rig))
        results.extend(fault_glove_stops(rig))
        results.extend(fault_robot_restart(rig))
        results.append(fault_arm_beyond_limits(rig))
        results.append(fault_hold_with_assist_and_no_controller(rig))
    finally:
        rig.close()
    rig = Rig(with_arm=True, headless=True)
    try:
        results.append(fault_headless_robot_restart(rig))
    finally:
        rig.close()
    if cfg.with_wrist:
        results.append(fault_wrist_beyond_workspace())
    results.extend(fault_guidance_inputs())
    with tempfile.TemporaryDirectory(prefix="dexgen-faults-") as root:
        results.extend(fault_recorder_killed(root))
        results.append(fault_recorder_disk_full(root))
        results.append(fault_launcher_gives_up(root))
        results.extend(fault_console_exposure(root))
        results.append(fault_picker_symlinks(root))
    results.sort(key=lambda r: r["item"])
    held = sum(bool(r["held"]) for r in results)
    result = {"rig": "robot + retargeter processes (Launcher), this process as glove, consoles and peers; guidance, "
                     "recorder and console processes under their own Launcher; zenoh peer, tcp loopback",
              "startup_s": round(startup_s, 2), "faults": results, "measured": len(results), "held": held}
    result = with_targets(result, {r["fault"]: {"value": bool(r["held"]), "target": True, "met": bool(r["held"]),
                                                "item": r["item"]} for r in results})
    result["missed_items"] = missed_items(results)
    return result


def missed_items(results: list[dict[str, Any]]) -> list[str]:
    """One line per promise that did not hold: its item, fault, promise and what was measured."""
    lines = []
    for r in results:
        if r["held"]:
            continue
        measured = {k: v for k, v in r.items() if k not in ("item", "fault", "promise", "held")}
        lines.append(f"#{r['item']} {r['fault']}: {r['promise']} — measured {measured}")
    return lines


def format_text(result: dict[str, Any]) -> str:
    lines = [f"rig startup {result['startup_s']} s; {result['held']}/{result['measured']} promises held"]
    for r in result["faults"]:
        state = "held" if r["held"] else "FAILED"
        reaction = "" if r["reaction_ms"] is None else f" {r['reaction_ms']} ms"
        extra = {k: v for k, v in r.items() if k not in ("item", "fault", "promise", "held", "reaction_ms")}
        lines.append(f"  #{r['item']:<2} {r['fault']:36s} {state}{reaction}  {extra or ''}")
    missed = result.get("missed_items") or []
    if missed:
        lines.append(f"MISSED {len(missed)}:")
        lines.extend(f"  {line}" for line in missed)
    return "\n".join(lines)

