"""Guidance service: at 10 Hz turns the newest teleop command into a DexGen-guided action (controller/action)."""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.model.checkpoint import DEFAULT_CHECKPOINT_DIR
from controller.vocabulary import DEFAULT_GUIDANCE_STRENGTH
from controller.world import ProprioHistory
from teleop_app.bus import Bus, keys
from teleop_app.bus.counters import RateLimitedLog
from teleop_app.nodes.lifecycle import Pacer, stop_on_signals

log = logging.getLogger(__name__)



@dataclass
class GuidanceNodeConfig:
    """Which checkpoint, how often, and the sampling settings used until app/config says otherwise."""

    checkpoint: str = str(DEFAULT_CHECKPOINT_DIR)
    rate_hz: float = 10.0  # the controller's control rate (T = 2 future steps = 0.2 s)
    precision: str = "fp32"  # fp32 | bf16 | int8
    threads: int = 1
    stale_after_s: float = 0.2  # teleop command or robot state older than this: no action (the robot holds)
    guidance_strength: float = DEFAULT_GUIDANCE_STRENGTH  # α until app/config sets it
    ddim_steps: int = 10
    mode: str = "default"
    seed: int = 0
    heartbeat_hz: float = 2.0
    # How the command becomes the motion DexGen is guided by (controller.model.COMMAND_MOTIONS): "fk", the command's
    # FK keypoints minus the measured ones (the paper's offset), or "inverse_dynamics", the motion whose inverse
    # dynamics is the command (`DexGenPolicy.motion_for_targets`; docs/dexgen-diagnostics.md measures both).
    command_motion: str = "fk"
    # With "inverse_dynamics": add this fraction of the grasp's standing gap FK(targets) − keypoints to the motion.
    command_squeeze: float = 0.0

    def __post_init__(self) -> None:
        from controller.model import check_command_motion

        check_command_motion(self.command_motion, self.command_squeeze)


class GuidanceNode:
    """Owns one DexGenPolicy and a proprioception history rebuilt from robot state at the control rate.

    Args:
        cfg: the checkpoint, the control rate, precision, threads, staleness limit and sampling defaults.
        bus: the bus to read robot state, teleop commands and app_config from and publish controller actions on.
    """

    def __init__(self, cfg: GuidanceNodeConfig, bus: Bus) -> None:
        import torch

        torch.set_num_threads(cfg.threads)
        self.cfg = cfg
        self.bus = bus
        self.policy = None
        self._status = "no checkpoint"
        self._load_policy()
        self.history = ProprioHistory(4)
        self._history_started = False
        self._robot = bus.latest(keys.ROBOT_STATE)
        self._teleop = bus.latest(keys.TELEOP_COMMAND)
        self._config = bus.latest(keys.APP_CONFIG)  # ordered per publisher session (a restarted console is new)
        self._pub = bus.publisher(keys.CONTROLLER_ACTION)
        self._stop = threading.Event()
        self.actions = 0
        self.nonfinite = 0
        self.skipped = 0  # ticks with a command but no action (bad settings or state)
        self._ratelog = RateLimitedLog(log)
        bus.start_heartbeat(cfg.heartbeat_hz, status=lambda: self._status)

    def _load_policy(self) -> None:
        from controller.model import load_policy

        path = Path(self.cfg.checkpoint)
        try:
            self.policy = load_policy(path, precision=self.cfg.precision, seed=self.cfg.seed)
        except Exception as exc:  # noqa: BLE001 - a missing/corrupt checkpoint is reported; the node stays up, safe
            log.error("guidance: cannot load checkpoint %s (%s); no actions will be published", path, exc)
            self._status = f"no checkpoint: {exc}"[:200]
            return
        self._status = "ok"
        log.info("guidance: loaded %s (%s)", path, self.cfg.precision)

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        """Stop the loop; the node owns nothing else (the bus is its caller's)."""
        self.stop()

    def reset_history(self) -> None:
        """Start the proprioception history afresh from the next robot state (a new episode, a gap in the stream)."""
        self._history_started = False

    def _settings(self) -> tuple[bool, float, int, str]:
        c = self._config.get()
        if c is None:
            return True, self.cfg.guidance_strength, self.cfg.ddim_steps, self.cfg.mode
        return bool(c["assist"]), float(c["guidance_strength"]), int(c["ddim_steps"]), str(c["mode"])

    def tick(self) -> dict[str, Any] | None:
        """One control period: update the history from robot state, sample a guided action, publish it.

        Returns:
            the controller_action message sent, or None when there was none to send (stale robot state or
            command, assist off, a history still filling, a refused message).
        """
        state = self._robot.get(self.cfg.stale_after_s)
        if state is None:
            self._history_started = False  # a gap in the robot stream: the history must start afresh
            return None
        obs = {
            "keypoints": state["keypoints"], "hand_q": state["hand_q"], "hand_target": state["hand_q_target"],
            "control_error": state["hand_q_target"] - state["hand_q"],
        }
        if self._history_started:
            self.history.push(obs)
        else:
            self.history.reset(obs)
            self._history_started = True
        command, command_rx_ns = self._teleop.get_stamped(self.cfg.stale_after_s)
        tick_ns = time.monotonic_ns()  # work on this command starts now (the 10 Hz tick's wait ends here)
        if command is None or self.policy is None:
            return None
        from controller.model import command_motion

        assist, alpha, steps, mode = self._settings()
        t0 = time.perf_counter()
        try:
            input_offsets = command_motion(self.policy, self.history.flat(), command["hand_q_target"],
                                           state["keypoints"], state["hand_q_target"], self.cfg.command_motion,
                                           self.cfg.command_squeeze)
            if assist:
                q, dx = self.policy.act(self.history.flat(), mode, input_offsets, alpha, steps)
            else:  # assist off: the raw command passes through (the paper releases objects this way)
                q, dx = np.asarray(command["hand_q_target"], dtype=float), input_offsets
        except ValueError as exc:  # bad settings (e.g. an unknown mode) or non-finite state: skip, robot holds
            self.skipped += 1
            # Health tells the console why no action comes; the log says it at most every few seconds.
            self._status = f"degraded: no action: {exc}"[:200]
            self._ratelog.log("no_action", "guidance: no action this tick: %s", exc)
            return None
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dx))):
            self.nonfinite += 1
            self._status = f"non-finite model output ({self.nonfinite}x)"
            log.error("guidance: the model produced non-finite output; no action (the robot holds)")
            return None
        latency_ms = (time.perf_counter() - t0) * 1e3
        fields: dict[str, Any] = dict(
            command_seq=int(command["seq"]), hand_q_target=q, keypoint_offsets=dx, input_offsets=input_offsets,
            assist=assist, guidance_strength=alpha, ddim_steps=steps, latency_ms=latency_ms,
        )
        # Provenance (dexgen bench e2e): the command's trace, extended; time.monotonic_ns(), one host.
        fields["trace"] = {**(command.get("trace") or {}), "glove_seq": int(command["glove_seq"]),
                           "command_rx_ns": command_rx_ns, "tick_ns": tick_ns, "action_ns": time.monotonic_ns()}
        if command.get("arm_q_target") is not None:
            fields["arm_q_target"] = command["arm_q_target"]  # DexGen guides the fingers; the arm passes through
        # The operator's frame ages while we sample: the robot judges staleness from that frame, not from this action.
        fields["glove_age_s"] = float(command.get("glove_age_s") or 0.0) + max(0, time.monotonic_ns()
                                                                                 - command_rx_ns) / 1e9
        sent = self._pub.publish(**fields)
        if sent is not None:
            self.actions += 1
            if self._status.startswith("degraded"):
                log.info("guidance: actions again (%s resolved)", self._status)
                self._status = "ok"
        return sent

    def run(self) -> None:
        """tick() at `rate_hz` until stop() (or a signal), with a heartbeat."""
        log.info("guidance: running at %.0f Hz", self.cfg.rate_hz)
        pacer = Pacer(self.cfg.rate_hz)
        while not self._stop.is_set():
            self.tick()
            self._stop.wait(pacer.delay())


def serve(cfg: GuidanceNodeConfig, bus: Bus) -> None:
    node = GuidanceNode(cfg, bus)
    stop_on_signals(node.stop)
    node.run()
