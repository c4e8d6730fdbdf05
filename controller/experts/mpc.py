"""A sampling-based predictive controller (MPC) for Anygrasp-to-Anygrasp on the world's own MuJoCo model.

Privileged: it reads the simulator state of the task it is attached to (object pose and velocity, the wrist's
motion, the domain-randomized model itself) and plans on copies of it with `mujoco.rollout` (native threads, no
Python step loop). Predictive sampling, as in MuJoCo MPC's Allegro cube task: each control step, `rollouts` candidate
plans of joint-target steps over `horizon_steps` control periods are rolled out from the current state, scored by a
cost on the object's pose against the goal grasp, the object's velocity against the hand, the fingers against the
goal's joints and the size of the steps, and the first step of the cheapest plan is applied. The candidates always
include holding the targets, the previous best plan shifted by one step, a scripted step toward the goal's joints and a
tightening of the grasp, so within its model the plan is never worse than holding still or the scripted expert.

Robust mode (`noise_draws` K >= 1): every candidate is rolled out under the same K draws of the task's own action
noise (its std and redraw period read from the world's randomization config; common random numbers, so candidates
are compared on equal luck), and scored by the mean cost over the draws plus `risk_lambda` x the std of the safety
terms (velocity, slip, grip, drop). The grip is a constraint too: a plan whose grip falls below a floor (a fraction of
the start grasp's), that loses a fingertip contact the present state has or that drops the object is ranked after
every plan that keeps all three (among such plans only the size of the violation counts), so goal progress only
counts among plans that keep the grasp.
"""
from __future__ import annotations

import copy
import logging
import time
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from controller.grasps.hold import CLOSING_DIRECTION
from controller.world import HAND_Q_LOWER, HAND_Q_UPPER
from controller.world.allegro import PALM_CENTER_M
from controller.world.transforms import quat_multiply

log = logging.getLogger(__name__)

MPC_EXPERT = "mpc"  # the expert name (`--set expert=mpc`)


@dataclass
class MPCConfig:
    """Planner size and cost weights. Errors are scaled by the reach test's tolerances, so 1 means 'at the edge'."""

    rollouts: int = 8  # candidate plans per control step (MuJoCo MPC's Allegro task: 25; 2 cores bound us)
    horizon_steps: int = 2  # control periods (0.1 s each) planned ahead: 0.2 s (MuJoCo MPC: 0.25 s)
    noise_rad: float = 0.04  # std of the Gaussian perturbation of each planned target step
    max_step_rad: float = 0.1  # per joint and control step (the task's action_scale_rad)
    threads: int = 1  # mujoco.rollout threads (evaluation workers are processes already: one each)
    # cost weights, each on a term of order 1 at the reach tolerance
    w_pos: float = 1.0  # (object position error / 15 mm)^2
    w_rot: float = 0.5  # (object orientation error / 0.35 rad)^2
    w_hand: float = 0.5  # (|q - q_goal| / 0.5 rad)^2
    w_vel: float = 4.0  # (object speed relative to the hand / 0.1 m/s)^2 + (relative spin / 2 rad/s)^2
    w_drop: float = 200.0  # the object within drop_margin_m of the task's drop distance from the palm (falling out)
    drop_margin_m: float = 0.04
    # grip: how hard the fingers press, sum over joints of (target - q) along the closing direction. A finger that
    # moves freely reaches its target (no press); one stopped by the object presses. Below grip_min_rad it costs.
    w_grip: float = 4.0
    grip_min_rad: float = 2.0  # ROBUST_MPC asks 0.6 (2 rad squeezed grasps out without perturbations: diagnostics)
    w_reach: float = 5.0  # bonus (negative cost) for a state that passes the task's reach test of the goal
    w_action: float = 0.1  # (target step / max_step_rad)^2 per joint, mean over joints
    terminal_weight: float = 3.0  # the last state of the horizon counts this many times
    # the scripted candidate: close this fraction of the gap to the goal's joints (+ squeeze) per step
    scripted_gain: float = 0.5
    scripted_squeeze_rad: float = 0.15
    tighten_rad: float = 0.05  # the tighten candidate's step along the fingers' closing direction
    # robust planning: K draws of the task's action noise per plan (0: the mean target only). Off by default: the
    # robust settings (ROBUST_MPC) held longer on seeds 0-5 but failed their confirmation on 100-107 (diagnostics)
    noise_draws: int = 0
    risk_lambda: float = 0.0  # + lambda x std over the draws of the safety terms (velocity, slip, grip, drop)
    # slip: (object displacement in the hand frame since now / slip_scale_m)^2 per period; sees a slip as it starts
    w_slip: float = 0.0
    slip_scale_m: float = 0.005
    # the grip constraint: a plan is infeasible if its grip (mean over draws) falls below
    # max(grip_floor_frac x the start grasp's grip, grip_floor_rad) in any period, ...
    grip_floor_frac: float = 0.0
    grip_floor_rad: float = 0.0
    keep_contacts: bool = False  # ... or if it loses a fingertip contact the present state has (at the horizon's end)
    # the planning model's physics timestep (0: the world's own); 0.004 costs ~1/1.5 of 0.002 (bench mpc_physics)
    plan_timestep_s: float = 0.0


# The robust planner of docs/dexgen-diagnostics.md as MPCConfig overrides (`eval diagnose`'s `mpc` and `variants`,
# `bench mpc`'s `mpc` and `compare`): 4 draws of the task's action noise, risk 1, a 4 ms planning step, the
# grip floor at 0.8 x the start grasp's, fingertip contacts kept, the grip term asking 0.6 rad, the slip term.
ROBUST_MPC: tuple[str, ...] = ("noise_draws=4", "risk_lambda=1", "plan_timestep_s=0.004", "grip_floor_frac=0.8",
                               "keep_contacts=true", "grip_min_rad=0.6", "w_slip=1")

_CONTROL_SPEC = int(mujoco.mjtState.mjSTATE_CTRL.value | mujoco.mjtState.mjSTATE_MOCAP_POS.value
                    | mujoco.mjtState.mjSTATE_MOCAP_QUAT.value | mujoco.mjtState.mjSTATE_XFRC_APPLIED.value)
_FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS.value


def _offset(m: mujoco.MjModel, spec: int, part: mujoco.mjtState) -> int:
    """Where `part` starts in a state vector of `spec`: components are laid out in the order of their bits."""
    return mujoco.mj_stateSize(m, spec & (part.value - 1))


def action_noise_model(world) -> tuple[float, float]:
    """(std in rad, redraw period in s) of the action noise the world adds to its hand targets: World.step draws
    N(0, std) per joint once per call, and a task steps its world once per control period."""
    dr = world.cfg.randomization
    return (float(dr.action_noise_std) if dr.enabled else 0.0), float(world.cfg.control_dt_s)


def _quat_from_rotvec(v: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = v / angle
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def _batch_quat_conj_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """conj(a) ⊗ b for stacks (..., 4)."""
    w1, x1, y1, z1 = a[..., 0], -a[..., 1], -a[..., 2], -a[..., 3]
    w2, x2, y2, z2 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)


def _batch_rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q)^T v for stacks q (..., 4), v (..., 3)."""
    w, u = q[..., :1], -q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


class MPCExpert:
    """The privileged MPC expert: `attach(task)` once per task, then `act(obs, goal)` as every expert does.

    `act` ignores its arguments' content beyond their shape (the expert protocol) and plans from the attached task's
    true simulator state toward the task's current goal grasp. Planning cost per call is in `last_plan_ms`.
    """

    def __init__(self, object_name: str = "cube_large", cfg: MPCConfig | None = None, seed: int = 0) -> None:
        self.object_name = object_name
        self.cfg = cfg or MPCConfig()
        if self.cfg.rollouts < 4 or self.cfg.horizon_steps < 1:
            raise ValueError(f"MPC needs rollouts >= 4 and horizon_steps >= 1, got {self.cfg.rollouts}, "
                             f"{self.cfg.horizon_steps}")
        if self.cfg.noise_draws < 0 or self.cfg.risk_lambda < 0 or self.cfg.plan_timestep_s < 0:
            raise ValueError(f"MPC needs noise_draws, risk_lambda and plan_timestep_s >= 0, got "
                             f"{self.cfg.noise_draws}, {self.cfg.risk_lambda}, {self.cfg.plan_timestep_s}")
        self.rng = np.random.default_rng(seed)
        self.task = None
        self._runner = mj_rollout.Rollout(nthread=self.cfg.threads if self.cfg.threads > 1 else 0)
        self._datas: list[mujoco.MjData] = []
        self._plan: np.ndarray | None = None
        self._model_id = None
        self._plan_model: mujoco.MjModel | None = None
        self._contact_data: mujoco.MjData | None = None
        self._contact_model_id = None
        self._start_grip: float | None = None
        self.last_plan_ms = 0.0
        self.last_violation = 0.0  # the chosen plan's (0: it keeps the grasp constraint)
        self.last_noise: np.ndarray | None = None  # the action-noise draws the last plan was scored under
        self.plan_ms: list[float] = []
        self.last_plan_cpu_ms = 0.0
        self.plan_cpu_ms: list[float] = []

    def attach(self, task, seed: int | None = None) -> None:
        """Plan for this AnygraspTask (its world's model, state, wrist motion and goal) from now on; `seed` reseeds
        the plan noise (an episode's plans then do not depend on which worker ran the episodes before it)."""
        self.task = task
        self._plan = None
        self.plan_ms = []
        self.plan_cpu_ms = []
        if seed is not None:
            self.rng = np.random.default_rng([seed, 23])
        self._start_grip = None  # the start grasp's, settled: set at the first plan
        w = task.world
        if self.cfg.plan_timestep_s > 0:
            # a copy, refreshed every attach: the world re-randomizes its model in place at each reset
            self._plan_model = copy.copy(w.model)
            self._plan_model.opt.timestep = self.cfg.plan_timestep_s
            self._datas = [mujoco.MjData(self._plan_model) for _ in range(max(1, self.cfg.threads))]
            self._model_id = None
        elif self._model_id != id(w.model):
            self._plan_model = None
            self._datas = [mujoco.MjData(w.model) for _ in range(max(1, self.cfg.threads))]
            self._model_id = id(w.model)
        if self._contact_model_id != id(w.model):
            self._contact_data = mujoco.MjData(w.model)
            self._contact_model_id = id(w.model)

    def close(self) -> None:
        self._runner.close()

    # ---- the expert protocol -------------------------------------------------------------------------------------
    def act(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        if self.task is None:
            raise RuntimeError("MPCExpert.act before attach(task): the MPC expert plans on a task's simulator state")
        if np.asarray(obs).ndim != 1:
            raise ValueError("MPCExpert plans for one task: obs must be one proprioception history (288,)")
        t0, c0 = time.perf_counter(), time.thread_time()
        targets = self._plan_step()
        self.last_plan_ms = 1e3 * (time.perf_counter() - t0)
        # CPU time of this thread (mujoco.rollout runs in it with threads=1): what the plan costs one core, whatever
        # else the machine runs
        self.last_plan_cpu_ms = 1e3 * (time.thread_time() - c0)
        self.plan_ms.append(self.last_plan_ms)
        self.plan_cpu_ms.append(self.last_plan_cpu_ms)
        return targets

    # ---- planning ------------------------------------------------------------------------------------------------
    @property
    def plan(self) -> np.ndarray | None:
        """The last chosen plan (horizon × 16 target steps), None before the first."""
        return self._plan

    @property
    def plan_model(self) -> mujoco.MjModel:
        """The model the rollouts run on: the world's, or its copy at the planning timestep."""
        return self._plan_model if self._plan_model is not None else self.task.world.model

    def candidates(self, current: np.ndarray, goal_q: np.ndarray) -> np.ndarray:
        """(N, H, 16) target steps: hold, the shifted previous plan, the scripted step, and noisy variants."""
        c, h = self.cfg, self.cfg.horizon_steps
        hold = np.zeros((h, 16))
        scripted = np.zeros((h, 16))
        t = current.copy()
        desired = goal_q + c.scripted_squeeze_rad * CLOSING_DIRECTION
        for k in range(h):
            step = np.clip(c.scripted_gain * (desired - t), -c.max_step_rad, c.max_step_rad)
            t = np.clip(t + step, HAND_Q_LOWER, HAND_Q_UPPER)
            scripted[k] = step
        prev = hold if self._plan is None else np.concatenate([self._plan[1:], self._plan[-1:]], axis=0)
        # tighten: every finger pressed further along its closing direction (a grasp that slips holds firmer)
        tighten = np.broadcast_to(c.tighten_rad * CLOSING_DIRECTION, (h, 16))
        base = [hold, prev, scripted, tighten]
        n_noisy = max(0, c.rollouts - len(base))
        centres = np.stack([prev if i % 2 == 0 else scripted for i in range(n_noisy)] or [hold])[:n_noisy]
        noisy = centres + self.rng.normal(0.0, c.noise_rad, size=centres.shape)
        plans = np.concatenate([np.stack(base), noisy], axis=0)
        return np.clip(plans, -c.max_step_rad, c.max_step_rad)

    def _plan_step(self) -> np.ndarray:
        task = self.task
        current = task.world.hand_target
        goal_pos, goal_quat, goal_q = task.goal
        plans = self.candidates(current, goal_q)
        # Absolute targets per control period, clipped to the joint range as World.set_hand_target does; the steps
        # the hand will really be asked for are what the action cost sees.
        targets = np.clip(current + np.cumsum(plans, axis=1), HAND_Q_LOWER, HAND_Q_UPPER)  # (N, H, 16)
        plans = np.diff(np.concatenate([np.broadcast_to(current, (len(plans), 1, 16)), targets], axis=1), axis=1)
        noise = self.last_noise = self.noise_draws()
        qpos, qvel = self.predict(targets, noise)  # (N·K, H, ·), plan-major
        n, k = len(plans), 1 if noise is None else len(noise)
        now = self.state_now()
        terms = self.terms(qpos, qvel, np.repeat(targets, k, axis=0), (goal_pos, goal_quat, goal_q), start=now)
        cost = self.robust_cost(terms, plans, k)
        violation = self.violation(terms, qpos, k, now) if self.constrained else np.zeros(n)
        best = int(np.lexsort((cost, violation))[0])  # plans that keep the grasp first, then by cost
        self.last_violation = float(violation[best])
        self._plan = plans[best]
        return targets[best, 0]

    @property
    def constrained(self) -> bool:
        c = self.cfg
        return c.grip_floor_frac > 0 or c.grip_floor_rad > 0 or c.keep_contacts

    def noise_draws(self) -> np.ndarray | None:
        """(K, H, 16) draws of the task's action noise for this control step, one per control period of the
        horizon (the world redraws once per period), the same for every candidate; None without robust planning
        or without action noise in the task."""
        c = self.cfg
        std, period = action_noise_model(self.task.world)
        if c.noise_draws == 0 or std == 0.0:
            return None
        if abs(period - self.task.world.cfg.control_dt_s) > 1e-9:
            raise RuntimeError(f"action noise redrawn every {period} s, the planner's periods are control periods")
        return self.rng.normal(0.0, std, size=(c.noise_draws, c.horizon_steps, 16))

    def state_now(self) -> dict:
        """The present state's object position in the hand frame, grip and fingertip contacts."""
        w = self.task.world
        lay = w.layout
        p_h, _ = w.object_pose_in_hand()
        grip = float((w.hand_target - w.hand_q) @ CLOSING_DIRECTION)
        tips = np.array(w.contacts_summary()["fingertip_contact"], dtype=bool)
        return {"pos_in_hand": p_h, "grip": grip, "tips": tips, "n_tips": len(lay.fingertip_geoms)}

    def predict(self, targets: np.ndarray, noise: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Roll the attached task's world out from its present state under hand targets (N, H, 16), one row per
        control period: qpos (N·K, H, nq) and qvel (N·K, H, nv) at the end of each period, plan-major (row
        n·K + k is plan n under noise draw k; K = 1 without `noise`).

        `noise` (K, H, 16): action noise added to every plan's targets (then clipped to the joint range, as the
        world does), the same draws for every plan. The wrist's mocap pose moves on at its present velocity
        (linearly over each period, as the task moves it); the random force on the object stays as it is now."""
        task = self.task
        w = task.world
        m = self._plan_model if self._plan_model is not None else w.model
        d, lay = w.data, w.layout
        if noise is not None:
            targets = np.clip(targets[:, None] + noise[None], HAND_Q_LOWER, HAND_Q_UPPER).reshape(-1, *targets.shape[1:])
        n, h = targets.shape[:2]
        sub = max(1, round(w.cfg.control_dt_s / m.opt.timestep))
        nstep = h * sub
        control = np.empty((n, nstep, mujoco.mj_stateSize(m, _CONTROL_SPEC)))
        base = np.empty(control.shape[-1])
        mujoco.mj_getState(w.model, d, base, _CONTROL_SPEC)
        control[:] = base
        ctrl0 = _offset(m, _CONTROL_SPEC, mujoco.mjtState.mjSTATE_CTRL)
        control[:, :, ctrl0 + lay.hand_actuators] = np.repeat(targets, sub, axis=1)
        if lay.mocap is not None:
            lin, ang = task.wrist_velocity
            dt = m.opt.timestep
            p0, q0 = d.mocap_pos[lay.mocap].copy(), d.mocap_quat[lay.mocap].copy()
            k = np.arange(1, nstep + 1)[:, None] * dt
            off = _offset(m, _CONTROL_SPEC, mujoco.mjtState.mjSTATE_MOCAP_POS) + 3 * lay.mocap
            control[:, :, off:off + 3] = p0 + lin * k
            offq = _offset(m, _CONTROL_SPEC, mujoco.mjtState.mjSTATE_MOCAP_QUAT) + 4 * lay.mocap
            control[:, :, offq:offq + 4] = np.stack([quat_multiply(_quat_from_rotvec(ang * t), q0) for t in k[:, 0]])
        state0 = np.empty(mujoco.mj_stateSize(m, _FULLPHYSICS))
        mujoco.mj_getState(w.model, d, state0, _FULLPHYSICS)
        states, _ = self._runner.rollout(m, self._datas, state0[None], control, control_spec=_CONTROL_SPEC,
                                         initial_warmstart=d.qacc_warmstart[None].copy())
        s = states[:, sub - 1::sub]  # the state at the end of each control period: (N, H, nstate)
        q0 = _offset(m, _FULLPHYSICS, mujoco.mjtState.mjSTATE_QPOS)
        v0 = _offset(m, _FULLPHYSICS, mujoco.mjtState.mjSTATE_QVEL)
        return s[..., q0:q0 + m.nq], s[..., v0:v0 + m.nv]

    def terms(self, qpos: np.ndarray, qvel: np.ndarray, targets: np.ndarray, goal, start: dict | None = None) -> dict:
        """The weighted cost terms (M, H) of M rolled-out trajectories, split into 'goal' (pose, fingers, reach
        bonus) and 'safety' (object velocity against the hand, slip since `start`, grip, drop), plus the raw
        'grip' (rad) and 'far' (the object near the drop distance) they come from."""
        c, lay = self.cfg, self.task.world.layout
        goal_pos, goal_quat, goal_q = goal
        wq = lay.wrist_qpos
        if wq is None:  # the arm variant: the hand base pose is not a free joint; plan on the hand alone
            raise RuntimeError("MPCExpert plans on the mocap-wrist world (with_arm=False)")
        p_w, q_w = qpos[..., wq:wq + 3], qpos[..., wq + 3:wq + 7]
        o = lay.object_qpos
        p_o, q_o = qpos[..., o:o + 3], qpos[..., o + 3:o + 7]
        q_o = q_o / np.linalg.norm(q_o, axis=-1, keepdims=True)
        q_w = q_w / np.linalg.norm(q_w, axis=-1, keepdims=True)
        p_h = _batch_rotate_inv(q_w, p_o - p_w)
        q_h = _batch_quat_conj_mul(q_w, q_o)
        pos_err = np.linalg.norm(p_h - goal_pos, axis=-1)
        rot_err = 2.0 * np.arccos(np.clip(np.abs(np.sum(q_h * goal_quat, axis=-1)), 0.0, 1.0))
        hand_q = qpos[..., lay.hand_qpos]
        hand_err = np.linalg.norm(hand_q - goal_q, axis=-1)
        grip = (targets - hand_q) @ CLOSING_DIRECTION
        od, wd = lay.object_dof, lay.wrist_dof
        v_rel = qvel[..., od:od + 3] - qvel[..., wd:wd + 3]
        # object angular velocity is in its body frame, the wrist's in its own: compare in the world
        w_obj = np.einsum("...ij,...j->...i", _batch_matrix(q_o), qvel[..., od + 3:od + 6])
        w_wr = np.einsum("...ij,...j->...i", _batch_matrix(q_w), qvel[..., wd + 3:wd + 6])
        spin = np.linalg.norm(w_obj - w_wr, axis=-1)
        palm = p_w + np.einsum("...ij,j->...i", _batch_matrix(q_w), np.asarray(PALM_CENTER_M))
        far = np.linalg.norm(p_o - palm, axis=-1) > self.task.cfg.drop_distance_m - c.drop_margin_m
        g = self.task.cfg.goal
        reached = (pos_err < g.reach_pos_m) & (rot_err < g.reach_rot_rad) & (hand_err < g.reach_hand_q_rad)
        goal_cost = (c.w_pos * (pos_err / g.reach_pos_m) ** 2 + c.w_rot * (rot_err / g.reach_rot_rad) ** 2
                     + c.w_hand * (hand_err / g.reach_hand_q_rad) ** 2 - c.w_reach * reached)
        safety = (c.w_vel * ((np.linalg.norm(v_rel, axis=-1) / 0.1) ** 2 + (spin / 2.0) ** 2)
                  + c.w_drop * far + c.w_grip * np.maximum(0.0, 1.0 - grip / c.grip_min_rad) ** 2)
        if start is not None and c.w_slip > 0:
            drift = np.linalg.norm(p_h - start["pos_in_hand"], axis=-1)
            safety = safety + c.w_slip * (drift / c.slip_scale_m) ** 2
        return {"goal": goal_cost, "safety": safety, "grip": grip, "far": far}

    def weighted(self, per_step: np.ndarray) -> np.ndarray:
        weights = np.ones(per_step.shape[-1])
        weights[-1] = self.cfg.terminal_weight
        return per_step @ weights

    def robust_cost(self, terms: dict, plans: np.ndarray, k: int) -> np.ndarray:
        """(N,) cost of N plans from terms of their N·K rollouts (plan-major): the mean over the K draws of the
        horizon's cost, plus risk_lambda x the std over the draws of the safety part, plus the action cost."""
        n = len(plans)
        goal = self.weighted(terms["goal"]).reshape(n, k)
        safety = self.weighted(terms["safety"]).reshape(n, k)
        action = self.cfg.w_action * np.mean((plans / self.cfg.max_step_rad) ** 2, axis=-1).sum(axis=1)
        return (goal + safety).mean(axis=1) + self.cfg.risk_lambda * safety.std(axis=1) + action

    def violation(self, terms: dict, qpos: np.ndarray, k: int, now: dict) -> np.ndarray:
        """(N,) how far each plan breaks the grasp constraint (0: it keeps it): the grip's shortfall below the floor
        (mean over draws, worst period; in units of the floor) + the fingertip contacts of the present state it
        loses by the horizon's end + the fraction of draws in which the object nears the drop distance. `now`:
        the present state (`state_now()`)."""
        c = self.cfg
        n = len(terms["grip"]) // k
        if self._start_grip is None:
            # the start grasp's grip as its held targets settle it: the hold candidate's (plan 0) at the horizon's
            # end, not the first instant's (a squeezed start presses hard until the fingers reach the object)
            self._start_grip = float(terms["grip"][:k, -1].mean())
        out = terms["far"].any(axis=1).reshape(n, k).mean(axis=1)
        floor = max(c.grip_floor_frac * max(self._start_grip, 0.0), c.grip_floor_rad)
        if floor > 0:
            grip = terms["grip"].reshape(n, k, -1).mean(axis=1).min(axis=1)
            out = out + np.maximum(0.0, floor - grip) / floor
        if c.keep_contacts and now["tips"].any():
            tips = self.tip_contacts(qpos[:, -1])[:, now["tips"]]
            out = out + (~tips).sum(axis=1).reshape(n, k).mean(axis=1)
        return out

    def tip_contacts(self, qpos: np.ndarray) -> np.ndarray:
        """(M, 4) whether each fingertip touches the object in each of M configurations (the world's model, its
        contact margins: what World.contacts_summary reports)."""
        w = self.task.world
        m, d, lay = w.model, self._contact_data, w.layout
        is_obj = np.zeros(m.ngeom, dtype=bool)
        is_obj[lay.object_geoms] = True
        tips = lay.fingertip_geoms.tolist()
        d.mocap_pos[:] = w.data.mocap_pos
        d.mocap_quat[:] = w.data.mocap_quat
        out = np.zeros((len(qpos), len(tips)), dtype=bool)
        for i, q in enumerate(qpos):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
            nc = int(d.ncon)
            g1, g2 = d.contact.geom1[:nc], d.contact.geom2[:nc]
            other = np.concatenate([g2[is_obj[g1]], g1[is_obj[g2]]])
            out[i] = np.isin(tips, other)
        return out

    def cost(self, qpos: np.ndarray, qvel: np.ndarray, plans: np.ndarray, goal, targets: np.ndarray) -> np.ndarray:
        """(N,) cost of N plans from their states at the end of each control period, qpos (N, H, nq) and qvel
        (N, H, nv) of the attached world, their target steps and absolute targets (N, H, 16) and the goal (pos,
        quat, hand q): the non-robust cost of one rollout per plan (no slip term: it needs the plan's start)."""
        return self.robust_cost(self.terms(qpos, qvel, targets, goal), plans, 1)

    def planning_stats(self) -> dict:
        """Planning cost since attach(): wall ms per control step (median, p99), the real-time factor on this thread,
        and the thread's CPU ms per step (the cost on one core when the machine is loaded)."""
        ms = np.asarray(self.plan_ms or [0.0])
        cpu = np.asarray(self.plan_cpu_ms or [0.0])
        return {"plan_ms_p50": float(np.median(ms)), "plan_ms_p99": float(np.percentile(ms, 99)),
                "plan_cpu_ms_p50": float(np.median(cpu)), "plan_cpu_ms_p99": float(np.percentile(cpu, 99)),
                "real_time_factor": float(100.0 / max(np.median(ms), 1e-9)), "calls": len(self.plan_ms),
                "rollouts": self.cfg.rollouts, "horizon_s": 0.1 * self.cfg.horizon_steps,
                "noise_draws": self.cfg.noise_draws}


def _batch_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


