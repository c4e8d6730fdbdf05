"""The teleop command as a guidance target: retargeted joint targets -> FK keypoints -> offsets Δx_input."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from controller.vocabulary import COMMAND_MOTIONS
from controller.world import HAND_Q_LOWER, HAND_Q_UPPER, NUM_KEYPOINTS, PROPRIO_STEP_DIM, HandKinematics


def check_command_motion(motion: str, squeeze: float = 0.0) -> None:
    """ValueError for an unknown command motion, or a squeeze without the inverse-dynamics motion it adds to."""
    if motion not in COMMAND_MOTIONS:
        raise ValueError(f"command_motion must be one of {COMMAND_MOTIONS}, got {motion!r}")
    if squeeze and motion != "inverse_dynamics":
        raise ValueError("command_squeeze adds to the inverse-dynamics motion: use it with "
                         "command_motion='inverse_dynamics'")


@lru_cache(maxsize=1)
def _default_kinematics() -> HandKinematics:
    return HandKinematics()


def fk_keypoints(hand_q: np.ndarray) -> np.ndarray:
    """FK keypoints (K, 3) of joint positions or targets (16,), on the hand model every part shares."""
    return _default_kinematics().keypoints(np.asarray(hand_q, dtype=np.float64))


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


def command_motion(policy, state: np.ndarray, hand_q_command: np.ndarray, keypoints: np.ndarray,
                   hand_q_target: np.ndarray, motion: str = "fk", squeeze: float = 0.0) -> np.ndarray:
    """The keypoint motion (T, K, 3) DexGen is guided by for a command, as the app and the evaluations make it.

    Args:
        policy: the DexGenPolicy (its inverse dynamics for "inverse_dynamics", its horizon for both).
        state: the proprioception history (288,); keypoints: the measured keypoints now (K, 3);
            hand_q_target: the joint targets the hand holds now (16,).
        hand_q_command: the command's joint targets (16,), clipped to the joint limits for the inverse dynamics.
        motion: one of COMMAND_MOTIONS.
        squeeze: with "inverse_dynamics", add this fraction of the standing gap FK(hand_q_target) − keypoints (the
            grasp's squeeze, which the FK offset carries whole) to the motion.
    Raises:
        ValueError: an unknown motion, squeeze without "inverse_dynamics", or what the parts refuse.
    """

    check_command_motion(motion, squeeze)
    horizon = policy.config.horizon
    if motion == "fk":
        return command_keypoint_offsets(hand_q_command, keypoints, horizon=horizon)
    q = np.clip(np.asarray(hand_q_command, dtype=np.float64), HAND_Q_LOWER, HAND_Q_UPPER)
    dx = policy.motion_for_targets(state, q)
    if squeeze:
        dx = dx + squeeze * command_keypoint_offsets(hand_q_target, keypoints, horizon=horizon)
    return dx
