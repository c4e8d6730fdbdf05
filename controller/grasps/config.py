"""Dataclass configs for grasp generation (HeuristicSample + GraspRRTExpand) and the physics hold check."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class GraspGenConfig:
    """Everything that shapes a generated grasp set; lengths in metres, angles in radians."""

    # --- HeuristicSample ---------------------------------------------------------------------------
    heuristic_fraction: float = 0.3  # share of the requested grasps drawn by HeuristicSample; RRT adds the rest
    n_contacts_choices: tuple[int, ...] = (2, 3, 4)  # the paper's random([2, 3, 4]); the thumb is always one
    surface_pool_size: int = 4096  # surface samples drawn once per object, contacts are picked from them
    opposition_cos: float = 0.3  # first finger contact: its normal must satisfy n · n_thumb < -opposition_cos
    max_aperture_m: float = 0.13  # thumb-to-finger contact distance the hand can span
    finger_spread_m: float = 0.09  # finger contacts lie within this of the first finger contact
    pose_tries: int = 24  # random orientations tried per contact set before giving up on it
    ik_tries: int = 4  # of those, the best-reaching few get IK + the collision check
    reach_tol_m: float = 0.012  # a pose is worth IK only if every tip target is this close to the reach cloud
    reach_cloud_size: int = 6000  # random joint samples per finger for the reach cloud (nearest-q IK seeds)
    # --- GraspAnalysis (net force optimization) -----------------------------------------------------
    nfo_threshold: float = 0.02  # accept when min ||sum f_i n_i||^2 (with some f_i = 1) is below this
    torque_weight: float = 0.0  # 0 = the paper's net force only; > 0 adds the torque about the centroid
    # --- Assign (IK) and NoCollision -------------------------------------------------------------------
    ik_iters: int = 60
    ik_damping: float = 0.02  # DLS lambda (m): keeps steps bounded near singular (straight) fingers
    ik_max_step_rad: float = 0.3
    ik_tol_m: float = 0.0015  # max tip-centre error to the target after IK
    penetration_tol_m: float = 0.002  # deepest allowed overlap of any hand geom with the object or the hand
    min_tip_separation_m: float = 0.026  # tip-sphere centres (r = 12 mm) at least this far apart
    # --- RandomPose / RandomSample (object position in the hand base frame) ---------------------------
    workspace_lo: tuple[float, float, float] = (0.02, -0.07, -0.05)
    workspace_hi: tuple[float, float, float] = (0.13, 0.09, 0.13)
    # --- GraspRRTExpand ---------------------------------------------------------------------------------
    rrt_step: float = 0.25  # largest move from the nearest neighbour, in the grasp metric below
    metric_w_q: float = 1.0  # per rad of hand q (L2 over the 16 joints)
    metric_w_pos: float = 10.0  # per m of object position (1 cm counts as 0.1)
    metric_w_rot: float = 1.0  # per rad of object rotation angle
    max_attempts_factor: int = 200  # give up after this many attempts per requested grasp (each stage)

    def __post_init__(self) -> None:
        if not self.n_contacts_choices or not set(self.n_contacts_choices) <= {2, 3, 4}:
            raise ValueError(f"n_contacts_choices must come from 2, 3, 4 (thumb + 1-3 fingers), "
                             f"got {self.n_contacts_choices}")
        if not 0.0 < self.heuristic_fraction <= 1.0:
            raise ValueError(f"heuristic_fraction must be in (0, 1], got {self.heuristic_fraction}")


@dataclass
class HoldCheckConfig:
    """Physics check: grasp q with squeezing targets, wrist in some orientation, simulate, see if it holds."""

    duration_s: float = 1.0
    wrist_orientation: str = "random"  # random | palm_up
    wrist_pos: tuple[float, float, float] = (0.45, 0.0, 0.6)  # high above the table so a drop is a drop
    tip_squeeze_m: float = 0.02  # assigned tips are aimed this far inside the object along -n
    joint_squeeze_rad: float = 0.0  # fingers with no contact: flexion targets + this (0 = hold still)
    max_drift_m: float = 0.03  # held: object within this of its start in the hand frame ...
    min_tips_touching: int = 2  # ... and touching at least this many fingertips at the end


@dataclass
class GraspPipelineConfig:
    """What `dexgen grasps` runs: generation, then optionally the hold check (override as gen.x=… / hold.x=…)."""

    gen: GraspGenConfig = field(default_factory=GraspGenConfig)
    hold: HoldCheckConfig = field(default_factory=HoldCheckConfig)
