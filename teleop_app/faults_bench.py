"""Fault replay (`dexgen bench faults`): the safety promises of issue 16, measured against a running rig.

The robot and retargeter run as their own processes (the Launcher, as `dexgen run` starts them); this process is
the operator's glove (synthetic frames at 60 Hz), the consoles (app/config publishers, each a publisher session of
its own as a console process is), and a rogue peer. Every fault reports what was measured — a reaction in ms where
there is one — and whether the promise held. Only what this process observes on the bus counts: robot/state
(`command_source`, `stale`, targets, joint positions, hand base pose) and teleop/command.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import numpy as np

from controller.world import ARM_Q_LOWER, ARM_Q_UPPER, ARM_QD_MAX, HAND_Q_LOWER, HAND_Q_UPPER, HAND_QD_MAX
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.launcher import LaunchConfig, Launcher, NodeSpec
from teleop_app.nodes.lifecycle import Pacer
from teleop_app.nodes.robot_safety import SafetyConfig
from teleop_app.topology import NODE_TABLE, TopologyConfig

log = logging.getLogger(__name__)

GLOVE_RATE_HZ = 60.0
STATE_DT_S = 0.01  # the robot node's state period (100 Hz)
STALE_PROMISE_MS = 200.0
STALE_SLACK_MS = 20.0  # one state period plus delivery: the hold shows in the next state after the 200 ms
ESTOP_PROMISE_MS = 100.0
REANCHOR_RAD, REANCHOR_WITHIN_S = 0.05, 0.5
SPEED_TOLERANCE = 1.05  # simulated joint/wrist speed may exceed the rated one by the servo's lag this much
WRIST_BOX_MIN = np.array(SafetyConfig().wrist_min_m)  # the robot's default workspace and wrist speed
WRIST_BOX_MAX = np.array(SafetyConfig().wrist_max_m)
WRIST_SPEED_M_S = SafetyConfig().wrist_speed_m_s
# Items of issue 16 another branch answers; listed so the report says they were not measured here.
NOT_COVERED = {
    5: "zero wrist quaternion to the retargeter", 6: "oversized trace to guidance", 7: "ddim_steps out of range",
    8: "recorder restart onto its file", 9: "truncated recording detected", 10: "launcher tests",
    11: "console Origin check and token", 12: "glove frames from a stranger", 13: "recordings picker symlinks",
    15: "docs of the bus and FORMAT",
}


def config_fields(estop: bool = False, assist: bool = False, origin: str = "") -> dict[str, Any]:
    fields: dict[str, Any] = dict(assist=assist, guidance_strength=1.0, ddim_steps=10, mode="default",
                                  input_source="live", object_name="cube_large", estop=estop)
    if origin:
        fields["extra"] = {"origin": origin}
    return fields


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
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="faults-glove", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        pacer, k, seq = Pacer(self.rate_hz), 0, 0
        while not self._stop.is_set():
            if self.publishing.is_set():
                msg = self._src.sample(k / self.rate_hz, seq=seq, t_s=time.time()).to_message()
                self.pub.put(msg)
                self.last_put_mono = time.monotonic()
                seq += 1
            k += 1
            self._stop.wait(pacer.delay())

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


def _result(item: int, fault: str, promise: str, held: bool | None, reaction_ms: float | None = None,
            **measured: Any) -> dict[str, Any]:
    return {"item": item, "fault": fault, "promise": promise, "held": held,
            "reaction_ms": None if reaction_ms is None else round(reaction_ms, 1), **measured}


class Rig:
    """Robot (and retargeter) processes on a rig of their own, this process's bus, consoles and the glove."""

    def __init__(self, with_arm: bool = True, retargeter: bool = True, start_timeout_s: float = 90.0) -> None:
        self.with_arm = with_arm
        self.topo = TopologyConfig(rig=f"faults{os.getpid()}{uuid.uuid4().hex[:4]}",
                                   base_port=find_free_base_port(len(NODE_TABLE)))
        arm = "true" if with_arm else "false"
        nodes = [NodeSpec("robot", ["world.object_name=cube_large", f"world.with_arm={arm}"])]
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
    first = rig.log.wait(lambda m: m["sim_time_s"] < 0.5, t_kill, 60.0)  # the respawned robot's first state
    results: list[dict[str, Any]] = []
    if first is None:
        return [_result(2, "robot_restart_holds", "a restarted robot holds until it has a current config", False),
                _result(2, "retargeter_reanchors", "after a robot restart the arm command starts at the robot", False)]
    time.sleep(observe_s)
    new_states = [(a, m) for a, m in rig.log.since(first) if m["sim_time_s"] < observe_s + 1.0]
    moving = [m for _, m in new_states if m["command_source"] in ("teleop", "controller")]
    t_estop = next((a for a, m in new_states if _is_estop(m)), None)
    results.append(_result(
        2, "robot_restart_holds", "a restarted robot holds until it has a current config (E-STOP stays on)",
        not moving and t_estop is not None, None if t_estop is None else (t_estop - first) * 1e3,
        states_following_teleop=len(moving), states_observed=len(new_states),
        restart_s=round(first - t_kill, 2)))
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
    console.close()
    release = rig.console("console-release")
    release.send(estop=True)  # this console acknowledges the e-stop, then releases it
    release.send(estop=False)
    rig.log.wait(lambda m: not _is_estop(m), time.monotonic(), 3.0)
    return results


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
    arm_q = np.array([s["arm_q"] for s in states])
    past = float(max(np.max(arm_q - ARM_Q_UPPER), np.max(ARM_Q_LOWER - arm_q), 0.0))
    speed_ratio = float(np.max(qd / ARM_QD_MAX))
    target_ratio = float(np.max(target_steps / (ARM_QD_MAX * STATE_DT_S)))
    hand_ratio = float(np.max(hand_steps / (HAND_QD_MAX * STATE_DT_S)))
    held = speed_ratio <= SPEED_TOLERANCE and target_ratio <= 1.0 + 1e-6 and hand_ratio <= 1.0 + 1e-6 and past <= 0.005
    return _result(3, "arm_beyond_limits", "arm within its limits and rated joint speeds, hand at its rated speed",
                   held, None, arm_speed_over_rated=round(speed_ratio, 3), arm_target_step_over_rated=round(target_ratio, 3),
                   hand_target_step_over_rated=round(hand_ratio, 3), arm_past_limit_rad=round(past, 4),
                   arm_target_step_max_rad=round(float(np.max(target_steps)), 4))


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
def fault_glove_stops(rig: Rig, repeats: int = 3, stop_s: float = 2.0,
                      slack_ms: float = STALE_SLACK_MS) -> list[dict[str, Any]]:
    """The glove stops (SIGSTOP) while the robot follows it: the hold must come 200 ms after the last frame, and the
    resume after stop_s must ease the hand back, not jump. `slack_ms`: what the check allows beyond the 200 ms."""
    console = rig.console("console")
    console.send(estop=False, assist=False)
    reactions, jumps, first_steps = [], [], []
    for _ in range(repeats):
        rig.glove.resume()
        if not rig.wait_following():
            break
        time.sleep(1.0)
        t_last = rig.glove.pause()
        t = rig.log.wait(lambda m: m["stale"] or m["command_source"] == "hold", t_last, 2.0)
        if t is not None:
            reactions.append((t - t_last) * 1e3)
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
    stale = _result(14, "glove_stops_stale_hold", f"hold within {STALE_PROMISE_MS:.0f} ms of the last glove frame "
                    f"(+{slack_ms:.0f} ms for the state period)",
                    len(reactions) == repeats and worst <= STALE_PROMISE_MS + slack_ms, worst,
                    reactions_ms=[round(r, 1) for r in reactions])
    resume = _result(14, "glove_resumes_ramp", "resume eases back: each tick within the rated speed, the first at "
                     "<= 20 % of it", len(jumps) == repeats and max(jumps) <= rated_step * (1 + 1e-6)
                     and max(first_steps) <= 0.2 * rated_step, None,
                     hand_target_step_max_rad=round(max(jumps), 4) if jumps else None,
                     first_step_rad=round(max(first_steps), 4) if first_steps else None,
                     rated_step_rad=round(rated_step, 4))
    return [stale, resume]


def run_bench(with_wrist: bool = True) -> dict[str, Any]:
    """Replay every fault of this branch's items on fresh rigs; returns per-fault results and `ok`."""
    results: list[dict[str, Any]] = []
    rig = Rig(with_arm=True)
    try:
        startup_s = rig.startup_s
        for fault in (fault_estop_after_console_restart, fault_estop_after_peer_huge_seq, fault_estop_out_of_order,
                      fault_release_by_unaware_console):
            results.append(fault(rig))
        results.extend(fault_glove_stops(rig))
        results.extend(fault_robot_restart(rig))
        results.append(fault_arm_beyond_limits(rig))
        results.append(fault_hold_with_assist_and_no_controller(rig))
    finally:
        rig.close()
    if with_wrist:
        results.append(fault_wrist_beyond_workspace())
    for item, what in NOT_COVERED.items():
        results.append(_result(item, what, "not covered on this branch (another branch answers it)", None))
    measured = [r for r in results if r["held"] is not None]
    return {"rig": "robot + retargeter processes (Launcher), this process as glove, consoles and peers; "
                   "zenoh peer, tcp loopback", "startup_s": round(startup_s, 2), "faults": results,
            "measured": len(measured), "held": sum(bool(r["held"]) for r in measured),
            "ok": all(r["held"] for r in measured)}


def format_text(result: dict[str, Any]) -> str:
    lines = [f"rig startup {result['startup_s']} s; {result['held']}/{result['measured']} promises held"]
    for r in result["faults"]:
        state = "not measured" if r["held"] is None else ("held" if r["held"] else "FAILED")
        reaction = "" if r["reaction_ms"] is None else f" {r['reaction_ms']} ms"
        extra = {k: v for k, v in r.items() if k not in ("item", "fault", "promise", "held", "reaction_ms")}
        lines.append(f"  #{r['item']:<2} {r['fault']:36s} {state}{reaction}  {extra or ''}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    result = run_bench()
    sys.stdout.write((json.dumps(result) if args.json else format_text(result)) + "\n")
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
