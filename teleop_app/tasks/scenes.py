"""Task scenes for the app: what the robot node needs to start a trial of an operator task as `dexgen eval tasks`
does (the object in the hand in a cached grasp, the task's palm orientation, a target grasp), without stalling its
real-time loop: grasp caches load (or, missing, are generated) in a background thread, and the arm's joints for each
palm orientation come from the wrist IK once.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.grasps.cache import SHIPPED_GRASP_DIR
from controller.world import ARM_HOME_Q, get_object
from retarget.wrist_ik import DifferentialIK

from .catalog import TASKS, WRIST_POS, WRIST_QUATS, TaskStart, get_task, task_start

log = logging.getLogger(__name__)


@dataclass
class TaskScenesConfig:
    """Where the grasp caches are and what to do when one is missing."""

    # The evaluation's caches (`dexgen eval tasks`, `dexgen grasps`): used when present.
    grasp_cache_dir: str = SHIPPED_GRASP_DIR
    # Missing there: `app_grasps` grasps are generated (hold-filtered) on first use and kept here for next time.
    app_cache_dir: str = "runs/grasps"
    app_grasps: int = 200  # ~8 s for a cube on one core; the full 1500 of the eval caches take ~1.5 min
    seed: int = 0


class TaskScenes:
    """`request(task)` starts preparing a task's object; `start(task, rng)` gives a TaskStart once it is ready."""

    def __init__(self, cfg: TaskScenesConfig | None = None) -> None:
        self.cfg = cfg or TaskScenesConfig()
        self._lock = threading.Lock()
        self._caches: dict[str, object] = {}
        self._kin: dict[str, object] = {}
        self._errors: dict[str, str] = {}
        self._loading: dict[str, threading.Thread] = {}
        self._arm_q: dict[str, np.ndarray] = {}

    @staticmethod
    def known(task: str) -> bool:
        return task in TASKS

    def request(self, task: str) -> None:
        """Begin loading the task's grasp cache in the background (no-op when loaded or loading)."""
        name = get_task(task).object_name
        with self._lock:
            if name in self._caches or name in self._errors or name in self._loading:
                return
            t = threading.Thread(target=self._load, args=(name,), name=f"grasps-{name}", daemon=True)
            self._loading[name] = t
        t.start()

    def status(self, task: str) -> str:
        """ready | loading | error: <why>"""
        name = get_task(task).object_name
        with self._lock:
            if name in self._caches:
                return "ready"
            if name in self._errors:
                return f"error: {self._errors[name]}"
            return "loading"

    def wait(self, task: str, timeout_s: float) -> bool:
        """Block until the task's cache is ready (tests, start-up); True when it is."""
        self.request(task)
        with self._lock:
            t = self._loading.get(get_task(task).object_name)
        if t is not None:
            t.join(timeout_s)
        return self.status(task) == "ready"

    def start(self, task: str, rng: np.random.Generator) -> TaskStart | None:
        """A trial start for the task (start and target grasp drawn with rng); None while its cache is loading."""
        spec = get_task(task)
        with self._lock:
            cache, kin = self._caches.get(spec.object_name), self._kin.get(spec.object_name)
        if cache is None:
            self.request(task)
            return None
        return task_start(spec, cache, kin, rng)

    def arm_q(self, wrist: str) -> np.ndarray:
        """Panda joints that put the hand base at the tasks' wrist position with this palm orientation (wrist IK
        from the home pose, converged to < 1 mm / 0.01 rad: all three orientations are reachable there)."""
        if wrist not in self._arm_q:

            ik = DifferentialIK.panda_allegro()
            q = ARM_HOME_Q.copy()
            for _ in range(600):
                r = ik.solve(WRIST_POS, WRIST_QUATS[wrist], q, 0.05)
                q = r.q
                if r.pos_err_m < 1e-4 and r.rot_err_rad < 1e-3:
                    break
            if r.pos_err_m > 1e-3 or r.rot_err_rad > 1e-2:
                raise ValueError(f"wrist {wrist!r}: the arm cannot reach the task pose ({r.pos_err_m * 1e3:.1f} mm, "
                                 f"{r.rot_err_rad:.3f} rad off)")
            self._arm_q[wrist] = q
        return self._arm_q[wrist].copy()

    def _load(self, name: str) -> None:
        # looked up at call time: tests patch it where it is defined
        from controller.grasps import GraspCache, GraspGenConfig, GraspKinematics, filter_by_hold, generate_grasps

        try:
            cfg = self.cfg
            path = Path(cfg.grasp_cache_dir) / f"{name}.npz"
            app_path = Path(cfg.app_cache_dir) / f"{name}.npz"
            if path.is_file():
                cache = GraspCache.load(path)
            elif app_path.is_file():
                cache = GraspCache.load(app_path)
            else:
                log.info("task scenes: no grasp cache for %s in %s or %s: generating %d grasps (first use only)",
                         name, cfg.grasp_cache_dir, cfg.app_cache_dir, cfg.app_grasps)
                cache = filter_by_hold(generate_grasps(name, cfg.app_grasps, GraspGenConfig(heuristic_fraction=0.1),
                                                       seed=cfg.seed, progress=False), seed=cfg.seed)
                log.info("task scenes: wrote %s (%d grasps)", cache.save(app_path), len(cache))
            kin = GraspKinematics(get_object(name), reach_cloud_size=0)
            with self._lock:
                self._caches[name], self._kin[name] = cache, kin
        except Exception as exc:  # noqa: BLE001 - a broken cache must not take the robot node down
            log.error("task scenes: no grasps for %s: %s", name, exc)
            with self._lock:
                self._errors[name] = str(exc)[:200]
        finally:
            with self._lock:
                self._loading.pop(name, None)
