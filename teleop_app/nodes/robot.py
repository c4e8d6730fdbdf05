"""Robot node: runs the MuJoCo world in real time (or faster), applies fresh, safe commands and publishes robot state."""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controller.world import World, WorldConfig
from teleop_app.bus import Bus, keys
from teleop_app.nodes.lifecycle import stop_on_signals

log = logging.getLogger(__name__)


@dataclass
class RobotNodeConfig:
    """How the robot node runs: the world, state rate, pacing and the stale-command rule."""

    world: WorldConfig = field(default_factory=WorldConfig)
    state_rate_hz: float = 100.0
    # Sim seconds per wall second: 1 = real time, 5 = five times faster (tests), 0 = as fast as possible.
    speed: float = 1.0
    # A command stream older than this (wall clock, by arrival) is stale: hold the last safe target.
    stale_after_s: float = 0.2
    # Initial assist setting, until an app/config message says otherwise.
    assist: bool = False
    # Stop after this much sim time (0 = run until stopped).
    duration_s: float = 0.0
    heartbeat_hz: float = 2.0


@dataclass
class CommandDecision:
    """What one tick applies: hand/arm targets (None = hold), the source name and whether the stream was stale."""

    hand_q: np.ndarray | None
    arm_q: np.ndarray | None
    wrist_pose: tuple[np.ndarray, np.ndarray] | None
    source: str
    stale: bool


def decide(
    teleop: dict[str, Any] | None,
    action: dict[str, Any] | None,
    config: dict[str, Any] | None,
    default_assist: bool,
) -> CommandDecision:
    """Pick the command to apply from the newest *fresh* messages (None = missing or stale).

    Assist on: the hand follows the controller's action; off: the raw teleop command. The arm (or mocap wrist)
    always follows the teleop command, since DexGen guides only the fingers. E-stop holds everything.
    """
    assist = bool(config["assist"]) if config is not None else default_assist
    if config is not None and config["estop"]:
        return CommandDecision(None, None, None, "estop", False)
    hand_msg = action if assist else teleop
    source = "controller" if assist else "teleop"
    hand_q = None if hand_msg is None else hand_msg["hand_q_target"]
    arm_q = wrist = None
    if teleop is not None:
        arm_q = teleop.get("arm_q_target")
        wrist = (teleop["wrist_pos"], teleop["wrist_quat"])
    if action is not None and assist and action.get("arm_q_target") is not None:
        arm_q = action["arm_q_target"]
    stale = hand_msg is None
    return CommandDecision(hand_q, arm_q, wrist, "hold" if stale else source, stale)


class RobotNode:
    """Owns one World and one Bus; `run()` paces physics, applies commands per `decide`, publishes state."""

    def __init__(self, cfg: RobotNodeConfig, bus: Bus) -> None:
        if cfg.state_rate_hz < 50:
            log.warning("robot: state_rate_hz=%.1f is below the 50 Hz the console expects", cfg.state_rate_hz)
        self.cfg = cfg
        self.bus = bus
        self.world = World(cfg.world)
        self._teleop = bus.latest(keys.TELEOP_COMMAND)
        self._action = bus.latest(keys.CONTROLLER_ACTION)
        self._config = bus.latest(keys.APP_CONFIG, restart_after_s=float("inf"))
        self._state_pub = bus.publisher(keys.ROBOT_STATE)
        self._stop = threading.Event()
        self._was_stale = True
        self._source = "hold"
        self._rejected_commands = 0
        self.ticks = 0
        bus.start_heartbeat(cfg.heartbeat_hz, status=lambda: self._source)

    def stop(self) -> None:
        self._stop.set()

    def _apply(self, decision: CommandDecision) -> None:
        w = self.world
        try:
            if decision.hand_q is not None:
                w.set_hand_target(decision.hand_q)
            if w.cfg.with_arm and decision.arm_q is not None:
                w.set_arm_target(decision.arm_q)
            if not w.cfg.with_arm and decision.wrist_pose is not None:
                w.set_wrist_pose(*decision.wrist_pose, interpolate=True)
        except ValueError as exc:  # schema checks make this rare; the world's own checks are the last line
            self._rejected_commands += 1
            log.warning("robot: command rejected (%s); holding the last safe target", exc)
            decision.source = "hold"
        if decision.stale != self._was_stale:
            if decision.stale:
                log.warning("robot: no fresh %s command for %.0f ms: holding the last safe target",
                            "controller" if decision.source == "hold" else decision.source,
                            self.cfg.stale_after_s * 1e3)
            else:
                log.info("robot: commands fresh again (%s)", decision.source)
            self._was_stale = decision.stale
        self._source = decision.source

    def tick(self) -> dict[str, Any]:
        """One state period: choose and apply the command, step physics, publish state."""
        max_age = self.cfg.stale_after_s
        decision = decide(
            self._teleop.get(max_age), self._action.get(max_age), self._config.get(), self.cfg.assist
        )
        self._apply(decision)
        self.world.step(1.0 / self.cfg.state_rate_hz)
        self.ticks += 1
        return self._publish_state(decision)

    def _publish_state(self, decision: CommandDecision) -> dict[str, Any]:
        w = self.world
        fields: dict[str, Any] = dict(
            sim_time_s=w.sim_time_s,
            hand_q=w.hand_q, hand_qd=w.hand_qd, hand_q_target=w.hand_target,
            keypoints=w.keypoints(),
            command_source=decision.source, stale=decision.stale,
            contacts=w.contacts_summary(),
        )
        if w.cfg.with_arm:
            fields.update(arm_q=w.arm_q, arm_q_target=w.arm_target)
        else:  # the schema always carries the arm; a mocap wrist has none, so it reports zeros
            fields.update(arm_q=np.zeros(7), arm_q_target=np.zeros(7))
        if w.object_spec is not None:
            pos, quat = w.object_pose()
            fields.update(object_name=w.object_spec.name, object_pos=pos, object_quat=quat)
        else:
            fields.update(object_name="", object_pos=np.zeros(3), object_quat=np.array([1.0, 0, 0, 0]))
        fields["contacts"]["rejected_commands"] = self._rejected_commands
        fields["contacts"]["palm_pos"] = w.palm_position().tolist()  # lets a fall detector measure object-to-palm
        return self._state_pub.publish(**fields)

    def run(self) -> None:
        """Run until stop() or duration_s of sim time; paced to `speed` × real time."""
        period_sim = 1.0 / self.cfg.state_rate_hz
        speed = self.cfg.speed
        start_wall = time.monotonic()
        start_sim = self.world.sim_time_s
        log.info("robot: running (%s, object %s, %.0f Hz state, speed %s)",
                 "arm" if self.world.cfg.with_arm else "mocap wrist", self.world.cfg.object_name,
                 self.cfg.state_rate_hz, speed or "max")
        overruns = 0
        while not self._stop.is_set():
            self.tick()
            elapsed_sim = self.world.sim_time_s - start_sim
            if self.cfg.duration_s and elapsed_sim >= self.cfg.duration_s:
                break
            if speed > 0:
                lag = time.monotonic() - (start_wall + elapsed_sim / speed)
                if lag < 0:
                    self._stop.wait(-lag)
                elif lag > 10 * period_sim:
                    overruns += 1
                    if overruns in (1, 10, 100) or overruns % 1000 == 0:
                        log.warning("robot: %.0f ms behind real time (%d overruns)", lag * 1e3, overruns)
        log.info("robot: stopped after %.2f s sim time, %d ticks", self.world.sim_time_s - start_sim, self.ticks)


def serve(cfg: RobotNodeConfig, bus: Bus) -> None:
    """Run a robot node until SIGINT/SIGTERM (or duration_s)."""
    node = RobotNode(cfg, bus)
    stop_on_signals(node.stop)
    node.run()
