"""HeuristicSample: 2-4 surface contacts (the thumb opposing the others), GraspAnalysis, RandomPose, Assign, NoCollision."""

from __future__ import annotations

import numpy as np

from controller.world.allegro import HAND_Q_LOWER, HAND_Q_UPPER
from controller.world.transforms import quat_to_matrix

from .analysis import net_force_residual
from .assign import assign_and_check, tips_separated
from .config import GraspGenConfig
from .grasp import SOURCE_HEURISTIC, Grasp, count
from .hand_model import N_FINGERS, THUMB, GraspKinematics, finger_joints
from .surface import ObjectSurface, SurfaceSamples

# The open hand (thumb at its lower limits) for fingers with no contact: out of the way in front of the palm.
OPEN_HAND_Q = np.clip(np.zeros(16), HAND_Q_LOWER, HAND_Q_UPPER)


def random_quat(rng: np.random.Generator) -> np.ndarray:
    """Uniform random rotation (w, x, y, z), w >= 0."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def sample_contact_set(pool: SurfaceSamples, n_contacts: int, cfg: GraspGenConfig,
                       rng: np.random.Generator) -> np.ndarray | None:
    """Pool indices [thumb, finger, ...]: the first finger opposes the thumb, the rest lie near the first finger."""
    pts, nrm = pool.points, pool.normals
    thumb = int(rng.integers(len(pts)))
    dist_thumb = np.linalg.norm(pts - pts[thumb], axis=1)
    opposing = np.flatnonzero((nrm @ nrm[thumb] < -cfg.opposition_cos) & (dist_thumb < cfg.max_aperture_m))
    if len(opposing) == 0:
        return None
    chosen = [thumb, int(rng.choice(opposing))]
    near = np.flatnonzero((np.linalg.norm(pts - pts[chosen[1]], axis=1) < cfg.finger_spread_m)
                          & (dist_thumb < cfg.max_aperture_m))
    for _ in range(n_contacts - 2):
        if len(near) == 0:
            return None
        chosen.append(int(rng.choice(near)))
    return np.array(chosen)


def random_pose_and_assign(kin: GraspKinematics, contacts: SurfaceSamples, cfg: GraspGenConfig,
                           rng: np.random.Generator, stats: dict | None = None) -> Grasp | None:
    """RandomPose + Assign for one contact set (contacts[0] is the thumb's).

    The paper draws a random object pose and assigns fingers by IK. A uniformly random position rarely puts
    every contact within reach, so we keep the orientations random (pose_tries of them, searched together)
    but slide the object (a few ICP-like translation steps) until the tip targets sit near the fingers' reach
    clouds, then IK from the nearest reach-cloud joint values, best-reaching orientations first.
    """
    k = len(contacts.points)
    n_try = cfg.pose_tries
    others = np.sort(rng.choice([f for f in range(N_FINGERS) if f != THUMB], size=k - 1, replace=False))
    centres_obj = contacts.points + kin.tip_radius_m * contacts.normals
    quats = np.stack([random_quat(rng) for _ in range(n_try)])
    rots = np.stack([quat_to_matrix(q) for q in quats])
    c_rot = np.einsum("tij,kj->tki", rots, centres_obj)  # (T, k, 3) tip targets relative to the object origin
    # Fingers in hand-y order (index +y, middle 0, ring -y) take the non-thumb contacts in the same order,
    # so the assignment never crosses fingers over each other.
    fingers = np.empty((n_try, k), dtype=int)
    fingers[:, 0] = THUMB
    order = np.argsort(-c_rot[:, 1:, 1], axis=1)
    np.put_along_axis(fingers[:, 1:], order, np.broadcast_to(others, (n_try, k - 1)), axis=1)
    pos = rng.uniform(cfg.workspace_lo, cfg.workspace_hi, size=(n_try, 3)) - c_rot.mean(axis=1)
    near = np.empty_like(c_rot)
    dist = np.empty((n_try, k))
    seeds = np.empty((n_try, k, 4))
    for it in range(7):
        world_targets = c_rot + pos[:, None, :]
        for f in range(N_FINGERS):
            sel = fingers == f
            if sel.any():
                dist[sel], near[sel], seeds[sel] = kin.nearest_reach(f, world_targets[sel])
        if it < 6:
            pos = pos + (near - world_targets).mean(axis=1)
    worst = dist.max(axis=1)
    for t in np.argsort(worst)[: cfg.ik_tries]:
        if worst[t] > cfg.reach_tol_m:
            break
        count(stats, "ik")
        targets = np.full((N_FINGERS, 3), np.nan)
        targets[fingers[t]] = world_targets[t]
        q0 = OPEN_HAND_Q.copy()
        for i, f in enumerate(fingers[t]):
            q0[finger_joints(f)] = seeds[t, i]
        mask = np.zeros(N_FINGERS, dtype=bool)
        mask[fingers[t]] = True
        q = assign_and_check(kin, cfg, q0, targets, mask, pos[t], quats[t], stats)
        if q is None:
            continue
        points = np.full((N_FINGERS, 3), np.nan)
        normals = np.full((N_FINGERS, 3), np.nan)
        points[fingers[t]], normals[fingers[t]] = contacts.points, contacts.normals
        return Grasp(q, pos[t].copy(), quats[t].copy(), points, normals, mask, np.nan, SOURCE_HEURISTIC)
    if worst.min() > cfg.reach_tol_m:
        count(stats, "reach_rejected")
    return None


def heuristic_sample(kin: GraspKinematics, surface: ObjectSurface, pool: SurfaceSamples, cfg: GraspGenConfig,
                     rng: np.random.Generator, stats: dict | None = None) -> Grasp | None:
    """One try of the paper's HeuristicSample loop body; None when any stage rejects."""
    n_contacts = int(rng.choice(cfg.n_contacts_choices))
    idx = sample_contact_set(pool, n_contacts, cfg, rng)
    if idx is None:
        count(stats, "no_contact_set")
        return None
    contacts = SurfaceSamples(pool.points[idx], pool.normals[idx])
    if not tips_separated(contacts.points + kin.tip_radius_m * contacts.normals, np.ones(len(idx), bool),
                          cfg.min_tip_separation_m):
        count(stats, "tips_too_close")
        return None
    residual, _ = net_force_residual(contacts.normals, contacts.points, cfg.torque_weight, surface.radius_m)
    if residual >= cfg.nfo_threshold:
        count(stats, "nfo_rejected")
        return None
    grasp = random_pose_and_assign(kin, contacts, cfg, rng, stats)
    if grasp is not None:
        grasp.nfo_residual = residual
    return grasp
