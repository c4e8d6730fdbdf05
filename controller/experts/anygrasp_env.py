"""The Anygrasp-to-Anygrasp task on the mocap-wrist World: cached start grasp, kNN goals, paper reward, drops; batched."""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np

from controller.grasps import GraspCache, GraspGenConfig, GraspKinematics, HoldCheckConfig, squeeze_targets
from controller.grasps.heuristic import random_quat
from controller.world import HAND_Q_LOWER, HAND_Q_UPPER, PALM_UP_QUAT, World, WorldConfig, get_object
from controller.world.randomization import RandomizationConfig
from controller.world.transforms import axis_angle_to_quat, quat_angle, quat_multiply, quat_to_matrix

from .rewards import RewardConfig, total_reward

log = logging.getLogger(__name__)

PROPRIO_DIM = 288  # 4 steps x (keypoints 24, hand_q 16, hand_target 16, control_error 16)
GOAL_DIM = 3 + 6 + 16  # delta position, delta rotation (6-D: two columns of R), goal q - q
ACTOR_OBS_DIM = PROPRIO_DIM + GOAL_DIM
# Offsets into the newest proprioception step (the last 72 values of the history).
_LAST_STEP = PROPRIO_DIM - 72
LAST_HAND_Q = slice(_LAST_STEP + 24, _LAST_STEP + 40)
LAST_HAND_TARGET = slice(_LAST_STEP + 40, _LAST_STEP + 56)
TIP_KEYPOINTS = slice(4, 8)  # KEYPOINT_NAMES: 4 mid points, then the 4 tips


@dataclass
class GoalConfig:
    """Goal dynamics: kNN over a random down-sample of the cache, in the RRT grasp metric, and the reach test."""

    downsample: int = 256  # candidates drawn from the cache for each new goal (the paper's random down-sampling)
    k: int = 8  # the goal is one of the k nearest candidates in range, uniformly
    min_distance: float = 0.3  # grasp metric (1/rad q + 10/m pos + 1/rad rot): skip near-duplicates ...
    max_distance: float = 1.5  # ... and far grasps (the paper: "within a certain range")
    reach_pos_m: float = 0.015  # reached when the object is this close to the goal position (hand frame) ...
    reach_rot_rad: float = 0.35  # ... and orientation ...
    reach_hand_q_rad: float = 0.5  # ... and |q - q_goal| (L2 over 16 joints) is below this
    # A goal must be a goal: a candidate that the state at the draw already satisfies within this multiple of the
    # reach tolerances (all three at once) is refused, so holding still does not "reach" goals where the hand is.
    # 1 refuses only goals met at the draw; 2 leaves room for the drift of a grasp that is merely held; 0 is off.
    unreached_margin: float = 2.0


@dataclass
class WristConfig:
    """Random and moving wrist poses (mocap): start orientation and a smooth random motion around a home point."""

    orientation: str = "random"  # random (uniform SO(3)) | palm_up | tilted (palm up turned by <= max_tilt_rad)
    max_tilt_rad: float = 0.8
    pos: tuple[float, float, float] = (0.45, 0.0, 0.6)  # high above the table (top at 0.25 m): a drop is a drop
    moving: bool = True
    max_speed_mps: float = 0.05
    max_angular_speed_rps: float = 0.3
    pos_range_m: float = 0.05  # the wrist stays within this box half-width of `pos`
    velocity_change_prob: float = 0.1  # per control step, a new random velocity is drawn


@dataclass
class AnygraspConfig:
    """One Anygrasp-to-Anygrasp task configuration (per world; AnygraspEnv steps several of them)."""

    object_name: str = "cube_large"
    episode_len_s: float = 10.0
    control_dt_s: float = 0.1
    action_scale_rad: float = 0.1  # a in [-1, 1]^16 moves the joint targets by at most this per control step
    squeeze_m: float = 0.02  # start targets: tips aimed this far inside the object (as the hold check does)
    drop_distance_m: float = 0.20  # dropped: object origin farther than this from the palm centre (out of reach) ...
    drop_no_contact_steps: int = 2  # ... or no hand-object contact for this many control steps in a row
    # A start grasp is first held still for this long (the same wrist motion and model as the episode); one that
    # drops is redrawn (counted in `start_redraws`), so no episode starts from a grasp that cannot hold. 0 = off.
    validate_start_s: float = 2.0
    max_start_draws: int = 20
    domain_randomization: bool = True  # the paper's DR table (World's RandomizationConfig)
    # The DR table itself (its `enabled` is replaced by domain_randomization): a diagnostic can switch one
    # perturbation off (e.g. randomization.action_noise_std=0) and keep the rest as the paper has them.
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    seed: int = 0
    goal: GoalConfig = field(default_factory=GoalConfig)
    wrist: WristConfig = field(default_factory=WristConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)

    @property
    def max_steps(self) -> int:
        return max(1, round(self.episode_len_s / self.control_dt_s))


def rotation_6d(rot: np.ndarray) -> np.ndarray:
    """The continuous 6-D rotation representation: the first two columns of R."""
    return np.asarray(rot)[:, :2].T.reshape(6)


def goal_features(proprio: np.ndarray, object_pos: np.ndarray, object_quat: np.ndarray, goal_pos: np.ndarray,
                  goal_quat: np.ndarray, goal_hand_q: np.ndarray) -> np.ndarray:
    """Goal as a relative transform (hand frame): [p* - p (3), 6-D of R* R^T (6), q* - q_observed (16)], float32."""
    rot, rot_goal = quat_to_matrix(object_quat), quat_to_matrix(goal_quat)
    q_obs = np.asarray(proprio, dtype=np.float64)[LAST_HAND_Q]
    return np.concatenate([np.asarray(goal_pos) - np.asarray(object_pos), rotation_6d(rot_goal @ rot.T),
                           np.asarray(goal_hand_q) - q_obs]).astype(np.float32)


@dataclass
class StepInfo:
    """What one task step reports besides observations and reward."""

    reward_terms: dict[str, float]
    goal_reached: bool
    dropped: bool
    timeout: bool
    pos_err_m: float
    rot_err_rad: float
    hand_q_err_rad: float


class AnygraspTask:
    """One World running Anygrasp-to-Anygrasp: reset from a cached grasp, step with normalized target deltas."""

    def __init__(self, cfg: AnygraspConfig, cache: GraspCache, seed: int = 0) -> None:
        if len(cache) < 2:
            raise ValueError(f"Anygrasp-to-Anygrasp needs a grasp cache with >= 2 grasps, got {len(cache)}")
        if cache.object_name != cfg.object_name:
            raise ValueError(f"grasp cache is for {cache.object_name!r}, the task for {cfg.object_name!r}")
        self.cfg, self.cache = cfg, cache
        self.rng = np.random.default_rng(seed)
        randomization = dataclasses.replace(cfg.randomization, enabled=cfg.domain_randomization)
        self.world = World(WorldConfig(object_name=cfg.object_name, with_arm=False, control_dt_s=cfg.control_dt_s,
                                       randomization=randomization, seed=seed))
        self.kin = GraspKinematics(get_object(cfg.object_name), reach_cloud_size=0)  # tip Jacobians for the squeeze
        self._squeeze = HoldCheckConfig(tip_squeeze_m=cfg.squeeze_m)
        self._metric = GraspGenConfig()
        self.goal_index = 0
        self.start_redraws = 0  # start grasps of the last reset that dropped while held still, and were redrawn
        self.steps = 0
        self.goals_reached = 0
        self.episode_return = 0.0
        self._no_contact = 0
        self._wrist_lin = np.zeros(3)
        self._wrist_ang = np.zeros(3)
        self._tips = np.zeros((4, 3))

    # ---- episode -------------------------------------------------------------------------------
    def reset(self, start_index: int | None = None) -> None:
        """New episode: random cached grasp placed in the hand at a random wrist pose, squeezed targets, a kNN goal.

        With `validate_start_s` > 0 the start is first held still for that long; a start that drops is redrawn
        (`start_redraws` counts them) and the one kept starts exactly as its validation did (same draws)."""
        cfg, cache = self.cfg, self.cache
        self.start_redraws = 0
        for attempt in range(max(1, cfg.max_start_draws)):
            i = int(self.rng.integers(len(cache))) if start_index is None else int(start_index)
            wrist_quat = self._start_wrist_quat()
            world_seed = int(self.rng.integers(2**31))
            if cfg.validate_start_s <= 0 or start_index is not None or attempt == cfg.max_start_draws - 1:
                break
            after_draws = self.rng.bit_generator.state
            self._place(i, wrist_quat, world_seed)
            if self._holds_still(cfg.validate_start_s):
                self.rng.bit_generator.state = after_draws  # the episode replays the validated start exactly
                break
            self.start_redraws += 1
        if self.start_redraws:
            log.debug("reset: %d start grasp(s) dropped while held still; redrawn", self.start_redraws)
        self._place(i, wrist_quat, world_seed)
        self.goal_index = self.next_goal(i)

    def _place(self, i: int, wrist_quat: np.ndarray, world_seed: int) -> None:
        """Grasp i of the cache in the hand at the wrist pose, squeezed targets, counters at zero."""
        cfg, grasp = self.cfg, self.cache.grasp(i)
        wrist_pos = np.asarray(cfg.wrist.pos, dtype=float)
        obj_pos = wrist_pos + quat_to_matrix(wrist_quat) @ grasp.object_pos
        obj_quat = quat_multiply(wrist_quat, grasp.object_quat)
        self.world.reset(seed=world_seed, hand_q=grasp.hand_q, object_pose=(obj_pos, obj_quat),
                         wrist_pose=(wrist_pos, wrist_quat))
        self.world.set_hand_target(squeeze_targets(self.kin, grasp, self._squeeze))
        # World.reset filled the history with the unsqueezed targets; the policy's first action is relative to the
        # newest hand target in the history, so it must be the squeezed one (else step 1 loosens the grasp).
        self.world.history.reset(self.world.observation())
        self.steps, self.goals_reached, self.episode_return, self._no_contact = 0, 0, 0.0, 0
        self._wrist_lin = np.zeros(3)
        self._wrist_ang = np.zeros(3)
        self._tips = self.world.keypoints()[TIP_KEYPOINTS]

    def _holds_still(self, seconds: float) -> bool:
        """Keep the targets for `seconds` with the episode's wrist motion; False if the object drops meanwhile."""
        for _ in range(max(1, round(seconds / self.cfg.control_dt_s))):
            if self.cfg.wrist.moving:
                self._move_wrist()
            self.world.step()
            if self._dropped():
                return False
        return True

    def _start_wrist_quat(self) -> np.ndarray:
        w = self.cfg.wrist
        if w.orientation == "random":
            return random_quat(self.rng)
        if w.orientation == "palm_up":
            return PALM_UP_QUAT.copy()
        if w.orientation == "tilted":
            axis = self.rng.normal(size=3)
            tilt = axis_angle_to_quat(axis, self.rng.uniform(0.0, w.max_tilt_rad))
            return quat_multiply(tilt, PALM_UP_QUAT)
        raise ValueError(f"wrist orientation must be random, palm_up or tilted, got {w.orientation!r}")

    def next_goal(self, from_index: int) -> int:
        """A nearby grasp: kNN (grasp metric) from grasp `from_index` over a random down-sample of the cache, among
        the candidates that the present state does not already satisfy (`GoalConfig.unreached_margin`)."""
        g, cache = self.cfg.goal, self.cache
        n = len(cache)
        cand = self.rng.choice(n, size=min(g.downsample, n), replace=False)
        cand = cand[cand != from_index]
        cand = cand[~self.satisfied(cand, g.unreached_margin)]
        if cand.size == 0:  # every candidate is where the hand already is: widen the draw to the whole cache
            cand = np.flatnonzero(~self.satisfied(np.arange(n), g.unreached_margin))
            cand = cand[cand != from_index]
            if cand.size == 0:
                raise ValueError(f"grasp cache of {cache.object_name}: every grasp is within the reach test of the "
                                 "present state; a goal needs a cache with distinct grasps")
        m = self._metric
        dist = (m.metric_w_q * np.linalg.norm(cache.hand_q[cand] - cache.hand_q[from_index], axis=1)
                + m.metric_w_pos * np.linalg.norm(cache.object_pos[cand] - cache.object_pos[from_index], axis=1)
                + m.metric_w_rot * quat_angle(cache.object_quat[cand], cache.object_quat[from_index]))
        in_range = (dist >= g.min_distance) & (dist <= g.max_distance)
        if not in_range.any():  # a sparse cache: fall back to the nearest ones that are not near-duplicates
            in_range = dist >= g.min_distance
            if not in_range.any():
                in_range = np.ones_like(dist, dtype=bool)
        idx = np.flatnonzero(in_range)
        nearest = idx[np.argsort(dist[idx])[: g.k]]
        return int(cand[self.rng.choice(nearest)])

    def satisfied(self, indices: np.ndarray, margin: float = 1.0) -> np.ndarray:
        """(len(indices),) bool: the present true state passes the reach test of these cache grasps, with every
        tolerance multiplied by `margin`."""
        g, cache = self.cfg.goal, self.cache
        indices = np.asarray(indices, dtype=int)
        pos, quat = self.world.object_pose_in_hand()
        q = self.world.hand_q
        return ((np.linalg.norm(cache.object_pos[indices] - pos, axis=1) < margin * g.reach_pos_m)
                & (quat_angle(cache.object_quat[indices], quat) < margin * g.reach_rot_rad)
                & (np.linalg.norm(cache.hand_q[indices] - q, axis=1) < margin * g.reach_hand_q_rad))

    # ---- goal and observations -----------------------------------------------------------------
    @property
    def wrist_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """The wrist's present (linear m/s, angular rad/s) velocity in the world (it changes now and then)."""
        return self._wrist_lin.copy(), self._wrist_ang.copy()

    @property
    def goal(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The current goal grasp: object pos, quat (hand frame) and hand q."""
        c, i = self.cache, self.goal_index
        return c.object_pos[i], c.object_quat[i], c.hand_q[i]

    def goal_errors(self) -> tuple[float, float, np.ndarray]:
        """(position error m, rotation angle rad, q - q*) of the true state against the goal."""
        pos, quat = self.world.object_pose_in_hand()
        gp, gq, gh = self.goal
        return float(np.linalg.norm(pos - gp)), float(quat_angle(quat, gq)), self.world.hand_q - gh

    def actor_obs(self) -> np.ndarray:
        """Proprioception history (288) + goal relative transform (25)."""
        proprio = self.world.history.flat()
        pos, quat = self.world.object_pose_in_hand()
        return np.concatenate([proprio, goal_features(proprio, pos, quat, *self.goal)]).astype(np.float32)

    def critic_obs(self, actor_obs: np.ndarray | None = None) -> np.ndarray:
        """Full state: actor obs + object pose/velocity and goal pose (hand frame), contacts, DR draws, time left."""
        w = self.world
        actor_obs = self.actor_obs() if actor_obs is None else actor_obs
        pos, quat = w.object_pose_in_hand()
        _, hand_quat = w.hand_base_pose()
        r_hand = quat_to_matrix(hand_quat)
        _, obj_quat_world = w.object_pose()
        vel = w.object_velocity()
        lin = r_hand.T @ vel[:3]
        ang = r_hand.T @ quat_to_matrix(obj_quat_world) @ vel[3:]  # body-frame angular velocity -> hand frame
        contacts = w.contacts_summary()
        contact_bits = np.array(list(contacts["fingertip_contact"]) + [contacts["palm_contact"]], dtype=float)
        ep = w.episode
        if ep is not None:
            dr = np.concatenate([[ep.object_mass_kg, ep.object_friction, ep.object_scale, ep.hand_friction,
                                  ep.random_force_scale], ep.kp_scale, ep.kd_scale])
        else:
            dr = np.concatenate([[w.object_spec.mass_kg, 1.0, 1.0, 1.0, 0.0], np.ones(16), np.ones(16)])
        gp, gq, _ = self.goal
        time_left = 1.0 - self.steps / self.cfg.max_steps
        extra = np.concatenate([pos, quat, lin, ang, gp, gq, contact_bits, dr, [time_left]])
        return np.concatenate([actor_obs, extra]).astype(np.float32)

    # ---- step ----------------------------------------------------------------------------------
    def step(self, action: np.ndarray) -> StepInfo:
        """Apply a normalized action a in [-1, 1]^16 (clipped): targets += action_scale_rad * a, then 0.1 s of physics."""
        a = np.clip(np.asarray(action, dtype=float).reshape(16), -1.0, 1.0)
        return self.step_targets(self.world.hand_target + self.cfg.action_scale_rad * a, action=a)

    def step_targets(self, targets: np.ndarray, action: np.ndarray | None = None) -> StepInfo:
        """Apply absolute joint targets (limited to action_scale_rad from the current ones), step, score, check."""
        cfg, w = self.cfg, self.world
        current = w.hand_target
        targets = np.clip(np.asarray(targets, dtype=float).reshape(16), current - cfg.action_scale_rad,
                          current + cfg.action_scale_rad)
        if action is None:
            action = (targets - current) / cfg.action_scale_rad
        w.set_hand_target(np.clip(targets, HAND_Q_LOWER, HAND_Q_UPPER))
        if cfg.wrist.moving:
            self._move_wrist()
        w.step()
        tips = w.keypoints()[TIP_KEYPOINTS]
        tip_velocity = (tips - self._tips) / cfg.control_dt_s
        self._tips = tips
        self.steps += 1

        pos_err, rot_err, q_err = self.goal_errors()
        g = cfg.goal
        q_norm = float(np.linalg.norm(q_err))
        reached = pos_err < g.reach_pos_m and rot_err < g.reach_rot_rad and q_norm < g.reach_hand_q_rad
        dropped = self._dropped()
        timeout = self.steps >= cfg.max_steps and not dropped
        reward, terms = total_reward(pos_err, rot_err, q_err, reached, tip_velocity, w.hand_qd, w.hand_torque,
                                     action, dropped, cfg.reward)
        terms["total"] = reward
        self.episode_return += reward
        if reached:
            self.goals_reached += 1
            self.goal_index = self.next_goal(self.goal_index)
        return StepInfo(terms, reached, dropped, timeout, pos_err, rot_err, q_norm)

    def _dropped(self) -> bool:
        w = self.world
        far = np.linalg.norm(w.object_pose()[0] - w.palm_position()) > self.cfg.drop_distance_m
        self._no_contact = 0 if w.contacts_summary()["hand_object_contact"] else self._no_contact + 1
        return bool(far or self._no_contact >= self.cfg.drop_no_contact_steps)

    def _move_wrist(self) -> None:
        """Smooth random wrist motion: piecewise-constant velocities, pulled back into the box around `pos`."""
        wc, dt = self.cfg.wrist, self.cfg.control_dt_s
        if self.rng.random() < wc.velocity_change_prob:
            self._wrist_lin = _random_vector(self.rng, wc.max_speed_mps)
            self._wrist_ang = _random_vector(self.rng, wc.max_angular_speed_rps)
        pos, quat = self.world.hand_base_pose()
        home = np.asarray(wc.pos, dtype=float)
        outside = np.abs(pos + self._wrist_lin * dt - home) > wc.pos_range_m
        self._wrist_lin[outside] = -np.sign(pos - home)[outside] * np.abs(self._wrist_lin[outside])
        new_pos = pos + self._wrist_lin * dt
        speed = float(np.linalg.norm(self._wrist_ang))
        new_quat = quat if speed < 1e-9 else quat_multiply(axis_angle_to_quat(self._wrist_ang, speed * dt), quat)
        self.world.set_wrist_pose(new_pos, new_quat, interpolate=True)


def _random_vector(rng: np.random.Generator, max_norm: float) -> np.ndarray:
    v = rng.normal(size=3)
    return v / max(np.linalg.norm(v), 1e-9) * rng.uniform(0.0, max_norm)


@dataclass
class EnvStep:
    """Batched step result; `final_critic_obs` holds the pre-reset critic obs of truncated envs (for bootstrapping)."""

    actor_obs: np.ndarray  # (N, ACTOR_OBS_DIM)
    critic_obs: np.ndarray  # (N, critic_dim)
    reward: np.ndarray  # (N,)
    terminated: np.ndarray  # (N,) bool: dropped
    truncated: np.ndarray  # (N,) bool: time limit
    goal_reached: np.ndarray  # (N,) bool
    final_critic_obs: np.ndarray  # (N, critic_dim), rows valid where truncated
    episodes: list[dict] = field(default_factory=list)  # one summary per finished episode
    reward_terms: dict[str, np.ndarray] = field(default_factory=dict)


class AnygraspEnv:
    """`n_envs` AnygraspTasks stepped in a loop (one process); finished episodes reset automatically."""

    def __init__(self, cfg: AnygraspConfig, cache: GraspCache, n_envs: int = 8) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.cfg = cfg
        seeds = np.random.SeedSequence(cfg.seed).generate_state(n_envs)
        self.tasks = [AnygraspTask(cfg, cache, seed=int(s)) for s in seeds]
        self.critic_dim = 0

    @property
    def n_envs(self) -> int:
        return len(self.tasks)

    @property
    def actor_dim(self) -> int:
        return ACTOR_OBS_DIM

    def reset(self) -> tuple[np.ndarray, np.ndarray]:
        """Reset every task; (actor obs (N, 313), critic obs (N, C))."""
        actor, critic = [], []
        for t in self.tasks:
            t.reset()
            a = t.actor_obs()
            actor.append(a)
            critic.append(t.critic_obs(a))
        self.critic_dim = len(critic[0])
        return np.stack(actor), np.stack(critic)

    def step(self, actions: np.ndarray) -> EnvStep:
        """Step every task with its row of `actions` (N, 16); reset the ones whose episode ended."""
        n = self.n_envs
        actions = np.asarray(actions, dtype=float).reshape(n, 16)
        actor, critic, final = [], [], np.zeros((n, self.critic_dim), dtype=np.float32)
        reward, term, trunc, reached = (np.zeros(n), np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool))
        terms: dict[str, np.ndarray] = {}
        episodes = []
        for k, t in enumerate(self.tasks):
            info = t.step(actions[k])
            reward[k], term[k], trunc[k], reached[k] = info.reward_terms["total"], info.dropped, info.timeout, info.goal_reached
            for name, value in info.reward_terms.items():
                terms.setdefault(name, np.zeros(n))[k] = value
            if info.dropped or info.timeout:
                if info.timeout:
                    final[k] = t.critic_obs()
                episodes.append({"return": t.episode_return, "goals": t.goals_reached, "steps": t.steps,
                                 "duration_s": t.steps * self.cfg.control_dt_s, "dropped": info.dropped})
                t.reset()
            a = t.actor_obs()
            actor.append(a)
            critic.append(t.critic_obs(a))
        return EnvStep(np.stack(actor), np.stack(critic), reward, term, trunc, reached, final, episodes, terms)


def replace_config(cfg: AnygraspConfig, **changes) -> AnygraspConfig:
    """dataclasses.replace for the task config (kept for callers that build variants, e.g. styles)."""
    return dataclasses.replace(cfg, **changes)
