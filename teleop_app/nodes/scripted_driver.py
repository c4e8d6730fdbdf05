"""Scripted target driver: publishes teleop commands that close the hand on the cube, turn the wrist and open again."""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import numpy as np

from controller.world import ARM_HOME_Q, DEFAULT_HAND_Q, PALM_UP_QUAT, HandKinematics
from controller.world.transforms import axis_angle_to_quat, quat_multiply
from controller.world.world import DEFAULT_WRIST_POS
from teleop_app.bus import Bus, keys
from teleop_app.nodes.lifecycle import run_until_stopped

log = logging.getLogger(__name__)

# Fingers curl over the 7 cm cube on the upturned palm; the thumb, fully rotated in, presses its side
# (the grasp measured in tests/controller/test_world_grasp.py).
POWER_GRASP_Q = np.array([0.0, 1.4, 0.8, 0.6] * 3 + [1.396, 0.6, 1.0, 1.0])
# Rotated 90° about the finger direction (world +x for the default wrist): thumb side underneath.
PALM_SIDEWAYS_QUAT = quat_multiply(axis_angle_to_quat([1, 0, 0], np.pi / 2), PALM_UP_QUAT)

# (phase name, duration s, hand target, wrist quaternion at the end of the phase)
SCRIPT: tuple[tuple[str, float, np.ndarray, np.ndarray], ...] = (
    ("open", 1.5, DEFAULT_HAND_Q, PALM_UP_QUAT),
    ("close", 1.5, POWER_GRASP_Q, PALM_UP_QUAT),
    ("turn sideways", 2.0, POWER_GRASP_Q, PALM_SIDEWAYS_QUAT),
    ("hold", 2.0, POWER_GRASP_Q, PALM_SIDEWAYS_QUAT),
    ("turn back", 2.0, POWER_GRASP_Q, PALM_UP_QUAT),
    ("open", 1.5, DEFAULT_HAND_Q, PALM_UP_QUAT),
)


@dataclass
class ScriptedDriverConfig:
    rate_hz: float = 50.0
    loop: bool = True


def script_targets(t_s: float, loop: bool = True) -> tuple[str, np.ndarray, np.ndarray]:
    """(phase, hand target, wrist quaternion) at script time t_s: targets ramp linearly within each phase."""
    total = sum(p[1] for p in SCRIPT)
    t = t_s % total if loop else min(t_s, total - 1e-9)
    prev_q, prev_quat = SCRIPT[-1][2], SCRIPT[-1][3]
    for name, dur, q, quat in SCRIPT:
        if t < dur:
            a = min(1.0, t / (0.6 * dur))  # reach the phase's target in its first 60 %, then hold it
            mix = (1 - a) * prev_quat + a * quat
            return name, (1 - a) * prev_q + a * q, mix / np.linalg.norm(mix)
        t -= dur
        prev_q, prev_quat = q, quat
    return SCRIPT[-1][0], SCRIPT[-1][2], SCRIPT[-1][3]


class ScriptedDriver:
    """Publishes `teleop_command` at rate_hz from SCRIPT (wrist pose for a mocap wrist, home pose for an arm)."""

    def __init__(self, cfg: ScriptedDriverConfig, bus: Bus) -> None:
        self.cfg = cfg
        self._pub = bus.publisher(keys.TELEOP_COMMAND)
        self._kin = HandKinematics()
        self._stop = threading.Event()

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        """Stop the loop; the node owns nothing else (the bus is its caller's)."""
        self.stop()

    def run(self, clock=None) -> None:
        import time

        clock = clock or time.monotonic
        start = clock()
        phase = None
        period = 1.0 / self.cfg.rate_hz
        while not self._stop.is_set():
            name, q, quat = script_targets(clock() - start, self.cfg.loop)
            if name != phase:
                log.info("driver: %s", name)
                phase = name
            self._pub.publish(
                glove_seq=0, hand_q_target=q, keypoints=self._kin.keypoints(q),
                wrist_pos=DEFAULT_WRIST_POS, wrist_quat=quat, arm_q_target=ARM_HOME_Q,
            )
            self._stop.wait(period)


def serve(cfg: ScriptedDriverConfig, bus: Bus) -> None:
    """Run the scripted driver until SIGINT/SIGTERM."""
    run_until_stopped(ScriptedDriver(cfg, bus))
