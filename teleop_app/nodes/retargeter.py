"""Retargeter node: glove frames in, teleop commands out — hand joint targets by vector retargeting, arm by wrist IK."""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.world import ARM_HOME_Q, PALM_UP_QUAT
from controller.world.world import DEFAULT_WRIST_POS
from retarget import Retargeter
from retarget.wrist_ik import DifferentialIK, WristCalibration, WristCalibrationConfig
from teleop_app.bus import Bus, keys
from teleop_app.bus.counters import RateLimitedLog
from teleop_app.nodes.lifecycle import Pacer, stop_on_signals

log = logging.getLogger(__name__)


@dataclass
class RetargeterNodeConfig:
    """How glove frames become teleop commands."""

    retarget_config: str = "allegro_right"  # a name under retarget/configs or a JSON path
    with_arm: bool = True  # True: publish arm joint targets by wrist IK; False: the robot's mocap wrist takes the pose
    # Command (and wrist IK) rate between glove frames. A new glove frame is retargeted and its command published as
    # soon as it arrives (the loop wakes on it), so the rate adds no wait to the glove -> command latency.
    rate_hz: float = 100.0
    stale_after_s: float = 0.2  # no glove frame for this long: stop commanding, so the robot holds
    # A frame whose wrist or any keypoint moved more than this since the last good frame is a glitch (≈ a hand length).
    max_jump_m: float = 0.18
    # After this long without a good frame the next one re-anchors (new wrist calibration) instead of being a jump.
    reanchor_after_s: float = 0.5
    # Glove frames are taken from one publisher only: the first one heard (its `session`), and only with this
    # `source` name if set ("" = any name). Frames from any other publisher are refused and counted
    # (foreign.session / foreign.source); another publisher is followed only after the current one has been
    # silent for source_switch_after_s (a restarted glove program has a new session).
    glove_source: str = ""
    source_switch_after_s: float = 1.0
    robot_wait_s: float = 2.0  # arm: wait this long for robot state to calibrate against (else assume home)
    position_scale: float = 1.0  # operator wrist translation -> robot hand-base translation
    heartbeat_hz: float = 2.0


class RetargeterNode:
    """Owns a Retargeter, a WristCalibration and (with an arm) a DifferentialIK; runs a fixed-rate command loop.

    Args:
        cfg: the retargeting config file, the command rate, the arm/mocap choice, staleness limits.
        bus: the bus to read glove frames, robot state and app_config from and publish teleop commands on.
    """

    def __init__(self, cfg: RetargeterNodeConfig, bus: Bus) -> None:
        self.cfg = cfg
        self.bus = bus
        self.retargeter = Retargeter.from_config(cfg.retarget_config)
        self.calibration = WristCalibration(WristCalibrationConfig(position_scale=cfg.position_scale))
        self.ik = DifferentialIK.panda_allegro() if cfg.with_arm else None
        self._last_good: dict[str, Any] | None = None
        self._last_good_wall = 0.0
        self._glove_session: str | None = None  # the glove publisher followed (its frames' `session`)
        self._glove_session_seen = 0.0
        self._source_lock = threading.Lock()
        self.wake = threading.Event()  # set by each new glove frame (and by stop)
        # While run() loops, a new glove frame is commanded on the bus thread that delivered it (no hand-over to
        # the loop's thread, whose wake-up would wait for the scheduler); `_tick_lock` keeps that and the loop's
        # filler commands one at a time. A frame that needs the wrist re-anchored is left to the loop (which may
        # wait for robot state). Outside run() (an in-process chain ticks in its own time) a frame only wakes.
        self._tick_lock = threading.Lock()
        self._running = False
        self._loop_must_tick = False  # the frame that woke the loop was not commanded on the bus thread
        self._last_tick_t: float | None = None
        self._prev_delivery: tuple[float, int] = (0.0, 0)  # (t_s, arrival ns) of the glove frame stored before
        self._direct_tick_s = 0.0  # how long the last command built on the bus thread took
        self._was_fresh = False
        self._glove = bus.latest(keys.GLOVE_FRAME, gate=self.check_glove_frame, on_update=self._on_glove)
        # Robot state comes at 100 Hz: 0.25 s of silence and a lower seq is a restarted robot, to re-anchor on at once.
        self._robot = bus.latest(keys.ROBOT_STATE, restart_after_s=0.25)
        # The console's clutch and finger pause (app_config extra.clutch_engaged / extra.fingers_paused); ordered per
        # publisher session like every app/config reader.
        self._config = bus.latest(keys.APP_CONFIG)
        self._clutch_engaged = True
        self._pub = bus.publisher(keys.TELEOP_COMMAND)
        self._stop = threading.Event()
        self._hand = None
        self._arm_q: np.ndarray | None = None
        self._wrist: tuple[np.ndarray, np.ndarray] | None = None
        self._glove_seq = -1
        self._glove_t_s = 0.0
        self._glove_rx_ns = 0
        self._frame_command_ns = 0  # when the first command from the current glove frame was built
        self._retarget_ns = 0  # how long retarget() took in this tick (0: no new frame)
        self._robot_sim_s: float | None = None  # the robot's sim time in its last state (it goes back on a restart)
        self._reanchor_pending = False
        self._robot_resets: int | None = None  # robot/state scene.reset_count last seen
        self._fixed_hand_base: tuple[np.ndarray, np.ndarray, np.ndarray | None] | None = None
        self.published = 0
        self.unusable_frames = 0  # schema-valid frames the wrist calibration could not use
        self._rejected_seen: dict[str, int] = {}  # glove rejections by reason at the last heartbeat
        self._ratelog = RateLimitedLog(log)
        bus.start_heartbeat(cfg.heartbeat_hz, status=self._status)

    def _status(self) -> str:
        if self._glove.get(self.cfg.stale_after_s) is not None:
            return "ok"
        # Frames that arrive but are all refused are a fault to show, not an absent glove.
        rejected = dict(self._glove.counters().get(keys.GLOVE_FRAME, {}).get("rejected", {}))
        new = {r: n - self._rejected_seen.get(r, 0) for r, n in rejected.items() if n > self._rejected_seen.get(r, 0)}
        self._rejected_seen = rejected
        if new:
            reasons = ", ".join(f"{r} {n}" for r, n in sorted(new.items(), key=lambda kv: -kv[1])[:3])
            return f"degraded: glove frames refused ({reasons})"
        return "waiting for glove"

    @property
    def commanded_glove_seq(self) -> int:
        """The seq of the glove frame the newest hand command is made from; -1 before the first."""
        return self._glove_seq

    @property
    def hand_result(self):
        """The RetargetResult the hand command is made from (the last good frame's, held while fingers are paused)."""
        return self._hand

    def stop(self) -> None:
        self._stop.set()
        self.wake.set()

    def close(self) -> None:
        """Stop the loop; the node owns nothing else (the bus is its caller's)."""
        self.stop()

    def _from_our_glove(self, frame: dict[str, Any]) -> str | None:
        """Bus gate, part 1: refuse frames that are not from the configured source and the publisher followed."""
        if self.cfg.glove_source and frame["source"] != self.cfg.glove_source:
            return "foreign.source"
        session = str(frame.get("session", ""))
        now = time.monotonic()
        with self._source_lock:  # Zenoh may deliver two publishers' frames on two threads at once
            previous, seen = self._glove_session, self._glove_session_seen
            if previous != session:
                if previous is not None and now - seen <= self.cfg.source_switch_after_s:
                    return "foreign.session"
                self._glove_session = session
            self._glove_session_seen = now
        if previous is not None and previous != session:
            log.warning("retargeter: glove publisher %r silent for %.1f s; now following %r (source %r)",
                        previous, now - seen, session, frame["source"])
        return None

    def check_glove_frame(self, _topic: str, frame: dict[str, Any]) -> str | None:
        """The glove reader's bus gate: None to accept, else the reason to refuse. Our glove only, and no frame that
        jumps more than max_jump_m from the last good one (a tracking glitch). An in-process chain calls it too."""
        foreign = self._from_our_glove(frame)
        if foreign is not None:
            return foreign
        prev = self._last_good
        if prev is None or time.monotonic() - self._last_good_wall > self.cfg.reanchor_after_s:
            return None
        # Squared distances against the squared limit: the same test as a norm, without numpy's norm per call.
        limit_sq = self.cfg.max_jump_m ** 2
        d = frame["wrist_pos"] - prev["wrist_pos"]
        if float(d @ d) > limit_sq:
            return "jump.wrist"
        d = frame["keypoints"] - prev["keypoints"]
        if float(np.einsum("ij,ij->i", d, d).max()) > limit_sq:
            return "jump.keypoints"
        return None

    def set_hand_base(self, pos: np.ndarray, quat: np.ndarray, arm_q: np.ndarray | None = None) -> None:
        """Calibrate against this hand base pose (and arm joints) instead of robot/state's: for an in-process chain
        that has no robot state stream (the task evaluation)."""
        self._fixed_hand_base = (np.asarray(pos, dtype=float), np.asarray(quat, dtype=float),
                                 None if arm_q is None else np.asarray(arm_q, dtype=float))

    def _robot_hand_base(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The robot hand base pose to calibrate against (and the arm joints it came from).

        With the arm: FK of the reported arm joints. Without it (mocap wrist): the reported hand base pose, so a
        robot started palm down is anchored palm down; the default palm-up pose only when the robot says nothing.
        """
        if self._fixed_hand_base is not None:
            return self._fixed_hand_base
        state = self._robot.get(0.5)
        if self.ik is None:  # no wait: the mocap wrist holds any pose, so the default is safe to start from
            if state is not None and state.get("hand_base_pos") is not None and state.get("hand_base_quat") is not None:
                return (np.asarray(state["hand_base_pos"], dtype=float), np.asarray(state["hand_base_quat"], dtype=float),
                        None)
            log.warning("retargeter: no hand base pose from the robot; calibrating against the default palm-up pose")
            return DEFAULT_WRIST_POS, PALM_UP_QUAT, None
        deadline = time.monotonic() + self.cfg.robot_wait_s
        while state is None and time.monotonic() < deadline and not self._stop.is_set():
            time.sleep(0.02)
            state = self._robot.get(0.5)
        if state is None:
            log.warning("retargeter: no robot state; calibrating against the arm's home pose")
            arm_q = ARM_HOME_Q.copy()
        else:
            arm_q = np.asarray(state["arm_q"], dtype=float)
        pos, quat = self.ik.fk(arm_q)
        return pos, quat, arm_q

    def _robot_was_reset(self) -> bool:
        """Whether the robot reset (a task start, Reset, another object) since the last frame: its hand is somewhere
        new, so the wrist is anchored again there rather than driven back to where the old anchor puts it."""
        state = self._robot.get(0.5)
        count = ((state or {}).get("scene") or {}).get("reset_count")
        if not isinstance(count, int) or count == self._robot_resets:
            return False
        first = self._robot_resets is None
        self._robot_resets = count
        if not first:
            log.info("retargeter: the robot reset (reset %d); wrist re-anchored to its new pose", count)
        return not first

    def operator_switches(self) -> tuple[bool, bool]:
        """(clutch engaged, fingers paused) from the newest app_config; engaged and following without a console."""
        extra = (self._config.get() or {}).get("extra") or {}
        engaged, paused = extra.get("clutch_engaged", True), extra.get("fingers_paused", False)
        return (engaged if isinstance(engaged, bool) else True), (paused if isinstance(paused, bool) else False)

    def on_frame(self, frame: dict[str, Any]) -> None:
        """A new good glove frame: retarget the hand, update the wrist target (calibrating first if needed).

        Clutch out: the wrist target holds (so does the arm) while the operator repositions; clutch in again
        re-anchors the operator's wrist at the held target, so nothing jumps. Paused fingers keep their targets.
        """
        now = time.monotonic()
        reanchor = (self._last_good is None or now - self._last_good_wall > self.cfg.reanchor_after_s
                    or self._robot_was_reset())
        engaged, paused = self.operator_switches()
        try:
            # The glove's frame time: the retargeter's filter and speed cap work in seconds, at any glove rate.
            t0 = time.perf_counter_ns()
            hand = (self._hand if (paused and self._hand is not None)
                    else self.retargeter.retarget(frame["keypoints"], t_s=float(frame["t_s"])))
            self._retarget_ns = time.perf_counter_ns() - t0
        except ValueError as exc:
            log.warning("retargeter: frame %d not retargeted: %s", frame["seq"], exc)
            return
        try:
            if engaged and not self._clutch_engaged and not reanchor and self._wrist is not None:
                self.calibration.calibrate(frame["wrist_pos"], frame["wrist_quat"], *self._wrist)
                log.info("retargeter: clutch engaged; wrist re-anchored at the held pose")
            elif not engaged and self._clutch_engaged:
                log.info("retargeter: clutch disengaged; the arm holds while the operator repositions")
            if reanchor:
                pos, quat, arm_q = self._robot_hand_base()
                self.calibration.calibrate(frame["wrist_pos"], frame["wrist_quat"], pos, quat)
                if arm_q is not None:
                    self._arm_q = arm_q
                if self._last_good is not None:
                    log.info("retargeter: glove back after %.1f s; wrist re-anchored", now - self._last_good_wall)
            wrist = (self.calibration.target(frame["wrist_pos"], frame["wrist_quat"])
                     if engaged or self._wrist is None else self._wrist)
        except ValueError as exc:  # a degenerate wrist pose the schema let through: skip the frame, keep the last
            self.unusable_frames += 1
            self._ratelog.log("wrist", "retargeter: frame %d has an unusable wrist pose: %s", frame["seq"], exc)
            return
        self._clutch_engaged = engaged
        self._hand, self._wrist = hand, wrist
        self._last_good, self._last_good_wall = frame, now
        self._glove_seq, self._glove_t_s = int(frame["seq"]), float(frame["t_s"])

    def _watch_robot(self) -> None:
        """A robot whose sim time went back was restarted or reset (its arm is at home again): re-anchor on it."""
        state = self._robot.get(0.5)
        if state is None:
            return
        t = float(state["sim_time_s"])
        if self._robot_sim_s is not None and t < self._robot_sim_s:
            self._reanchor_pending = True
        self._robot_sim_s = t

    def _reanchor_on_robot(self) -> None:
        """Calibrate the current glove wrist against the robot's pose now, so the command starts where the robot is."""
        self._reanchor_pending = False
        frame = self._last_good
        if frame is None:
            return
        pos, quat, arm_q = self._robot_hand_base()
        self.calibration.calibrate(frame["wrist_pos"], frame["wrist_quat"], pos, quat)
        if arm_q is not None:
            self._arm_q = arm_q
        self._wrist = self.calibration.target(frame["wrist_pos"], frame["wrist_quat"])
        log.info("retargeter: robot restarted or reset; wrist re-anchored on its new pose")

    def tick(self, dt_s: float) -> dict[str, Any] | None:
        """One command period: take the newest fresh frame, step the wrist IK, publish.

        Args:
            dt_s: the time since the previous command (the IK's velocity limits scale with it).
        Returns:
            the teleop_command message sent, or None when the glove is stale (or the message was refused).
        """
        loop_ns = time.monotonic_ns()
        self._watch_robot()
        frame, rx_ns = self._glove.get_stamped(self.cfg.stale_after_s)
        if frame is None:
            return None
        self._retarget_ns = 0
        if int(frame["seq"]) != self._glove_seq or float(frame["t_s"]) != self._glove_t_s:
            self.on_frame(frame)
            self._glove_rx_ns, self._frame_command_ns = rx_ns, 0
        if self._reanchor_pending:
            self._reanchor_on_robot()
        if self._hand is None or self._wrist is None:
            return None
        fields: dict[str, Any] = dict(
            glove_seq=max(self._glove_seq, 0), glove_t_s=self._glove_t_s,
            hand_q_target=self._hand.q, keypoints=self._hand.robot_keypoints,
            wrist_pos=self._wrist[0], wrist_quat=self._wrist[1],
        )
        ik_ns = 0
        if self.ik is not None and self._arm_q is not None:
            t0 = time.perf_counter_ns()
            result = self.ik.solve(self._wrist[0], self._wrist[1], self._arm_q, dt_s)
            ik_ns = time.perf_counter_ns() - t0
            self._arm_q = result.q
            fields["arm_q_target"] = result.q
        # Provenance for latency measurement (dexgen bench e2e): monotonic clock, comparable across processes on a host.
        now_ns = time.monotonic_ns()
        # How old the operator's frame is: the robot holds 200 ms after the frame, not after this command.
        fields["glove_age_s"] = max(0, now_ns - self._glove_rx_ns) / 1e9
        self._frame_command_ns = self._frame_command_ns or now_ns
        # loop_ns: this tick began (the frame's wake-up ends); work_ns: what retarget() and the wrist IK took in it.
        fields["trace"] = {"glove_rx_ns": self._glove_rx_ns, "frame_command_ns": self._frame_command_ns,
                           "command_ns": now_ns, "loop_ns": loop_ns, "work_ns": self._retarget_ns + ik_ns}
        msg = self._pub.publish(**fields)
        if msg is not None:
            self.published += 1
        return msg

    def _needs_reanchor(self) -> bool:
        return (self._reanchor_pending or self._last_good is None
                or time.monotonic() - self._last_good_wall > self.cfg.reanchor_after_s)

    def _behind(self) -> bool:
        """Whether the bus thread is behind its glove: the frame just stored came much sooner after the previous one
        than the glove made them (they queued while this thread was commanding), or the last command built here took
        longer than the glove's frame interval. Then frames are only stored, so the loop commands the newest and the
        queue drains, instead of every queued frame being commanded in turn. Both compare the glove's own t_s
        differences with this host's clock differences: no clock agreement needed."""
        frame, rx_ns = self._glove.get_stamped()
        if frame is None:
            return True
        t_s = float(frame["t_s"])
        prev_t_s, prev_rx_ns = self._prev_delivery
        self._prev_delivery = (t_s, rx_ns)
        made_apart_s = t_s - prev_t_s
        if prev_rx_ns == 0 or made_apart_s <= 0:
            return False
        return (rx_ns - prev_rx_ns) / 1e9 < 0.5 * made_apart_s or self._direct_tick_s > made_apart_s

    def _on_glove(self) -> None:
        """A new glove frame stored (on the bus thread): command it here while run() loops, else wake the loop."""
        behind = self._behind()
        if self._running and not self._stop.is_set() and not behind and not self._needs_reanchor():
            t0 = time.monotonic()
            self._timed_tick()
            self._direct_tick_s = time.monotonic() - t0
        else:
            self._loop_must_tick = True
        self.wake.set()  # the loop's next filler command comes a period after this one

    def _timed_tick(self) -> dict[str, Any] | None:
        """tick() with the IK stepped by the real time since the last command, one caller at a time."""
        period = 1.0 / self.cfg.rate_hz
        with self._tick_lock:
            now = time.monotonic()
            last = self._last_tick_t
            dt = period if last is None else min(max(now - last, 1e-4), 2 * period)
            msg = self.tick(dt)
            self._last_tick_t = now
            fresh = msg is not None
            if fresh != self._was_fresh:
                log.info("retargeter: %s", "commanding" if fresh else "glove stale or absent: not commanding")
                self._was_fresh = fresh
        return msg

    def run(self) -> None:
        """tick() at `rate_hz` until stop() (or a signal), with a heartbeat; each new glove frame at once."""
        log.info("retargeter: running at %.0f Hz (%s, config %s)", self.cfg.rate_hz,
                 "arm IK" if self.ik is not None else "mocap wrist", self.cfg.retarget_config)
        pacer = Pacer(self.cfg.rate_hz)
        self._running = True
        try:
            due = True
            while not self._stop.is_set():
                if due:
                    self._timed_tick()
                due = True
                if self.wake.wait(pacer.delay()):  # a glove frame: commanded now; the next filler a period later
                    self.wake.clear()
                    pacer.restart()
                    due, self._loop_must_tick = self._loop_must_tick, False
        finally:
            self._running = False


def serve(cfg: RetargeterNodeConfig, bus: Bus) -> None:
    node = RetargeterNode(cfg, bus)
    stop_on_signals(node.stop)
    node.run()
