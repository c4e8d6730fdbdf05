"""Assign and NoCollision: IK the assigned tips onto their contacts, then reject residuals and overlaps."""

from __future__ import annotations

import numpy as np

from controller.world.transforms import quat_to_matrix

from .config import GraspGenConfig
from .grasp import count
from .hand_model import GraspKinematics


def tip_targets(contact_points: np.ndarray, contact_normals: np.ndarray, object_pos: np.ndarray,
                object_quat: np.ndarray, tip_radius_m: float) -> np.ndarray:
    """Tip-sphere centres touching the contacts from outside, (4, 3) in the hand base frame."""
    rot = quat_to_matrix(object_quat)
    return (contact_points + tip_radius_m * contact_normals) @ rot.T + object_pos


def tips_separated(targets: np.ndarray, mask: np.ndarray, min_sep_m: float) -> bool:
    """Tip spheres of different fingers must not sit on top of each other."""
    pts = targets[mask]
    if len(pts) < 2:
        return True
    d = np.linalg.norm(pts[:, None] - pts[None, :], axis=2)
    return bool(d[np.triu_indices(len(pts), 1)].min() >= min_sep_m)


def assign_and_check(kin: GraspKinematics, cfg: GraspGenConfig, q0: np.ndarray, targets: np.ndarray,
                     mask: np.ndarray, object_pos: np.ndarray, object_quat: np.ndarray,
                     stats: dict | None = None) -> np.ndarray | None:
    """IK from q0; the grasp's hand q if every assigned tip is within ik_tol_m and nothing overlaps, else None."""
    q, residual = kin.solve_ik(q0, targets, mask, iters=cfg.ik_iters, damping=cfg.ik_damping,
                               max_step_rad=cfg.ik_max_step_rad, tol_m=0.1 * cfg.ik_tol_m)
    if residual[mask].max() > cfg.ik_tol_m:
        count(stats, "ik_rejected")
        return None
    if not kin.collision_free(q, object_pos, object_quat, cfg.penetration_tol_m):
        count(stats, "collision_rejected")
        return None
    return q

