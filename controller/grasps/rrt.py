"""GraspRRTExpand: random sample, nearest cached grasp, a bounded step toward the sample, re-project the tips, re-check."""

from __future__ import annotations

import numpy as np

from controller.world.allegro import HAND_Q_LOWER, HAND_Q_UPPER
from controller.world.transforms import quat_angle, quat_slerp, quat_to_matrix

from .analysis import net_force_residual
from .assign import assign_and_check, tip_targets, tips_separated
from .config import GraspGenConfig
from .grasp import SOURCE_RRT, Grasp, count
from .hand_model import N_FINGERS, GraspKinematics, finger_joints
from .heuristic import random_quat
from .surface import ObjectSurface


def grasp_distance(hand_q: np.ndarray, object_pos: np.ndarray, object_quat: np.ndarray, q_ref: np.ndarray,
                   pos_ref: np.ndarray, quat_ref: np.ndarray, cfg: GraspGenConfig) -> np.ndarray:
    """w_q |q - q'| + w_pos |p - p'| + w_rot angle(R, R'): the RRT metric over hand q and the in-hand object pose."""
    return (cfg.metric_w_q * np.linalg.norm(hand_q - q_ref, axis=-1)
            + cfg.metric_w_pos * np.linalg.norm(object_pos - pos_ref, axis=-1)
            + cfg.metric_w_rot * quat_angle(object_quat, quat_ref))


def random_sample(cfg: GraspGenConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RandomSample(): hand q uniform in the limits, object position uniform in the workspace box, rotation uniform."""
    return (rng.uniform(HAND_Q_LOWER, HAND_Q_UPPER), rng.uniform(cfg.workspace_lo, cfg.workspace_hi),
            random_quat(rng))


def rrt_extend(kin: GraspKinematics, surface: ObjectSurface, hand_q: np.ndarray, object_pos: np.ndarray,
               object_quat: np.ndarray, finger_mask: np.ndarray, cfg: GraspGenConfig, rng: np.random.Generator,
               stats: dict | None = None) -> tuple[Grasp, int] | None:
    """One GraspRRTExpand iteration against the grasp set given as arrays; (new grasp, parent index) or None.

    FixContactAndCollision keeps the parent's finger assignment: each assigned tip, after the interpolation
    step, is projected onto the object surface (its new contact and normal), IK puts the tip back on it,
    and the new contacts must pass GraspAnalysis and NoCollision again. Unassigned fingers stay as in the parent.
    """
    q_s, p_s, r_s = random_sample(cfg, rng)
    dist = grasp_distance(hand_q, object_pos, object_quat, q_s, p_s, r_s, cfg)
    j = int(np.argmin(dist))
    alpha = min(1.0, cfg.rrt_step / max(float(dist[j]), 1e-9))
    mask = finger_mask[j]
    q_new = hand_q[j].copy()
    for f in np.flatnonzero(mask):
        sl = finger_joints(f)
        q_new[sl] += alpha * (q_s[sl] - q_new[sl])
    pos_new = object_pos[j] + alpha * (p_s - object_pos[j])
    quat_new = quat_slerp(object_quat[j], r_s, alpha)
    rot = quat_to_matrix(quat_new)
    # Current tip centres -> object frame -> nearest surface point and normal: the contacts this step keeps.
    tips_obj = (kin.tip_positions(q_new) - pos_new) @ rot
    proj = surface.project(tips_obj[mask])
    points = np.full((N_FINGERS, 3), np.nan)
    normals = np.full((N_FINGERS, 3), np.nan)
    points[mask], normals[mask] = proj.points, proj.normals
    residual, _ = net_force_residual(normals[mask], points[mask], cfg.torque_weight, surface.radius_m)
    if residual >= cfg.nfo_threshold:
        count(stats, "nfo_rejected")
        return None
    targets = tip_targets(points, normals, pos_new, quat_new, kin.tip_radius_m)
    if not tips_separated(targets, mask, cfg.min_tip_separation_m):
        count(stats, "tips_too_close")
        return None
    q = assign_and_check(kin, cfg, q_new, targets, mask, pos_new, quat_new, stats)
    if q is None:
        return None
    return Grasp(q, pos_new, quat_new, points, normals, mask.copy(), residual, SOURCE_RRT), j

