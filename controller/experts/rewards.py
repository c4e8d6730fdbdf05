"""The paper's Anygrasp-to-Anygrasp reward: r = w_goal r_goal + w_style r_style + w_reg r_reg, weights in RewardConfig."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RewardConfig:
    """Weights and scales of the reward terms (units in the comments; errors are in the hand base frame)."""

    w_goal: float = 1.0
    w_style: float = 0.2
    w_reg: float = 1.0
    # r_goal = exp(-alpha_pos |dp|^2 - alpha_orn d(R, R*)) - alpha_hand |q - q*|^2 + alpha_bonus 1(reached)
    alpha_pos: float = 1000.0  # 1/m^2: 1 cm costs exp(-0.1), 3 cm exp(-0.9)
    alpha_orn: float = 2.0  # 1/rad
    alpha_hand: float = 0.1  # 1/rad^2 over the 16 joints (small: at 0.5 the step reward was < 0 and PPO learnt to drop)
    alpha_bonus: float = 10.0  # per goal reached
    # r_style = -sum_i alpha_tip_i |v_tip_i| (the paper's fingertip-velocity penalty; w_style >= 0 sets its strength)
    alpha_tip: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # s/m, fingers index, middle, ring, thumb
    # r_reg = -alpha_work |qd|^T |tau| - alpha_action |a|^2 - alpha_tau |tau|^2
    alpha_work: float = 0.02  # 1/W
    alpha_action: float = 0.01  # per unit of the normalized action in [-1, 1]^16
    alpha_tau: float = 0.01  # 1/(N m)^2
    # Our addition (not in the paper's formula): a one-off penalty when the episode ends in a drop, so that
    # ending an episode early is never cheaper than carrying on through steps with negative terms.
    drop_penalty: float = 50.0


def goal_reward(pos_err_m: float, rot_err_rad: float, hand_q_err: np.ndarray, reached: bool, cfg: RewardConfig) -> float:
    """r_goal: pose closeness in (0, 1], minus the hand-joint error, plus the bonus when the goal is reached."""
    closeness = float(np.exp(-cfg.alpha_pos * pos_err_m**2 - cfg.alpha_orn * rot_err_rad))
    return closeness - cfg.alpha_hand * float(np.sum(np.square(hand_q_err))) + cfg.alpha_bonus * float(reached)


def style_reward(tip_velocity: np.ndarray, cfg: RewardConfig) -> float:
    """r_style = -sum_i alpha_i |v_tip_i|, tip_velocity (4, 3) in m/s (hand frame)."""
    speeds = np.linalg.norm(np.asarray(tip_velocity, dtype=float).reshape(4, 3), axis=1)
    return -float(np.dot(np.asarray(cfg.alpha_tip, dtype=float), speeds))


def regularization_reward(hand_qd: np.ndarray, hand_torque: np.ndarray, action: np.ndarray, cfg: RewardConfig) -> float:
    """r_reg = -alpha_work |qd|.|tau| - alpha_action |a|^2 - alpha_tau |tau|^2."""
    qd, tau, a = (np.asarray(x, dtype=float) for x in (hand_qd, hand_torque, action))
    return -(cfg.alpha_work * float(np.abs(qd) @ np.abs(tau)) + cfg.alpha_action * float(a @ a)
             + cfg.alpha_tau * float(tau @ tau))


def total_reward(pos_err_m: float, rot_err_rad: float, hand_q_err: np.ndarray, reached: bool,
                 tip_velocity: np.ndarray, hand_qd: np.ndarray, hand_torque: np.ndarray, action: np.ndarray,
                 dropped: bool, cfg: RewardConfig) -> tuple[float, dict[str, float]]:
    """The weighted sum and its unweighted terms (goal, style, reg, drop) for logging."""
    terms = {
        "goal": goal_reward(pos_err_m, rot_err_rad, hand_q_err, reached, cfg),
        "style": style_reward(tip_velocity, cfg),
        "reg": regularization_reward(hand_qd, hand_torque, action, cfg),
        "drop": -cfg.drop_penalty * float(dropped),
    }
    reward = cfg.w_goal * terms["goal"] + cfg.w_style * terms["style"] + cfg.w_reg * terms["reg"] + terms["drop"]
    return reward, terms
