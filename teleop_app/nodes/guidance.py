"""Guidance service: at 10 Hz turns the newest teleop command into a DexGen-guided action (controller/action)."""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controller.model.guidance import (
    CommandShaper,
    GuidanceSettings,
    check_settings,
    guidance_offsets,
    guided_action,
    load_guidance_policy,
)
from controller.world import ProprioHistory
from teleop_app.bus import Bus, keys
from teleop_app.bus.counters import RateLimitedLog
from teleop_app.nodes.lifecycle import Pacer, stop_on_signals

log = logging.getLogger(__name__)



@dataclass
class GuidanceNodeConfig:
    """The controller's settings until app/config says otherwise, how often it acts and when its inputs are stale."""

    # The controller (controller.model.GuidanceSettings, the evaluations' own): checkpoint, precision, α, DDIM steps,
    # mode and how the command guides DexGen. The console's app_config replaces α, steps and mode, and (in its
    # `extra`) the command target and filter.
    guidance: GuidanceSettings = field(default_factory=GuidanceSettings)
    rate_hz: float = 10.0  # the controller's control rate (T = 2 future steps = 0.2 s)
    threads: int = 1
    stale_after_s: float = 0.2  # teleop command or robot state older than this: no action (the robot holds)
    seed: int = 0
    heartbeat_hz: float = 2.0


def settings_in_force(base: GuidanceSettings, app_config: Mapping[str, Any] | None) -> GuidanceSettings:
    """The guidance settings an app_config puts in force over the node's own: α, DDIM steps and mode, and from its
    `extra` the command target (`command_motion`) and `command_filter` when it names them. ValueError if the result
    is not a valid setting."""
    if app_config is None:
        return base
    extra = app_config.get("extra") or {}
    s = base.with_command_target(str(extra["command_motion"])) if "command_motion" in extra else base
    changes: dict[str, Any] = {"guidance_strength": float(app_config["guidance_strength"]),
                               "ddim_steps": int(app_config["ddim_steps"]), "mode": str(app_config["mode"])}
    if isinstance(extra.get("command_filter"), (int, float)) and not isinstance(extra["command_filter"], bool):
        changes["command_filter"] = float(extra["command_filter"])
    s = dataclasses.replace(s, **changes)
    check_settings(s)
    return s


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
        self.shaper = CommandShaper()  # the command filter's state: restarts with the history
        self._in_force: tuple[Any, GuidanceSettings, dict[str, Any]] = (None, cfg.guidance, cfg.guidance.to_dict())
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
        path = self.cfg.guidance.checkpoint_dir()
        try:
            check_settings(self.cfg.guidance)
            self.policy = load_guidance_policy(self.cfg.guidance, self.cfg.seed)
        except Exception as exc:  # noqa: BLE001 - bad settings or a missing/corrupt checkpoint is reported; the node
            # stays up, safe (no actions: the robot holds)
            log.error("guidance: cannot load checkpoint %s (%s); no actions will be published", path, exc)
            self._status = f"no checkpoint: {exc}"[:200]
            return
        self.policy.warm_up()  # its traces made before the first action, not during it
        self._status = "ok"
        log.info("guidance: loaded %s (%s)", path, self.cfg.guidance.precision)

    @property
    def status(self) -> str:
        """The heartbeat's status line: ok, no checkpoint (and why), degraded (and why), non-finite output."""
        return self._status

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        """Stop the loop; the node owns nothing else (the bus is its caller's)."""
        self.stop()

    def reset_history(self) -> None:
        """Start the proprioception history afresh from the next robot state (a new episode, a gap in the stream)."""
        self._history_started = False
        self.shaper.reset()

    def settings(self) -> tuple[bool, GuidanceSettings, dict[str, Any]]:
        """(assist, the guidance settings in force, the same as a dict), worked out once per app_config message.

        Raises:
            ValueError: the app_config asks for settings the controller cannot run (e.g. an unknown mode).
        """
        c = self._config.get()
        if c is not self._in_force[0]:
            s = settings_in_force(self.cfg.guidance, c)
            self._in_force = (c, s, s.to_dict())
        _, s, d = self._in_force
        return (True if c is None else bool(c["assist"])), s, d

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
            self.shaper.reset()
            self._history_started = True
        command, command_rx_ns = self._teleop.get_stamped(self.cfg.stale_after_s)
        tick_ns = time.monotonic_ns()  # work on this command starts now (the 10 Hz tick's wait ends here)
        if command is None or self.policy is None:
            return None
        t0 = time.perf_counter()
        try:
            assist, settings, settings_dict = self.settings()
            state_flat = self.history.flat()
            if assist:
                q, dx, input_offsets = guided_action(self.policy, self.shaper, settings, state_flat, state["keypoints"],
                                                     state["hand_q_target"], command["hand_q_target"])
            else:  # assist off: the raw command passes through (the paper releases objects this way)
                self.shaper.reset()  # assist back on: the filter starts from the targets the hand holds then
                input_offsets = guidance_offsets(self.policy, settings, state_flat, command["hand_q_target"],
                                                 state["keypoints"], state["hand_q_target"])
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
            assist=assist, guidance_strength=settings.guidance_strength, ddim_steps=settings.ddim_steps,
            latency_ms=latency_ms, guidance=settings_dict,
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
