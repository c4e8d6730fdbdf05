"""What the operator-task evaluations share (`eval tasks`, the staged tasks): their config, conditions and seeds, the
per-process worker state, and running every task × condition × trial in the pool."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controller.experts.loading import grasp_cache
from controller.grasps import GraspKinematics
from controller.grasps.cache import SHIPPED_GRASP_DIR
from controller.model.guidance import GuidanceSettings
from controller.process_local import ProcessLocal
from controller.world import World, WorldConfig, get_object
from controller.world.randomization import RandomizationConfig
from teleop_app.bus import MemoryBus
from teleop_app.nodes.guidance import GuidanceNode, GuidanceNodeConfig
from teleop_app.overrides import apply_overrides
from teleop_app.tasks.catalog import DEFAULT_TASKS
from teleop_app.tasks.operator import InverseRetargeter, OperatorConfig, intent_path

from .pool import init_torch_worker, run_pool

CONDITIONS = ("teleop", "teleop+dexgen")
# The perfect operator (issue 23): the privileged MPC expert sets the hand targets itself, toward the target grasp,
# from the true simulator state (no glove, no retargeter, no DexGen): the ceiling an operator could reach.
MPC_CONDITION = "mpc"
ALL_CONDITIONS = (*CONDITIONS, MPC_CONDITION)


@dataclass
class TasksEvalConfig:
    tasks: tuple[str, ...] = DEFAULT_TASKS
    trials: int = 20  # per task × condition
    # Which conditions run (ALL_CONDITIONS); "mpc" (the privileged MPC as the operator) runs the single-stage tasks.
    conditions: tuple[str, ...] = CONDITIONS
    mpc: tuple[str, ...] = ()  # MPCConfig overrides of the "mpc" condition, e.g. controller.experts.mpc.ROBUST_MPC
    episode_s: float = 8.0  # the episode length L (TTF is normalised by it)
    stage_s: float = 4.0  # staged tasks (screwdriver, syringe): each stage's time share; L = stages x stage_s
    hold_start_s: float = 1.0  # the operator holds the start grasp this long before moving
    success_hold_s: float = 0.5  # the criterion must hold this long in a row
    warmup_s: float = 0.5  # glove frames retargeted before t = 0 (the stream was running already)
    seed: int = 0
    workers: int = 2
    engine: str = "local"  # local: `workers` processes here; ray: one Ray task per episode (docs/evaluation.md)
    ray_address: str = ""  # engine ray: auto or HOST:PORT of a cluster; "": start Ray on this machine
    # The guidance node's settings (GuidanceNodeConfig.guidance, the app's default): α, DDIM steps, mode, checkpoint
    # and how the command guides DexGen.
    guidance: GuidanceSettings = field(default_factory=GuidanceSettings)
    domain_randomization: bool = True
    grasp_cache_dir: str = SHIPPED_GRASP_DIR
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    expert_gain: float = 0.5  # ScriptedExpertConfig.gain / max_step_rad: how the intent moves to the target
    expert_max_step_rad: float = 0.1


def trial_seed(cfg: TasksEvalConfig, task_name: str, trial: int) -> int:
    """Shared by both conditions; independent of which other tasks run."""
    return cfg.seed * 1_000_003 + (sum(map(ord, task_name)) * 7919) % 100_000 * 1000 + trial


class EpisodeWorker:
    """One process's state for the operator-task episodes: the config, the inverse retargeter, and per object a grasp
    cache, a world and its grasp kinematics; the guidance node (one per process, reseeded per episode)."""

    def __init__(self, cfg: TasksEvalConfig) -> None:
        self.cfg = cfg
        self.inverse = InverseRetargeter()
        self._caches: dict[str, Any] = {}
        self._worlds: dict[str, Any] = {}
        self._kin: dict[str, Any] = {}
        self._guidance: tuple[Any, MemoryBus] | None = None
        self._mpc = None

    def cache(self, name: str):
        if name not in self._caches:
            self._caches[name] = grasp_cache(name, self.cfg.grasp_cache_dir, self.cfg.seed)
        return self._caches[name]

    def world(self, name: str):
        """The object's world (made once per process, reset per episode) and its grasp kinematics."""
        if name not in self._worlds:
            self._worlds[name] = World(WorldConfig(object_name=name, with_arm=False, control_dt_s=0.1,
                                                   randomization=RandomizationConfig(
                                                       enabled=self.cfg.domain_randomization)))
            self._kin[name] = GraspKinematics(get_object(name), reach_cloud_size=0)
        return self._worlds[name], self._kin[name]

    def guidance(self):
        """(GuidanceNode, its MemoryBus), loaded once."""
        if self._guidance is None:
            gcfg = GuidanceNodeConfig(guidance=self.cfg.guidance, threads=1, seed=self.cfg.seed)
            bus = MemoryBus()
            node = GuidanceNode(gcfg, bus)
            if node.policy is None:
                raise RuntimeError(f"guidance: cannot load checkpoint {gcfg.guidance.checkpoint_dir()}")
            self._guidance = (node, bus)
        return self._guidance

    def mpc(self):
        """The MPC expert of the "mpc" condition (cfg.mpc's settings), made once per process."""
        if self._mpc is None:
            from controller.experts.mpc import MPCConfig, MPCExpert  # deferred: only the "mpc" condition plans

            self._mpc = MPCExpert(cfg=apply_overrides(MPCConfig(), list(self.cfg.mpc)))
        return self._mpc


_WORKER: ProcessLocal[EpisodeWorker] = ProcessLocal("the operator-task episode worker")


def init_worker(cfg: TasksEvalConfig) -> None:
    init_torch_worker()
    _WORKER.set(EpisodeWorker(cfg))


def current_worker() -> EpisodeWorker:
    return _WORKER.value


def operator_intent(q_start: np.ndarray, q_goal: np.ndarray, cfg: TasksEvalConfig) -> tuple[np.ndarray, np.ndarray]:
    """The operator's intended robot targets over the episode (tasks.operator.intent_path with cfg's settings)."""
    return intent_path(q_start, q_goal, cfg.hold_start_s, cfg.episode_s, cfg.expert_gain, cfg.expert_max_step_rad)


def run_episodes(cfg, tasks, object_names, job, label: str, progress: bool,
                 conditions: tuple[str, ...] = CONDITIONS) -> list[dict[str, Any]]:
    """Every task × condition × trial through `job`, in a process pool; episodes sorted by task, condition, trial."""
    for name in dict.fromkeys(object_names):
        grasp_cache(name, cfg.grasp_cache_dir, cfg.seed)  # build missing caches once here, not in every worker
    # Assisted (and MPC) episodes first: they are the slow ones, so the pool's tail is short.
    jobs = [(t, k, c) for c in reversed(conditions) for t in tasks for k in range(cfg.trials)]
    if cfg.workers <= 1 and cfg.engine == "local":
        init_worker(cfg)
        episodes = [job(j) for j in jobs]
    else:
        episodes = run_pool(init_worker, (cfg,), job, jobs, cfg.workers, label, progress, cfg.engine, cfg.ray_address)
    episodes.sort(key=lambda e: (e["task"], e["condition"], e["trial"]))
    return episodes
