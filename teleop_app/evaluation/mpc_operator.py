"""The `eval tasks` "mpc" condition: the privileged MPC expert as a perfect operator (issue 23).

It plans the hand targets itself every control period (0.1 s) toward the trial's target grasp, from the true
simulator state, with no glove, retargeter or DexGen in between: how far an operator who knew the physics exactly
could get with the same start grasp, target and randomization. Its plan cost is that of `dexgen bench mpc`.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from controller.experts.anygrasp_env import GOAL_DIM, PROPRIO_DIM, AnygraspConfig


class _TrialView:
    """What the MPC reads of an AnygraspTask, for one operator-task trial: the world, the goal grasp (the trial's
    target: object pose in the hand frame and hand joints), the reach tolerances and drop distance (AnygraspConfig's
    defaults), and the wrist's velocity (the tasks' wrist stands still)."""

    def __init__(self, world, target: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        self.world = world
        self.goal = tuple(np.asarray(x, dtype=float) for x in target)
        self.cfg = AnygraspConfig(object_name=world.cfg.object_name)
        self.wrist_velocity = (np.zeros(3), np.zeros(3))


class MPCOperator:
    """The "mpc" condition's stand-in for OperatorChain: the same frame loop (`decide` then `apply` per frame of
    the operator's rate), the MPC acting on every frame that starts a control period."""

    def __init__(self, mpc, world, target, seed: int, rate_hz: float) -> None:
        self.mpc = mpc
        self.rate = rate_hz
        self.dt = 1.0 / rate_hz
        self.every = max(1, int(round(rate_hz * world.cfg.control_dt_s)))
        mpc.attach(_TrialView(world, target), seed=seed)
        # The expert protocol's arguments; the MPC reads the simulator, not these (only their shape).
        self._obs, self._goal = np.zeros(PROPRIO_DIM), np.zeros(GOAL_DIM)

    def warm_up(self) -> None:
        """Nothing to settle: no glove stream, no filter."""

    def decide(self, f: int, world) -> None:
        if f % self.every == 0:
            world.set_hand_target(self.mpc.act(self._obs, self._goal))

    def apply(self, world, decision) -> None:
        world.step(self.dt)

    def correction_mm(self) -> float:
        return 0.0

    def extra_fields(self) -> dict[str, Any]:
        stats = self.mpc.planning_stats()
        return {"plan_ms_p50": stats["plan_ms_p50"], "plan_cpu_ms_p50": stats["plan_cpu_ms_p50"]}
