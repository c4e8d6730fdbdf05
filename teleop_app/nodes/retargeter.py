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
    robot_wait_s: float = 2.0  # arm: wait this long for robot state to calibrate against (else assume home)
    position_scale: float = 1.0  # operator wrist translation -> robot hand-base translation
    heartbeat_hz: float = 2.0


class RetargeterNode:
    """Owns a Retargeter, a WristCalibration and (with an arm) a DifferentialIK; runs a fixed-rate command loop."""

    def __init__(self, cfg: RetargeterNodeConfig, bus: Bus) -> None:
        self.cfg = cfg
        self.bus = bus
        self.retargeter = Retargeter.from_config(cfg.retarget_config)
        self.calibration = WristCalibration(WristCalibrationConfig(position_scale=cfg.position_scale))
        self.ik = DifferentialIK.panda_allegro() if cfg.with_arm else None
        self._last_good: dict[str, Any] | None = None
        self._last_good_wall = 0.0
        self._wake = threading.Event()  # set by each new glove frame (and by stop)
        self._glove = bus.latest(keys.GLOVE_FRAME, gate=self._plausible, on_update=self._wake.set)
        self._robot = bus.latest(keys.ROBOT_STATE)
        # The console's clutch and finger pause (app_config extra.clutch_engaged / extra.fingers_paused).
        self._config = bus.latest(keys.APP_CONFIG, restart_after_s=float("inf"))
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
        self.published = 0
        bus.start_heartbeat(cfg.heartbeat_hz, status=self._status)

    def _status(self) -> str:
        return "ok" if self._glove.get(self.cfg.stale_after_s) is not None else "waiting for glove"

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()

    def _plausible(self, _topic: str, frame: dict[str, Any]) -> str | None:
        """Bus gate: reject a frame that jumps more than max_jump_m from the last good one (a tracking glitch)."""
        prev = self._last_good
        if prev is None or time.monotonic() - self._last_good_wall > self.cfg.reanchor_after_s:
            return None
        if np.linalg.norm(frame["wrist_pos"] - prev["wrist_pos"]) > self.cfg.max_jump_m:
            return "jump.wrist"
        if np.max(np.linalg.norm(frame["keypoints"] - prev["keypoints"], axis=1)) > self.cfg.max_jump_m:
            return "jump.keypoints"
        return None

    def _robot_hand_base(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The robot hand base pose to calibrate against (and the arm joints it came from).

        With the arm: FK of the reported arm joints. Without it (mocap wrist): the reported hand base pose, so a
        robot started palm down is anchored palm down; the default palm-up pose only when the robot says nothing.
        """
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

    def operator_switches(self) -> tuple[bool, bool]:
        """(clutch engaged, fingers paused) from the newest app_config; engaged and following without a console."""
        extra = (self._config.get() or {}).get("extra") or {}
        engaged, paused = extra.get("clutch_engaged", True), extra.get("fingers_paused", False)
        return (engaged if isinstance(engaged, bool) else True), (paused if isinstance(paused, bool) else False)

    def _on_frame(self, frame: dict[str, Any]) -> None:
        """A new good glove frame: retarget the hand, update the wrist target (calibrating first if needed).

        Clutch out: the wrist target holds (so does the arm) while the operator repositions; clutch in again
        re-anchors the operator's wrist at the held target, so nothing jumps. Paused fingers keep their targets.
        """
        now = time.monotonic()
        reanchor = self._last_good is None or now - self._last_good_wall > self.cfg.reanchor_after_s
        engaged, paused = self.operator_switches()
        try:
            if not paused or self._hand is None:
                self._hand = self.retargeter.retarget(frame["keypoints"])
        except ValueError as exc:
            log.warning("retargeter: frame %d not retargeted: %s", frame["seq"], exc)
            return
        if engaged and not self._clutch_engaged and not reanchor and self._wrist is not None:
            self.calibration.calibrate(frame["wrist_pos"], frame["wrist_quat"], *self._wrist)
            log.info("retargeter: clutch engaged; wrist re-anchored at the held pose")
        elif not engaged and self._clutch_engaged:
            log.info("retargeter: clutch disengaged; the arm holds while the operator repositions")
        self._clutch_engaged = engaged
        if reanchor:
            pos, quat, arm_q = self._robot_hand_base()
            self.calibration.calibrate(frame["wrist_pos"], frame["wrist_quat"], pos, quat)
            if arm_q is not None:
                self._arm_q = arm_q
            if self._last_good is not None:
                log.info("retargeter: glove back after %.1f s; wrist re-anchored", now - self._last_good_wall)
        if engaged or self._wrist is None:
            self._wrist = self.calibration.target(frame["wrist_pos"], frame["wrist_quat"])
        self._last_good, self._last_good_wall = frame, now
        self._glove_seq, self._glove_t_s = int(frame["seq"]), float(frame["t_s"])

    def tick(self, dt_s: float) -> dict[str, Any] | None:
        """One command period: take the newest fresh frame, step the wrist IK, publish; None when the glove is stale."""
        frame, rx_ns = self._glove.get_stamped(self.cfg.stale_after_s)
        if frame is None:
            return None
        if int(frame["seq"]) != self._glove_seq or float(frame["t_s"]) != self._glove_t_s:
            self._on_frame(frame)
            self._glove_rx_ns, self._frame_command_ns = rx_ns, 0
        if self._hand is None or self._wrist is None:
            return None
        fields: dict[str, Any] = dict(
            glove_seq=max(self._glove_seq, 0), glove_t_s=self._glove_t_s,
            hand_q_target=self._hand.q, keypoints=self._hand.robot_keypoints,
            wrist_pos=self._wrist[0], wrist_quat=self._wrist[1],
        )
        if self.ik is not None and self._arm_q is not None:
            result = self.ik.solve(self._wrist[0], self._wrist[1], self._arm_q, dt_s)
            self._arm_q = result.q
            fields["arm_q_target"] = result.q
        # Provenance for latency measurement (dexgen bench e2e): monotonic clock, comparable across processes on a host.
        now_ns = time.monotonic_ns()
        self._frame_command_ns = self._frame_command_ns or now_ns
        fields["trace"] = {"glove_rx_ns": self._glove_rx_ns, "frame_command_ns": self._frame_command_ns,
                           "command_ns": now_ns}
        msg = self._pub.publish(**fields)
        self.published += 1
        return msg

    def run(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        log.info("retargeter: running at %.0f Hz (%s, config %s)", self.cfg.rate_hz,
                 "arm IK" if self.ik is not None else "mocap wrist", self.cfg.retarget_config)
        was_fresh = False
        pacer = Pacer(self.cfg.rate_hz)
        last_t: float | None = None
        while not self._stop.is_set():
            now = time.monotonic()
            # The IK steps by the real time since the last command (a glove frame may wake the loop early).
            dt = period if last_t is None else min(max(now - last_t, 1e-4), 2 * period)
            fresh = self.tick(dt) is not None
            last_t = now
            if fresh != was_fresh:
                log.info("retargeter: %s", "commanding" if fresh else "glove stale or absent: not commanding")
                was_fresh = fresh
            if self._wake.wait(pacer.delay()):  # a new glove frame: command it now, the next filler a period later
                self._wake.clear()
                pacer.restart()


def serve(cfg: RetargeterNodeConfig, bus: Bus) -> None:
    node = RetargeterNode(cfg, bus)
    stop_on_signals(node.stop)
    node.run()
