"""The robot node's safety layer: joint position/speed/acceleration limits, the mocap wrist's workspace and speed,
the hand's clearance above the table, the resume ramp after a hold, and the e-stop latch — applied to every target
whatever its source.

Numbers (public sources in docs/world.md, "Limits the robot node enforces"): Panda rated joint speeds and
accelerations (`ARM_QD_MAX`, `ARM_QDD_MAX`), the Allegro's rated joint speed (`HAND_QD_MAX`) and our acceleration
limit for its targets (`HAND_QDD_MAX`); the mocap wrist's speed and acceleration are ours, below the Panda's
Cartesian limits (1.7 m/s, 2.5 rad/s; 13 m/s², 25 rad/s²), where its fingers stay within their rated speed.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.world import (
    ARM_Q_LOWER,
    ARM_Q_UPPER,
    ARM_QD_MAX,
    ARM_QDD_MAX,
    HAND_Q_LOWER,
    HAND_Q_UPPER,
    HAND_QD_MAX,
    HAND_QDD_MAX,
    World,
)
from controller.world.transforms import axis_angle_to_quat, quat_conjugate, quat_multiply, quat_to_rotvec
from teleop_app.bus import publisher_session
from teleop_app.nodes.estop_state import EstopState, load_estop_state, save_estop_state

log = logging.getLogger(__name__)

# Limit names as robot/state's safety.limited and safety.limit_counts report them.
LIMITS: tuple[str, ...] = ("hand_position", "hand_speed", "hand_acceleration", "arm_position", "arm_speed",
                           "arm_acceleration", "table_clearance", "wrist_workspace", "wrist_speed", "wrist_turn_speed")


@dataclass
class SafetyConfig:
    """Limits the robot node enforces beyond the robot's rated ones, and the resume ramp."""

    # Mocap wrist (hand base) workspace, world frame, metres: above the table top (z 0.25) and within the Panda's
    # reach around the table. Its speed and acceleration: a floating wrist thrown about at the Panda's Cartesian
    # limits (1.7 m/s, 13 m/s², 25 rad/s²) shakes fingers that follow random targets to 1.3-1.5x their rated speed
    # (`dexgen bench limits`, seeds 0-3); at 0.7 m/s, 4 m/s² and 8 rad/s² they stay at <= 0.94x (docs/world.md).
    wrist_min_m: tuple[float, float, float] = (0.0, -0.6, 0.3)
    wrist_max_m: tuple[float, float, float] = (0.9, 0.6, 1.0)
    wrist_speed_m_s: float = 0.7
    wrist_turn_speed_rad_s: float = 2.5  # the Panda's
    wrist_accel_m_s2: float = 4.0
    wrist_turn_accel_rad_s2: float = 8.0
    # After any hold (stale stream, e-stop, no config, reset) the speed limits start at resume_min_fraction of the
    # rated speed and grow linearly to it over resume_ramp_s: a resumed stream eases back instead of jumping.
    resume_ramp_s: float = 0.5
    resume_min_fraction: float = 0.1
    # Joint targets move at most this fraction of the rated joint speeds: the simulated joints run up to ~12 % faster
    # than their targets (servo overshoot, coupled links, finger-finger impacts; `dexgen bench limits`), and must
    # stay within the rated speeds themselves.
    target_speed_fraction: float = 0.9
    # The hand's lowest point stays this far above the table top wherever its targets would stop if they braked
    # now (a hand driven into the table is struck back far past its rated joint speeds).
    table_clearance_m: float = 0.01


class JointLimiter:
    """Position, speed and (optionally) acceleration limits on a joint target, per physics step of dt seconds.

    `limit()` may run several times between two steps (a command applied as it arrives); each time it starts from
    the target the last step integrated, so the bound holds per step. `commit()` after the step moves that base.
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, qd_max: np.ndarray,
                 qdd_max: np.ndarray | None = None) -> None:
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        self.qd_max = np.asarray(qd_max, float)
        self.qdd_max = None if qdd_max is None else np.asarray(qdd_max, float)
        self.base = np.clip(np.zeros_like(self.lower), self.lower, self.upper)
        self.target = self.base.copy()
        self.velocity = np.zeros_like(self.lower)  # of the target over the last step

    def reset(self, q: np.ndarray) -> None:
        self.base = np.clip(np.asarray(q, float), self.lower, self.upper)
        self.target = self.base.copy()
        self.velocity = np.zeros_like(self.base)

    def limit(self, desired: np.ndarray, dt: float, speed_fraction: float = 1.0) -> tuple[np.ndarray, set[str]]:
        """The target to apply for the next step and the limits that acted ("position", "speed", "acceleration")."""
        desired = np.asarray(desired, float)
        if desired.shape != self.lower.shape or not np.all(np.isfinite(desired)):
            raise ValueError(f"joint target of shape {desired.shape} with non-finite values or the wrong length")
        acted: set[str] = set()
        want = np.clip(desired, self.lower, self.upper)
        if not np.array_equal(want, desired):
            acted.add("position")
        err = want - self.base
        qd_max = self.qd_max * speed_fraction
        v = err / dt
        if np.any(np.abs(v) > qd_max + 1e-12):
            acted.add("speed")
        v = np.clip(v, -qd_max, qd_max)
        if self.qdd_max is not None:
            # Brake in time: never faster than the speed from which the acceleration limit still stops at the goal.
            v = np.sign(v) * np.minimum(np.abs(v), np.sqrt(2.0 * self.qdd_max * np.abs(err)))
            lo, hi = self.velocity - self.qdd_max * dt, self.velocity + self.qdd_max * dt
            if np.any(v < lo - 1e-12) or np.any(v > hi + 1e-12):
                acted.add("acceleration")
            v = np.clip(v, lo, hi)
        self.target = np.clip(self.base + v * dt, self.lower, self.upper)
        return self.target.copy(), acted

    def stopping_path(self, dt: float, samples: int = 4) -> list[np.ndarray]:
        """Where the target goes from here if it brakes at full deceleration: `samples` points up to the stop."""
        v = (self.target - self.base) / dt
        if self.qdd_max is None or not np.any(v):
            return []
        t_stop = np.abs(v) / self.qdd_max
        path = []
        for k in range(1, samples + 1):
            t = np.minimum(t_stop.max() * k / samples, t_stop)
            path.append(np.clip(self.target + v * t - 0.5 * np.sign(v) * self.qdd_max * t**2, self.lower, self.upper))
        return path

    def brake(self, dt: float) -> np.ndarray:
        """The target one step of full deceleration from the last step's speed, whatever was asked."""
        if self.qdd_max is None:
            return self.hold()
        v = self.velocity - np.sign(self.velocity) * np.minimum(np.abs(self.velocity), self.qdd_max * dt)
        self.target = np.clip(self.base + v * dt, self.lower, self.upper)
        return self.target.copy()

    def hold(self) -> np.ndarray:
        """Keep the target the last step integrated (a hold stops the target at once)."""
        self.target = self.base.copy()
        return self.target.copy()

    def commit(self, dt: float) -> None:
        self.velocity = (self.target - self.base) / dt
        self.base = self.target.copy()


class WristLimiter:
    """Workspace box, linear/angular speed and acceleration limits on the mocap wrist's target pose, per step.

    The mocap wrist moves kinematically and the hand's weld follows it within milliseconds, so a speed that flips
    at once would shake the fingers far past their rated speeds: it changes at the Panda's Cartesian acceleration
    limits at most, and slows in time to stop at its goal (v ≤ sqrt(2 a d)), as the arm's joint targets do.
    """

    def __init__(self, cfg: SafetyConfig) -> None:
        self.lo, self.hi = np.asarray(cfg.wrist_min_m, float), np.asarray(cfg.wrist_max_m, float)
        self.speed, self.turn_speed = cfg.wrist_speed_m_s, cfg.wrist_turn_speed_rad_s
        self.accel, self.turn_accel = cfg.wrist_accel_m_s2, cfg.wrist_turn_accel_rad_s2
        self.reset(np.zeros(3), np.array([1.0, 0, 0, 0]))

    def reset(self, pos: np.ndarray, quat: np.ndarray) -> None:
        self.base_pos, self.base_quat = np.asarray(pos, float).copy(), np.asarray(quat, float).copy()
        self.pos, self.quat = self.base_pos.copy(), self.base_quat.copy()
        self.velocity, self.turn_velocity = np.zeros(3), np.zeros(3)  # of the target over the last step (rotvec/s)

    @staticmethod
    def _limit_rate(delta: np.ndarray, previous: np.ndarray, v_max: float, a_max: float, dt: float) -> np.ndarray:
        """The velocity toward `delta` (a displacement or rotation vector) within speed, braking and acceleration."""
        distance = float(np.linalg.norm(delta))
        v = delta / dt
        speed = min(v_max, float(np.sqrt(2.0 * a_max * distance)))
        if distance / dt > speed:
            v *= speed * dt / distance
        dv = v - previous
        dv_norm, dv_max = float(np.linalg.norm(dv)), a_max * dt
        return previous + dv * (dv_max / dv_norm) if dv_norm > dv_max else v

    def limit(self, pos: np.ndarray, quat: np.ndarray, dt: float,
              speed_fraction: float = 1.0) -> tuple[tuple[np.ndarray, np.ndarray], set[str]]:
        pos = np.asarray(pos, float)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)) or not np.all(np.isfinite(quat)):
            raise ValueError("wrist pose with non-finite values or the wrong shape")
        acted: set[str] = set()
        want = np.clip(pos, self.lo, self.hi)
        if not np.array_equal(want, pos):
            acted.add("wrist_workspace")
        step = want - self.base_pos
        if float(np.linalg.norm(step)) > self.speed * speed_fraction * dt:
            acted.add("wrist_speed")
        v = self._limit_rate(step, self.velocity, self.speed * speed_fraction, self.accel, dt)
        q = np.asarray(quat, float)
        norm = float(np.linalg.norm(q))
        q = self.base_quat if norm < 1e-9 else q / norm  # no orientation to go to: keep the current one
        rel = quat_to_rotvec(quat_multiply(quat_conjugate(self.base_quat), q))  # in the base's frame
        if float(np.linalg.norm(rel)) > self.turn_speed * speed_fraction * dt:
            acted.add("wrist_turn_speed")
        w = self._limit_rate(rel, self.turn_velocity, self.turn_speed * speed_fraction, self.turn_accel, dt)
        turn = float(np.linalg.norm(w)) * dt
        rot = axis_angle_to_quat(w / np.linalg.norm(w), turn) if turn > 1e-12 else np.array([1.0, 0, 0, 0])
        self.pos, self.quat = self.base_pos + v * dt, quat_multiply(self.base_quat, rot)
        return (self.pos.copy(), self.quat.copy()), acted

    def hold(self) -> tuple[np.ndarray, np.ndarray]:
        self.pos, self.quat = self.base_pos.copy(), self.base_quat.copy()
        return self.pos.copy(), self.quat.copy()

    def commit(self, dt: float) -> None:
        self.velocity = (self.pos - self.base_pos) / dt
        self.turn_velocity = quat_to_rotvec(quat_multiply(quat_conjugate(self.base_quat), self.quat)) / dt
        self.base_pos, self.base_quat = self.pos.copy(), self.quat.copy()


@dataclass
class SafeTargets:
    """Targets to apply this step (None: the world keeps its own, e.g. no wrist on an arm) and what limited them."""

    hand_q: np.ndarray
    arm_q: np.ndarray | None
    wrist_pose: tuple[np.ndarray, np.ndarray] | None
    acted: set[str]


class RobotLimits:
    """Every target the robot applies goes through here: hand and arm joint limits or the wrist's box and speed."""

    def __init__(self, cfg: SafetyConfig, world: World, dt: float) -> None:
        self.cfg = cfg
        self.dt = dt
        self.world = world
        speed = cfg.target_speed_fraction
        self.hand = JointLimiter(HAND_Q_LOWER, HAND_Q_UPPER, HAND_QD_MAX * speed, HAND_QDD_MAX)
        self.arm = JointLimiter(ARM_Q_LOWER, ARM_Q_UPPER, ARM_QD_MAX * speed, ARM_QDD_MAX)
        self.wrist = WristLimiter(cfg)
        self.counts = {name: 0 for name in LIMITS}
        self.acted: set[str] = set()  # limits that acted on the targets of the current step
        self._held = True
        self._resume_sim_s = 0.0
        self.reset(world)

    def reset(self, world: World) -> None:
        """Start from the world's own targets (a new or reset world)."""
        self.world = world
        self.hand.reset(world.hand_target)
        if world.cfg.with_arm:
            self.arm.reset(world.arm_target)
        else:
            self.wrist.reset(*world.hand_base_pose())
        self._held = True

    def _fraction(self, sim_time_s: float) -> float:
        if self.cfg.resume_ramp_s <= 0:
            return 1.0
        ramp = (sim_time_s - self._resume_sim_s) / self.cfg.resume_ramp_s
        return float(np.clip(ramp, self.cfg.resume_min_fraction, 1.0))

    def apply(self, hand_q: np.ndarray | None, arm_q: np.ndarray | None,
              wrist_pose: tuple[np.ndarray, np.ndarray] | None, with_arm: bool, sim_time_s: float) -> SafeTargets:
        """Limited targets for a decision; None for the hand means hold (hand and arm both, see `decide`)."""
        if hand_q is None:
            self._held = True
        elif self._held:
            self._held = False
            self._resume_sim_s = sim_time_s
        frac = self._fraction(sim_time_s)
        acted: set[str] = set()
        if hand_q is None:
            hand = self.hand.hold()
        else:
            hand, a = self.hand.limit(hand_q, self.dt, frac)
            acted |= {f"hand_{x}" for x in a}
        arm = wrist = None
        if with_arm:
            if arm_q is None or hand_q is None:
                arm = self.arm.hold()
            else:
                arm, a = self.arm.limit(arm_q, self.dt, frac)
                acted |= {f"arm_{x}" for x in a}
                hand, arm = self._above_table(hand, arm, acted)
        else:
            if wrist_pose is None or hand_q is None:
                wrist = self.wrist.hold()
            else:
                wrist, a = self.wrist.limit(*wrist_pose, self.dt, frac)
                acted |= a
                hand, wrist = self._wrist_above_table(hand, wrist, acted)
        self.acted = acted
        return SafeTargets(hand, arm, wrist, acted)

    def _above_table(self, hand: np.ndarray, arm: np.ndarray, acted: set[str]) -> tuple[np.ndarray, np.ndarray]:
        """Brake hand and arm when the way they would stop from here takes the hand closer to the table than the
        margin. The servos lag their targets without overshoot, so a target path that stays clear keeps the hand
        clear. A hand already closer (e.g. a start there) may still move as long as it does not come closer."""
        clearance = self.world.hand_clearance_m
        hands, arms = self.hand.stopping_path(self.dt), self.arm.stopping_path(self.dt)
        hands += [hand] * (len(arms) - len(hands))
        arms += [arm] * (len(hands) - len(arms))
        lowest = min(clearance(h, a) for h, a in [(hand, arm), *zip(hands, arms)])
        if self._keeps_clear(lowest, lambda: clearance(self.hand.base, self.arm.base)):
            return hand, arm
        acted.add("table_clearance")
        return self.hand.brake(self.dt), self.arm.brake(self.dt)

    def _keeps_clear(self, lowest: float, clearance_now) -> bool:
        """The rule of both checks: the stopping path stays outside the margin, or (a hand already inside it, e.g.
        a start there) it comes no closer than the hand's present targets (`clearance_now()`, only then computed)."""
        return lowest >= self.cfg.table_clearance_m or lowest >= clearance_now()

    def _wrist_above_table(self, hand: np.ndarray, wrist: tuple[np.ndarray, np.ndarray],
                           acted: set[str]) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """The mocap wrist's version of `_above_table`: the wrist moves kinematically (its weld follows within
        milliseconds), so a wrist step that would take the hand within the margin is held; the fingers brake."""
        clearance = self.world.hand_clearance_m
        hands = self.hand.stopping_path(self.dt) or [hand]
        lowest = min(clearance(h, wrist_pose=wrist) for h in [hand, *hands])
        base = (self.wrist.base_pos, self.wrist.base_quat)
        if self._keeps_clear(lowest, lambda: clearance(self.hand.base, wrist_pose=base)):
            return hand, wrist
        acted.add("table_clearance")
        return self.hand.brake(self.dt), self.wrist.hold()

    def commit(self) -> set[str]:
        """After the physics step: the applied targets become the base of the next; returns the limits that acted."""
        self.hand.commit(self.dt)
        self.arm.commit(self.dt)
        self.wrist.commit(self.dt)
        for name in self.acted:
            self.counts[name] += 1
        acted, self.acted = self.acted, set()
        return acted


class EstopLatch:
    """An e-stop from any publisher engages at once and stays engaged until a publisher that has itself sent an
    e-stop since (it saw and acknowledged it) sends estop=False with a seq after that e-stop's. A console that never
    saw the e-stop — a stale republish, or one restarted without its settings — cannot release it by accident, and
    neither can a release that is older, by its own publisher's order, than that publisher's e-stop (however late
    it arrives). With a state file the latch starts from the state kept there and keeps every change in it."""

    def __init__(self, state_file: Path | None = None) -> None:
        self._lock = threading.Lock()
        self._path = state_file
        kept = load_estop_state(state_file) if state_file is not None else EstopState()
        self.engaged, self.origin = kept.engaged, kept.origin  # origin: the publisher session that engaged it
        self._acked: dict[str, int] = dict(kept.acked)  # publisher session -> seq of its newest e-stop
        self.refused_releases = 0
        self._version = self._saved_version = 0
        self._save_failed = False

    def update(self, msg: dict[str, Any]) -> None:
        """One app_config message (every one, in arrival order)."""
        origin = publisher_session(msg)
        # The bus's schema requires seq; only an in-process MemoryBus (its caller the one publisher) may omit it.
        seq = msg.get("seq")
        with self._lock:
            if msg["estop"]:
                if not self.engaged:
                    log.warning("robot: E-STOP from %s: hand and arm held", origin or "an unnamed publisher")
                    self.engaged, self.origin, self._acked = True, origin, {}
                if origin not in self._acked or (seq is not None and seq > self._acked[origin]):
                    self._acked[origin] = -1 if seq is None else int(seq)
                    self._version += 1
            elif self.engaged:
                acked = self._acked.get(origin)
                if acked is not None and (seq is None or seq > acked):
                    log.info("robot: e-stop released by %s", origin or "an unnamed publisher")
                    self.engaged, self.origin, self._acked = False, "", {}
                    self._version += 1
                else:
                    self.refused_releases += 1
                    if self.refused_releases in (1, 10, 100) or self.refused_releases % 1000 == 0:
                        why = ("it has not sent the e-stop itself" if acked is None else
                               f"its seq {seq} is not after its own e-stop's ({acked})")
                        log.warning("robot: release of the e-stop by %s refused: %s (%d refused)",
                                    origin or "an unnamed publisher", why, self.refused_releases)

    def snapshot(self) -> tuple[bool, str, int]:
        with self._lock:
            return self.engaged, self.origin, self.refused_releases

    def persist(self) -> None:
        """Write the state to the state file if it changed since the last write (the robot's loop calls this after
        applying the hold, so a slow disk never delays it). A failed write is logged and retried at the next call."""
        if self._path is None:
            return
        with self._lock:
            if self._version == self._saved_version:
                return
            version = self._version
            state = EstopState(self.engaged, self.origin, dict(self._acked))
        try:
            save_estop_state(self._path, state)
        except OSError as exc:
            if not self._save_failed:
                log.error("robot: cannot keep the e-stop state in %s (%s): a restarted robot would not know it",
                          self._path, exc)
            self._save_failed = True
            return
        self._save_failed = False
        with self._lock:
            self._saved_version = max(self._saved_version, version)


def stream_age_s(msg: dict[str, Any], rx_ns: int, now_ns: int, now_wall_s: float | None = None,
                 clocks_agree_s: float = 0.0) -> float:
    """Age of the operator's input behind a command: its glove frame's age when sent plus the time since arrival
    (no cross-host clocks). A message without glove_age_s is judged by its arrival alone.

    With `now_wall_s` and a `glove_t_s` (the frame's own time stamp, its publisher's wall clock) the age is counted
    from that stamp instead where the clocks agree: the chained age misses the hops glove -> retargeter -> robot,
    which the stamp includes. It is used only when it is at most `clocks_agree_s` more than the chained age (one
    host, or synced clocks); a clock ahead or further behind falls back on the chained age."""
    chained = float(msg.get("glove_age_s") or 0.0) + max(0, now_ns - rx_ns) / 1e9
    stamp = msg.get("glove_t_s")
    if now_wall_s is not None and stamp is not None and clocks_agree_s > 0:
        own = now_wall_s - float(stamp)
        if chained <= own <= chained + clocks_agree_s:
            return own
    return chained
