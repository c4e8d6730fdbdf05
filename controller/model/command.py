"""The teleop command as a guidance target: retargeted joint targets -> FK keypoints -> offsets Δx_input."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from controller.world import NUM_KEYPOINTS, PROPRIO_STEP_DIM, HandKinematics

# How a command (joint targets) becomes the motion DexGen is guided by: "fk", FK(command) − current keypoints
# (`command_keypoint_offsets`, the paper's offset); "inverse_dynamics", the motion whose inverse dynamics is the
# command (`DexGenPolicy.motion_for_targets`).
COMMAND_MOTIONS: tuple[str, ...] = ("fk", "inverse_dynamics")


@lru_cache(maxsize=1)
def _default_kinematics() -> HandKinematics:
    return HandKinematics()


def current_keypoints_from_state(state: np.ndarray) -> np.ndarray:
    """The newest keypoints (K, 3) in a flat proprioception history (oldest step first, keypoints lead each step)."""
    state = np.asarray(state)
    if state.ndim != 1 or state.size % PROPRIO_STEP_DIM:
        raise ValueError(f"state must be a flat history of {PROPRIO_STEP_DIM}-value steps, got {state.shape}")
    return state[-PROPRIO_STEP_DIM:][:NUM_KEYPOINTS * 3].reshape(NUM_KEYPOINTS, 3).astype(np.float64)


def command_keypoint_offsets(hand_q_command: np.ndarray, current_keypoints: np.ndarray, horizon: int = 2, *,
                             profile: str = "repeat", kinematics: HandKinematics | None = None) -> np.ndarray:
    """Δx_input (T, K, 3) in metres: FK(commanded joint targets) − current keypoints, over the T future steps.

    profile "repeat" uses the full offset at every step (the paper's Dist compares each Δx_i with one Δx_input);
    "interpolate" ramps it linearly, reaching the command at the horizon (i/T for i = 1..T).
    """
    q = np.asarray(hand_q_command, dtype=np.float64)
    x = np.asarray(current_keypoints, dtype=np.float64)
    if q.shape != (16,) or x.shape != (NUM_KEYPOINTS, 3):
        raise ValueError(f"expected q (16,) and keypoints ({NUM_KEYPOINTS}, 3), got {q.shape} and {x.shape}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(x))):
        raise ValueError("command or keypoints contain non-finite values")
    target = (kinematics or _default_kinematics()).keypoints(q)
    offset = target - x
    if profile == "repeat":
        weights = np.ones(horizon)
    elif profile == "interpolate":
        weights = np.arange(1, horizon + 1) / horizon
    else:
        raise ValueError(f"unknown profile {profile!r} (repeat, interpolate)")
    return weights[:, None, None] * offset[None]
