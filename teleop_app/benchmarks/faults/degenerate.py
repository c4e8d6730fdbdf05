"""Degenerate messages (issue 16 items 5-7): a zero wrist quaternion, an oversized trace, out-of-range or unfollowable
settings are refused and counted where they arrive (the node's heartbeat says so); the node process keeps running."""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from controller.world import DEFAULT_HAND_Q, HAND_Q_LOWER, HAND_Q_UPPER, HandKinematics
from teleop_app.benchmarks.faults.report import elapsed_ms, fault_result, round_ms
from teleop_app.benchmarks.faults.rig import (
    COUNTER_PROMISE_MS,
    GLOVE_RATE_HZ,
    HealthLog,
    ProcessRig,
    Rig,
    config_fields,
    first_arrival,
    rejected,
)
from teleop_app.bus import Bus, encode, keys
from teleop_app.bus.codec import MAX_MESSAGE_BYTES
from teleop_app.launcher import NodeSpec
from teleop_app.nodes.lifecycle import Pacer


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
    reaction = elapsed_ms(counted, t0)
    return fault_result(5, "zero_wrist_quaternion", "zero wrist quaternions are refused and counted (health says so); "
                        "the retargeter is not restarted and follows the glove again",
                        bool(reaction is not None and reaction <= COUNTER_PROMISE_MS and degraded and final and same
                             and commanded is not None and again is not None), reaction,
                        frames_sent=sent, counted_all=final is not None, health_degraded_ms=round_ms(elapsed_ms(degraded, t0)),
                        same_process=same, command_again_ms=round_ms(elapsed_ms(commanded, t_resume)))


def _guidance_state(q: np.ndarray) -> dict[str, Any]:
    return dict(sim_time_s=0.0, hand_q=q, hand_qd=np.zeros(16), hand_q_target=q, keypoints=HandKinematics().keypoints(q),
                arm_q=np.zeros(7), arm_q_target=np.zeros(7), object_name="cube_large", object_pos=np.zeros(3),
                object_quat=np.array([1.0, 0, 0, 0]), contacts={}, command_source="teleop", stale=False)


def _oversized_commands(q: np.ndarray) -> list[bytes]:
    """Teleop commands 300 bytes under the codec's 4 MiB, their size in `trace`: they decode, but an action carrying
    that trace (plus the action's own arrays) would not fit — what crashed guidance. One with more trace entries
    than the schema allows, one within the count (long keys)."""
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
        return first_arrival(self._lock, self.actions, pred, t, timeout_s)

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
            return [fault_result(6, "oversized_trace", "guidance refuses an oversized trace and keeps acting", False,
                                 error="the guidance process published no action"),
                    fault_result(7, "ddim_steps_out_of_range", "ddim_steps=1000 refused; health degraded with reason",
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
        r6 = elapsed_ms(counted, t0)
        item6 = fault_result(6, "oversized_trace", "an oversized trace is refused and counted (no action carries it); "
                             "guidance is not restarted and keeps acting",
                             bool(r6 is not None and r6 <= COUNTER_PROMISE_MS and carried == 0 and same
                                  and acting is not None), r6,
                             sent=3 * len(payloads), counted=n_counted, actions_carrying_it=carried, same_process=same,
                             counted_as=(health.latest().get("counters") or {}).get(keys.TELEOP_COMMAND, {}).get("rejected"),
                             next_action_ms=round_ms(elapsed_ms(acting, t1)))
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
        r7 = elapsed_ms(counted, t0)
        item7 = fault_result(7, "ddim_steps_out_of_range", "ddim_steps=1000 is refused and counted, actions keep the last "
                             "valid settings; a config it cannot follow makes health 'degraded' with the reason",
                             bool(r7 is not None and r7 <= COUNTER_PROMISE_MS and steps_kept and degraded is not None
                                  and recovered is not None and acting_again is not None), r7,
                             actions_after=len(after), ddim_steps_kept=steps_kept,
                             ddim_steps_seen=sorted({int(a["ddim_steps"]) for a in after}),
                             degraded_ms=round_ms(elapsed_ms(degraded, t2)), ok_again_ms=round_ms(elapsed_ms(recovered, t3)),
                             startup_s=round(time.monotonic() - t_start, 1))
        return [item6, item7]
    finally:
        feed.close()
        health.close()
        rig.close()
