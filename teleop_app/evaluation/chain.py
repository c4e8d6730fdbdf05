"""The teleop chain after the glove, in one process and in simulated time: the real node classes (retargeter,
guidance, the robot node's decision, limits and state) on MemoryBuses, fed through their public calls."""
from __future__ import annotations

import math

import numpy as np

from teleop_app.bus import MemoryBus, keys
from teleop_app.nodes.retargeter import RetargeterNode, RetargeterNodeConfig
from teleop_app.nodes.robot import apply_safe_targets, decide, world_state_fields
from teleop_app.nodes.robot_safety import RobotLimits, SafetyConfig
from web.settings import ConsoleSettings

from .operator_episodes import TasksEvalConfig, current_worker


class OperatorChain:
    """One episode's teleop chain after the glove, the real node classes on an in-memory bus: glove frames (with the
    operator's latency and drops) → RetargeterNode tick → [GuidanceNode tick at 10 Hz] → the robot node's `decide`.
    Shared by the single-stage and the staged episodes."""

    def __init__(self, cfg: TasksEvalConfig, glove, assisted: bool, seed: int,
                 hand_base: tuple[np.ndarray, np.ndarray]) -> None:
        self.cfg, self.glove, self.assisted = cfg, glove, assisted
        self.bus = MemoryBus()
        self.node = RetargeterNode(RetargeterNodeConfig(with_arm=False, reanchor_after_s=math.inf), self.bus)
        self.node.set_hand_base(*hand_base)  # what robot/state would say at start
        g = cfg.guidance
        # As the console sends it: α, steps and mode, and the command target and filter in `extra`.
        self.app_config = ConsoleSettings(
            assist=assisted, guidance_strength=g.guidance_strength, ddim_steps=g.ddim_steps, mode=g.mode,
            command_motion=g.command_motion, command_filter=g.command_filter,
        ).app_config_fields(extra_fields=("command_motion", "command_filter"))
        self.limits: RobotLimits | None = None  # the robot node's limits, from the world's targets at the first frame
        self.gnode = None
        if assisted:
            self.gnode, self.gbus = current_worker().guidance()
            self.gnode.reset_history()
            self.gnode.policy.reseed(seed)
            self.gbus.put(keys.APP_CONFIG, self.app_config)
        op = cfg.operator
        self.rate = op.rate_hz
        self.dt = 1.0 / self.rate
        self.lag = int(round(op.latency_s * self.rate))
        self.warm = int(round(cfg.warmup_s * self.rate))
        self.guidance_every = max(1, int(round(self.rate / 10.0)))  # the guidance node's 10 Hz
        self.action = None
        self.corrections: list[float] = []  # mean ‖Δx − Δx_input‖ per keypoint of each DexGen action

    def deliver(self, k: int) -> None:
        """Frame k of the glove stream (capture time k/rate − warmup) arrives `lag` frames later, unless dropped."""
        kc = k - self.lag
        if kc < 0 or self.glove.dropped(kc):
            return
        msg = self.glove.sample(kc / self.rate - self.cfg.warmup_s, seq=kc).to_message()
        if self.node.check_glove_frame(keys.GLOVE_FRAME, msg) is None:  # the bus gate of the node's glove reader
            self.bus.put(keys.GLOVE_FRAME, msg)

    def warm_up(self) -> None:
        """The stream was running before the trial started: the retargeter's filter has settled."""
        for k in range(self.warm):
            self.deliver(k)
            self.node.tick(self.dt)

    def decide(self, f: int, world):
        """Frame f of the trial through the chain: the robot node's decision for this physics step."""
        self.deliver(self.warm + f)
        command = self.node.tick(self.dt)
        if self.gnode is not None and f % self.guidance_every == 0:
            self.gbus.put(keys.ROBOT_STATE, world_state_fields(world))  # as the robot publishes it
            self.gbus.put(keys.TELEOP_COMMAND, command)
            out = self.gnode.tick()
            if out is not None:
                self.action = out
                offsets = out["keypoint_offsets"] - out["input_offsets"]
                self.corrections.append(float(np.linalg.norm(offsets, axis=-1).mean()))
        return decide(command, self.action, self.app_config, default_assist=self.assisted)

    def apply(self, world, decision) -> None:
        """The decision through the robot node's limits (joint range, rated speed, wrist box and speed, the resume
        ramp) into the world, then one physics step of a frame."""
        if self.limits is None:
            self.limits = RobotLimits(SafetyConfig(), world, self.dt)
        safe = self.limits.apply(decision.hand_q, decision.arm_q, decision.wrist_pose, world.cfg.with_arm,
                                 world.sim_time_s)
        apply_safe_targets(world, safe)
        world.step(self.dt)
        self.limits.commit()

    def limit_counts(self) -> dict[str, int]:
        """Frames on which each robot limit changed a target (RobotLimits.counts), none before the first frame."""
        return {} if self.limits is None else {k: v for k, v in self.limits.counts.items() if v}

    def correction_mm(self) -> float:
        return 1e3 * float(np.mean(self.corrections)) if self.corrections else 0.0

    def extra_fields(self) -> dict:
        """Condition-specific fields of the episode record (none for the teleop chain)."""
        return {}
