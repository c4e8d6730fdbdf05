"""Robot node: runs the MuJoCo world in real time (or faster), applies fresh commands through its safety layer (limits,
e-stop latch, hold until configured), follows the console's object and reset, and publishes robot state."""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.world import OBJECTS, World, WorldConfig
from teleop_app.bus import Bus, keys, publisher_session
from teleop_app.nodes.estop_state import default_estop_file
from teleop_app.nodes.lifecycle import stop_on_signals
from teleop_app.nodes.robot_safety import EstopLatch, RobotLimits, SafeTargets, SafetyConfig, stream_age_s
from teleop_app.nodes.stale_causes import causes_report, check_stream, describe, stale_cause
from teleop_app.tasks.catalog import TaskStart
from teleop_app.tasks.scenes import TaskScenes, TaskScenesConfig
from teleop_app.trials.fall import grasped

log = logging.getLogger(__name__)


@dataclass
class RobotNodeConfig:
    """How the robot node runs: the world, state rate, pacing and the stale-command rule."""

    world: WorldConfig = field(default_factory=WorldConfig)
    state_rate_hz: float = 100.0
    # Sim seconds per wall second: 1 = real time, 5 = five times faster (tests), 0 = as fast as possible.
    speed: float = 1.0
    # A command is stale when the operator's glove frame behind it (its glove_age_s plus the time since it arrived)
    # or, without glove_age_s, its own arrival is older than this: hold the last safe target.
    stale_after_s: float = 0.2
    # Count a command's age from its glove frame's own time stamp (glove_t_s) when that is at most this much older
    # than the chained age (glove_age_s + since arrival): the stamp includes the hops the chain cannot see, so the
    # hold comes 200 ms after the frame was sent. 0 = the chained age only (clocks never compared).
    clocks_agree_s: float = 0.1
    # Hold (hand and arm) until the first app/config arrives, so a (re)started robot never runs on defaults while the
    # console has e-stop or assist on. False only for rigs without a console (`dexgen sim`, `dexgen run --headless`).
    require_config: bool = True
    # Assist setting used when require_config is False, until an app/config message says otherwise.
    assist: bool = False
    # The e-stop latch's state is kept in this file and a (re)started robot starts from it, so an e-stop survives a
    # robot restart in every mode (require_config or not). "auto" = the rig's state folder
    # (teleop_app/nodes/estop_state.py; none on a MemoryBus), "" = kept in memory only.
    estop_state_file: str = "auto"
    # Stop after this much sim time (0 = run until stopped).
    duration_s: float = 0.0
    heartbeat_hz: float = 2.0
    # Act on app_config's object_name and extra.reset_seq (the console's object picker and Reset button).
    follow_config: bool = True
    # After a reset, hold the reset pose this long (sim s) before commands apply again, so the object settles
    # and the published targets show the reset pose rather than the last command.
    reset_hold_s: float = 0.5
    # Diagnostics: publish robot/applied for each new hand target applied (its trace + rx/applied/step stamps),
    # for `dexgen bench e2e`. Off by default: it is one more message per command.
    publish_applied: bool = False
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    # app_config's extra.task names an operator task (teleop_app.tasks.catalog.TASKS): its object, palm
    # orientation and start grasp are set up as `dexgen eval tasks` starts a trial; "free" (or "") = no task.
    task: str = "free"
    scenes: TaskScenesConfig = field(default_factory=TaskScenesConfig)


@dataclass
class CommandDecision:
    """What one tick applies: hand/arm targets (None = hold), the source name and whether the stream was stale.

    `source` is the hand's (hold | teleop | controller | estop | reset | no_config); `arm_source` the arm's or mocap
    wrist's. A held hand holds the arm too.
    """

    hand_q: np.ndarray | None
    arm_q: np.ndarray | None
    wrist_pose: tuple[np.ndarray, np.ndarray] | None
    source: str
    stale: bool
    hand_msg: dict[str, Any] | None = None  # the teleop command or controller action the hand target came from
    arm_source: str = ""

    def __post_init__(self) -> None:
        if not self.arm_source:
            self.arm_source = self.source if self.hand_q is None else "hold"


def world_state_fields(w: World) -> dict[str, Any]:
    """robot/state's fields that come from the world (joints, keypoints, contacts, object, hand base), as the robot
    node publishes them; the node adds its own (command source, scene, safety). The task evaluation's in-process
    chain builds its state with this too."""
    fields: dict[str, Any] = dict(sim_time_s=w.sim_time_s, hand_q=w.hand_q, hand_qd=w.hand_qd,
                                  hand_q_target=w.hand_target, keypoints=w.keypoints(), contacts=w.contacts_summary())
    if w.cfg.with_arm:
        fields.update(arm_q=w.arm_q, arm_q_target=w.arm_target)
    else:  # the schema always carries the arm; a mocap wrist has none, so it reports zeros
        fields.update(arm_q=np.zeros(7), arm_q_target=np.zeros(7))
    if w.object_spec is not None:
        pos, quat = w.object_pose()
        fields.update(object_name=w.object_spec.name, object_pos=pos, object_quat=quat)
    else:
        fields.update(object_name="", object_pos=np.zeros(3), object_quat=np.array([1.0, 0, 0, 0]))
    fields["contacts"]["grasped"] = grasped(fields["contacts"])  # the fall detector's grasp test, for the page
    fields["contacts"]["palm_pos"] = w.palm_position().tolist()  # lets a fall detector measure object-to-palm
    # The console draws a mocap-wrist hand where it really is, not where the operator's command wants it.
    fields["hand_base_pos"], fields["hand_base_quat"] = w.hand_base_pose()
    return fields


def apply_safe_targets(world: World, safe: SafeTargets) -> None:
    """Limited targets into the world, as the robot applies them (the mocap wrist eased over the step)."""
    world.set_hand_target(safe.hand_q)
    if safe.arm_q is not None:
        world.set_arm_target(safe.arm_q)
    if safe.wrist_pose is not None:
        world.set_wrist_pose(*safe.wrist_pose, interpolate=True)


def decide(
    teleop: dict[str, Any] | None,
    action: dict[str, Any] | None,
    config: dict[str, Any] | None,
    default_assist: bool,
) -> CommandDecision:
    """Pick the command to apply from the newest *fresh* messages (None = missing or stale).

    Assist on: the hand follows the controller's action; off: the raw teleop command. The arm (or mocap wrist)
    follows the teleop command (the action's pass-through arm target when assist is on), since DexGen guides only
    the fingers. No fresh hand command holds hand *and* arm ("hold" means both). E-stop holds everything.
    """
    assist = bool(config["assist"]) if config is not None else default_assist
    if config is not None and config["estop"]:
        return CommandDecision(None, None, None, "estop", False)
    hand_msg = action if assist else teleop
    if hand_msg is None:
        return CommandDecision(None, None, None, "hold", True)
    source = "controller" if assist else "teleop"
    arm_q = wrist = None
    arm_source = "hold"
    if teleop is not None:
        arm_q = teleop.get("arm_q_target")
        wrist = (teleop["wrist_pos"], teleop["wrist_quat"])
        arm_source = "teleop"
    if action is not None and assist and action.get("arm_q_target") is not None:
        arm_q, arm_source = action["arm_q_target"], "controller"
    return CommandDecision(hand_msg["hand_q_target"], arm_q, wrist, source, False, hand_msg, arm_source)


class RobotNode:
    """Owns one World and one Bus; `run()` paces physics, applies commands per `decide`, publishes state.

    Args:
        cfg: the world, the state rate, speed, staleness limits, safety limits and the task to start in.
        bus: the bus to read teleop commands, controller actions and app_config from and publish robot state on.
    """

    def __init__(self, cfg: RobotNodeConfig, bus: Bus) -> None:
        if cfg.state_rate_hz < 50:
            log.warning("robot: state_rate_hz=%.1f is below the 50 Hz the console expects", cfg.state_rate_hz)
        self.cfg = cfg
        self.bus = bus
        self.world = World(cfg.world)
        # A new command wakes the pacing wait and is applied at once (the physics takes it at its next step).
        self._wake = threading.Event()
        self._teleop = bus.latest(keys.TELEOP_COMMAND, on_update=self._wake.set)
        self._action = bus.latest(keys.CONTROLLER_ACTION, on_update=self._wake.set)
        # Every app_config reaches the e-stop latch (none skipped between two ticks); an e-stop is taken whatever
        # its order, and it wakes the loop so the hold starts at once.
        self._estop = EstopLatch(self._estop_path(cfg.estop_state_file, bus.rig))
        self._config = bus.latest(keys.APP_CONFIG, overrides_order=lambda m: bool(m["estop"]),
                                  on_message=self._estop.update, on_update=self._wake.set)
        self._limits = RobotLimits(cfg.safety, self.world, 1.0 / cfg.state_rate_hz)
        self._input_age_s: float | None = None  # age of the operator's input behind the hand target last applied
        self._fresh_until: float | None = None  # monotonic s when the hand command applied now goes stale
        self._state_pub = bus.publisher(keys.ROBOT_STATE)
        self._applied_pub = bus.publisher(keys.ROBOT_APPLIED) if cfg.publish_applied else None
        self._last_applied: tuple[str, int] | None = None
        self._pending_applied: list[dict[str, Any]] = []
        self._decide_ns = 0  # when the decide_and_apply running now began (robot/applied's decide_ns)
        self._stop = threading.Event()
        self._was_stale = True
        self._source = "hold"
        self._rejected_commands = 0
        self._seen_config: dict[str, Any] | None = None
        self._reset_seq: int | None = None  # the last reset_seq seen; None until the first app_config
        self._bad_objects: set[str] = set()
        self._hold_until_s = -1.0  # sim time until which a reset holds the reset pose
        self.scenes = TaskScenes(cfg.scenes)
        self._task = "free"  # the task the console asks for
        self._task_pending = False  # a task start is due (waiting for its grasp cache)
        self._bad_tasks: set[str] = set()
        self.scene = None  # the TaskStart simulated now (None: free)
        self._recorded_start = None  # a TaskStart the console sent (a scene recording's): used instead of drawing
        self._recorded_raw: object = None  # ... as received, to act on a change only
        self._want_task(cfg.task)
        # Pacing anchor (wall s, sim s): sim time t is due at wall + (t - sim) / speed. A reset or rebuild sets the
        # sim clock back to 0, so it moves the anchor too; otherwise the loop would run flat out to "catch up".
        self._pace_anchor = (time.monotonic(), self.world.sim_time_s)
        self.resets = 0
        self.stale_holds = 0
        self.stale_causes: dict[str, int] = {}  # holds per reason code (stale_causes.STALE_CAUSES), published
        self._stale_cause = ("", "")  # (code, log text) of the hold now or last
        self.ticks = 0
        bus.start_heartbeat(cfg.heartbeat_hz, status=self.status)

    @property
    def command_source(self) -> str:
        """Where the hand's last target came from (hold | teleop | controller | estop | reset | no_config)."""
        return self._source

    @staticmethod
    def _estop_path(setting: str, rig: str | None) -> Path | None:
        if setting == "auto":  # a bus without a rig (MemoryBus: an in-process evaluation) keeps none
            return default_estop_file(rig) if rig else None
        return Path(setting) if setting else None

    def status(self) -> str:
        obj = self.world.cfg.object_name or "no object"
        task = ""
        if self._task_pending:
            task = f", task {self._task}: {self.scenes.status(self._task)}"
        elif self.scene is not None:
            task = f", task {self.scene.task}"
        holds = ""
        if self.stale_causes:
            holds = ", holds: " + " ".join(f"{c} {n}" for c, n in sorted(self.stale_causes.items()))
        return f"{self._source}, {obj}{task}, {self.resets} reset(s){holds}"

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()

    def close(self) -> None:
        """Stop the loop; the node owns nothing else (the bus is its caller's)."""
        self.stop()

    def _apply(self, decision: CommandDecision) -> None:
        """Apply a decision through the safety layer (limits, resume ramp); targets of a hold are the last ones."""
        w = self.world
        try:
            safe = self._limits.apply(decision.hand_q, decision.arm_q, decision.wrist_pose, w.cfg.with_arm,
                                      w.sim_time_s)
        except ValueError as exc:  # schema checks make this rare; the limits' own checks are the last line
            self._rejected_commands += 1
            log.warning("robot: command rejected (%s); holding the last safe target", exc)
            decision.source = decision.arm_source = "hold"
            safe = self._limits.apply(None, None, None, w.cfg.with_arm, w.sim_time_s)
        apply_safe_targets(w, safe)
        if decision.stale != self._was_stale and (decision.stale or decision.hand_q is not None):
            if decision.stale:
                self.stale_holds += 1  # published: the console counts them and warns when they keep happening
                code, why = self._stale_cause
                self.stale_causes[code] = self.stale_causes.get(code, 0) + 1
                log.warning("robot: no fresh hand command [%s: %s]: hand and arm held", code, why)
            else:
                log.info("robot: commands fresh again (%s)", decision.source)
            self._was_stale = decision.stale
        self._source = decision.source

    # ---- the console's object and reset ------------------------------------------------------------
    def follow_config(self, msg: dict[str, Any] | None) -> None:
        """Rebuild the world for another object_name, reset it when extra.reset_seq went up; once per message."""
        if msg is None or msg is self._seen_config:
            return
        self._seen_config = msg
        extra = msg.get("extra") or {}
        seq = extra.get("reset_seq")
        want_reset = False
        if isinstance(seq, int) and not isinstance(seq, bool):
            # Only an increase is a request: the first config sets the baseline (the node has just been reset
            # anyway), and a lower number is a fresh console counting from 0 again.
            want_reset = self._reset_seq is not None and seq > self._reset_seq
            self._reset_seq = seq
        task = extra.get("task")
        restart = self._follow_recorded_start(extra.get("task_start"))
        if isinstance(task, str) and task != self._task:
            self._want_task(task)
            if self._task != "free":
                return
        if restart and self._task != "free":
            self._task_pending = True
            return
        if self._task != "free":  # a task sets the object; a reset starts a new trial of it (new grasps)
            if want_reset:
                self._task_pending = True
            return
        name = str(msg.get("object_name") or "")
        if name and name != (self.world.cfg.object_name or "") and name not in self._bad_objects:
            if name not in OBJECTS:
                self._bad_objects.add(name)  # warn once, not 100 times a second
                log.warning("robot: app_config asks for unknown object %r; keeping %r", name,
                            self.world.cfg.object_name)
            else:
                self._rebuild(name)
                return
        if want_reset:
            self._reset(f"reset requested (reset_seq {seq})")

    def _want_task(self, task: str) -> None:
        """Switch to another task (or "free"); its start is applied once its grasp cache is ready."""
        if task in ("", "free"):
            self._task, self._task_pending, self.scene = "free", False, None
            return
        if not self.scenes.known(task):
            if task not in self._bad_tasks:
                self._bad_tasks.add(task)
                log.warning("robot: app_config asks for unknown task %r; keeping %r", task, self._task)
            return
        self._task, self._task_pending = task, True
        if self._recorded_start is None or self._recorded_start.task != task:
            self.scenes.request(task)  # drawn starts need the grasp cache; a recorded start brings its grasps

    def _follow_recorded_start(self, raw: object) -> bool:
        """extra.task_start: a recorded start (checked) for its task, or none; True when it changed to a usable one."""
        if raw == self._recorded_raw:
            return False
        self._recorded_raw = raw
        self._recorded_start = None
        if not raw:
            return False
        try:
            self._recorded_start = TaskStart.from_dict(raw)
        except ValueError as exc:  # warned once per message content: the task then starts from drawn grasps
            log.warning("robot: app_config's task_start is unusable (%s): drawing the task's grasps instead", exc)
            return False
        return True

    def _start_task(self) -> bool:
        """Apply the pending task's start (object in the hand in a start grasp, the task's wrist); False if not ready.
        A recorded start for this task (a scene recording's) is used as it is; otherwise grasps are drawn."""
        seed = self.cfg.world.seed * 1_000_003 + self.resets
        recorded = self._recorded_start
        try:
            if recorded is not None and recorded.task == self._task:
                start = recorded
            else:
                start = self.scenes.start(self._task, np.random.default_rng([seed, 15]))
        except ValueError as exc:  # no start/target pair in the cache, or the arm cannot reach the pose
            log.error("robot: cannot start task %s: %s; keeping the current scene", self._task, exc)
            self._task_pending = False
            return False
        if start is None:
            return False
        self._task_pending = False
        old = self.world.cfg.object_name
        if start.object_name != old:
            self.world = World(dataclasses.replace(self.world.cfg, object_name=start.object_name))
            self.cfg.world = self.world.cfg
        w = self.world
        if w.cfg.with_arm:
            arm_q = self.scenes.arm_q(start.wrist)
            w.reset(seed=seed, arm_q=arm_q)  # places the hand base; the object goes where it is, from its FK
            base = w.hand_base_pose()
            w.reset(hand_q=start.hand_q, object_pose=start.object_pose_world(*base), arm_q=arm_q, randomize=False)
        else:
            w.reset(seed=seed, hand_q=start.hand_q, object_pose=start.object_pose_world(),
                    wrist_pose=(start.wrist_pos, start.wrist_quat))
        w.set_hand_target(start.hand_q_target)
        self.scene = start
        self._after_reset(f"task {start.task}: {start.object_name} in grasp {start.start_index}, target grasp "
                          f"{start.target_index}, wrist {start.wrist}")
        return True

    def _rebuild(self, object_name: str) -> None:
        # Building the world takes ~10-20 ms: done between two ticks, so every published state comes from one
        # whole world, the old one up to here and the new one (in its reset pose) from the next tick on.
        old = self.world.cfg.object_name
        self.world = World(dataclasses.replace(self.world.cfg, object_name=object_name))
        self.cfg.world = self.world.cfg
        self._after_reset(f"object {old!r} -> {object_name!r}")

    def _reset(self, why: str) -> None:
        self.world.reset()
        self._after_reset(why)

    def _after_reset(self, why: str) -> None:
        self._limits.reset(self.world)  # the limits start from the reset pose, not from the old targets
        self.resets += 1
        self._pace_anchor = (time.monotonic(), self.world.sim_time_s)
        self._hold_until_s = self.world.sim_time_s + self.cfg.reset_hold_s
        log.info("robot: world reset (%s); holding the reset pose for %.2f s", why, self.cfg.reset_hold_s)

    # ---- loop ---------------------------------------------------------------------------------------
    def decide_and_apply(self) -> CommandDecision:
        """Follow the console's object/reset, choose the command from the freshest messages and apply it."""
        self._decide_ns = time.monotonic_ns()
        config = self._config.get()
        if self.cfg.follow_config:
            self.follow_config(config)
        if self._task_pending:
            self._start_task()
        now_ns = time.monotonic_ns()
        teleop, teleop_rx = self._fresh(self._teleop, now_ns)
        action, action_rx = self._fresh(self._action, now_ns)
        estop = self._estop.snapshot()[0]
        if estop:
            decision = CommandDecision(None, None, None, "estop", False)
        elif config is None and self.cfg.require_config:
            # A (re)started robot does not know whether e-stop or assist is on: it holds until it is told.
            decision = CommandDecision(None, None, None, "no_config", False)
        else:
            decision = decide(teleop, action, None if config is None else {**config, "estop": False},
                              self.cfg.assist)
        if self.world.sim_time_s < self._hold_until_s and decision.source != "estop":
            # Right after a reset the targets stay the reset pose: a command from before it must not yank the hand.
            decision = CommandDecision(None, None, None, "reset", False)
        msg = decision.hand_msg
        if msg is not None:
            self._input_age_s = stream_age_s(msg, teleop_rx if msg is teleop else action_rx, now_ns, time.time(),
                                             self.cfg.clocks_agree_s)
            # The moment this command goes stale: the loop wakes then, so the hold is not a state period late.
            self._fresh_until = now_ns / 1e9 + max(0.0, self.cfg.stale_after_s - self._input_age_s)
        else:
            self._fresh_until = None
        if decision.stale and not self._was_stale:  # a hold begins: say why (and which node was late)
            self._note_stale_cause(config, now_ns)
        self._apply(decision)
        self._estop.persist()  # after the hold is applied: a slow disk never delays it
        if self._applied_pub is not None and decision.hand_msg is not None and decision.source in ("teleop",
                                                                                                     "controller"):
            self._note_applied(decision, teleop_rx if decision.hand_msg is teleop else action_rx)
        return decision

    def _note_stale_cause(self, config: dict[str, Any] | None, now_ns: int) -> None:
        assist = bool(config["assist"]) if config is not None else self.cfg.assist
        now_wall, agree = time.time(), self.cfg.clocks_agree_s  # the clocks `_fresh` judged by
        checks = (check_stream(self._teleop, self.cfg.stale_after_s, now_ns, now_wall, agree),
                  check_stream(self._action, self.cfg.stale_after_s, now_ns, now_wall, agree))
        code = stale_cause(assist, *checks)
        self._stale_cause = (code, describe(code, self.cfg.stale_after_s, checks[code.startswith("action")]))

    def _fresh(self, reader, now_ns: int) -> tuple[dict[str, Any] | None, int]:
        """The newest message of a command stream if fresh: arrived within stale_after_s and, when it says how old
        the operator's glove frame behind it is, that frame no older than stale_after_s either."""
        msg, rx_ns = reader.get_stamped(self.cfg.stale_after_s)
        if msg is None or stream_age_s(msg, rx_ns, now_ns, time.time(),
                                       self.cfg.clocks_agree_s) > self.cfg.stale_after_s:
            return None, 0
        return msg, rx_ns

    def _note_applied(self, decision: CommandDecision, rx_ns: int) -> None:
        msg = decision.hand_msg
        assert msg is not None
        key = (decision.source, int(msg["seq"]))
        if key == self._last_applied:
            return  # the same message again (a later tick): only its first application counts
        self._last_applied = key
        trace = {**(msg.get("trace") or {}), "rx_ns": rx_ns, "decide_ns": self._decide_ns,
                 "applied_ns": time.monotonic_ns()}
        if decision.source == "teleop":
            trace.setdefault("glove_seq", int(msg["glove_seq"]))
        self._pending_applied.append({"source": decision.source, "msg_seq": key[1], "trace": trace})

    def tick(self) -> dict[str, Any]:
        """One state period: follow the console's object/reset, choose and apply the command, step, publish state.

        Returns:
            the robot_state message of this period (as published).
        """
        decision = self.decide_and_apply()
        step_ns = time.monotonic_ns()
        self.world.step(1.0 / self.cfg.state_rate_hz)
        acted = self._limits.commit()
        self.ticks += 1
        state = self._publish_state(decision, acted)
        if self._applied_pub is not None and self._pending_applied:
            for item in self._pending_applied:  # step_ns: when the physics step that integrates the target began
                item["trace"]["step_ns"] = step_ns
                self._applied_pub.publish(**item)
            self._pending_applied.clear()
        return state

    def _safety_report(self, decision: CommandDecision, acted: set[str]) -> dict[str, Any]:
        """robot/state's `safety` map (documented in docs/bus.md)."""
        engaged, origin, refused = self._estop.snapshot()
        config = self._config.get()
        report: dict[str, Any] = dict(
            estop=engaged, estop_origin=origin, estop_releases_refused=refused,
            config="current" if config is not None else "none",
            config_origin=publisher_session(config) if config is not None else "",
            config_seq=int(config["seq"]) if config is not None else -1,
            hand=decision.source, arm=decision.arm_source,
            limited=sorted(acted), limit_counts=dict(self._limits.counts),
            # Why the robot holds (now: stale_reason, "" when it does not) and its holds per reason since start.
            stale_reason=self._stale_cause[0] if decision.stale else "",
            stale_causes=causes_report(self.stale_causes, self.cfg.stale_after_s),
        )
        if decision.hand_msg is not None and self._input_age_s is not None:
            report["input_age_ms"] = round(self._input_age_s * 1e3, 3)
        return report

    def _publish_state(self, decision: CommandDecision, acted: set[str] = frozenset()) -> dict[str, Any]:
        fields = world_state_fields(self.world)
        fields.update(command_source=decision.source, stale=decision.stale, scene=self._scene_fields(),
                      stale_holds=self.stale_holds, safety=self._safety_report(decision, set(acted)))
        fields["contacts"]["rejected_commands"] = self._rejected_commands
        return self._state_pub.publish(**fields)

    def _scene_fields(self) -> dict[str, Any]:
        """What is simulated: the task (its start and target grasp) or "free", and a reset counter that lets the
        retargeter re-anchor the wrist and a trial know the scene it asked for is in place."""
        if self.scene is None:
            return {"task": "free", "object_name": self.world.cfg.object_name or "", "reset_count": self.resets}
        return {**self.scene.summary(), "reset_count": self.resets, "pending": self._task_pending}

    def run(self) -> None:
        """Run until stop() or duration_s of sim time; paced to `speed` × real time (re-anchored at each reset)."""
        period_sim = 1.0 / self.cfg.state_rate_hz
        speed = self.cfg.speed
        self._pace_anchor = (time.monotonic(), self.world.sim_time_s)
        ran_sim = 0.0  # sim time stepped by this loop, across resets
        log.info("robot: running (%s, object %s, %.0f Hz state, speed %s)",
                 "arm" if self.world.cfg.with_arm else "mocap wrist", self.world.cfg.object_name,
                 self.cfg.state_rate_hz, speed or "max")
        overruns = 0
        while not self._stop.is_set():
            before = self.world.sim_time_s
            self.tick()
            # A reset inside the tick (sim time went back) happened before its step: count only the step.
            ran_sim += period_sim if self.world.sim_time_s < before else self.world.sim_time_s - before
            if self.cfg.duration_s and ran_sim >= self.cfg.duration_s:
                break
            if speed > 0:
                anchor_wall, anchor_sim = self._pace_anchor
                lag = time.monotonic() - (anchor_wall + (self.world.sim_time_s - anchor_sim) / speed)
                if lag < 0:
                    self._wait_applying(time.monotonic() - lag)
                elif lag > 10 * period_sim:
                    overruns += 1
                    if overruns in (1, 10, 100) or overruns % 1000 == 0:
                        log.warning("robot: %.0f ms behind real time (%d overruns)", lag * 1e3, overruns)
        log.info("robot: stopped after %.2f s sim time, %d ticks", ran_sim, self.ticks)

    def _wait_applying(self, until: float) -> None:
        """Wait until `until` (monotonic s); a command arriving meanwhile is applied at once (no physics step).
        Returns early when the hand command goes stale, so the next tick holds (and says so) at that moment — only
        while that tick is due within one period, so a stream at the stale edge cannot run the sim ahead."""
        period = 1.0 / self.cfg.state_rate_hz
        while not self._stop.is_set():
            now = time.monotonic()
            end = until
            early_ok = until - now <= period + 1e-6
            if early_ok and self._fresh_until is not None and self._fresh_until < until:
                if now >= self._fresh_until:
                    return  # stale now: tick at once rather than at the next period
                end = self._fresh_until + 1e-4  # a hair past it, so the tick finds it stale
            remaining = end - now
            if remaining <= 0:
                return
            if not self._wake.wait(remaining):
                if end == until or time.monotonic() >= until:
                    return
                continue  # the stale moment: the check above returns
            self._wake.clear()
            if self._stop.is_set():
                return
            was_stale = self._was_stale
            if self.decide_and_apply().stale and not was_stale and early_ok:
                return  # a command that came in stale began a hold: tick now, so the state says so at once


def serve(cfg: RobotNodeConfig, bus: Bus) -> None:
    """Run a robot node until SIGINT/SIGTERM (or duration_s)."""
    node = RobotNode(cfg, bus)
    stop_on_signals(node.stop)
    node.run()
