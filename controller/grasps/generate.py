"""Grasp generation (the paper's Algorithm: HeuristicSample for a base set, then GraspRRTExpand) for one object."""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from controller.world.objects import get_object

from .cache import GraspCache
from .config import GraspGenConfig
from .grasp import Grasp
from .hand_model import GraspKinematics
from .heuristic import heuristic_sample
from .rrt import rrt_extend
from .surface import ObjectSurface

log = logging.getLogger(__name__)


class GraspGenerator:
    """Holds one object's kinematic model, surface and sample pool; `generate(n)` returns a GraspCache."""

    def __init__(self, object_name: str, cfg: GraspGenConfig | None = None, seed: int = 0) -> None:
        self.cfg = cfg or GraspGenConfig()
        self.object_name = object_name
        self.spec = get_object(object_name)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.kin = GraspKinematics(self.spec, self.cfg.reach_cloud_size, seed=seed)
        self.surface = ObjectSurface(self.spec)
        self.pool = self.surface.sample(self.cfg.surface_pool_size, self.rng)
        self.stats: dict = {}

    def heuristic_sample(self, n: int, progress=None) -> list[Grasp]:
        """HeuristicSample(M, n): loop until n grasps (or the attempt budget runs out)."""
        grasps: list[Grasp] = []
        budget = max(1, n) * self.cfg.max_attempts_factor
        attempts = 0
        while len(grasps) < n and attempts < budget:
            attempts += 1
            g = heuristic_sample(self.kin, self.surface, self.pool, self.cfg, self.rng, self.stats)
            if g is not None:
                grasps.append(g)
                if progress is not None:
                    progress.update(1)
        self.stats["heuristic_attempts"] = self.stats.get("heuristic_attempts", 0) + attempts
        return grasps

    def rrt_expand(self, grasps: list[Grasp], n_new: int, progress=None) -> list[Grasp]:
        """GraspRRTExpand: add n_new grasps grown from `grasps` (returned list includes the seeds)."""
        if not grasps:
            raise RuntimeError(f"{self.object_name}: GraspRRTExpand needs at least one seed grasp")
        total = len(grasps) + n_new
        q = np.zeros((total, 16))
        pos = np.zeros((total, 3))
        quat = np.zeros((total, 4))
        mask = np.zeros((total, 4), dtype=bool)
        for i, g in enumerate(grasps):
            q[i], pos[i], quat[i], mask[i] = g.hand_q, g.object_pos, g.object_quat, g.finger_mask
        out = list(grasps)
        budget = max(1, n_new) * self.cfg.max_attempts_factor
        attempts = 0
        while len(out) < total and attempts < budget:
            attempts += 1
            k = len(out)
            res = rrt_extend(self.kin, self.surface, q[:k], pos[:k], quat[:k], mask[:k], self.cfg, self.rng,
                             self.stats)
            if res is None:
                continue
            g, _parent = res
            q[k], pos[k], quat[k], mask[k] = g.hand_q, g.object_pos, g.object_quat, g.finger_mask
            out.append(g)
            if progress is not None:
                progress.update(1)
        self.stats["rrt_attempts"] = self.stats.get("rrt_attempts", 0) + attempts
        return out

    def generate(self, n: int, progress: bool = False) -> GraspCache:
        """n grasps: round(n * heuristic_fraction) (at least 1) from HeuristicSample, the rest from GraspRRTExpand."""
        if n < 1:
            raise ValueError("n must be >= 1")
        n_heur = min(n, max(1, round(n * self.cfg.heuristic_fraction)))
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n, desc=f"grasps {self.object_name}", unit="grasp")
        t0 = time.perf_counter()
        try:
            grasps = self.heuristic_sample(n_heur, bar)
            t_heur = time.perf_counter() - t0
            if not grasps:
                raise RuntimeError(f"{self.object_name}: HeuristicSample found no grasp in "
                                   f"{self.stats.get('heuristic_attempts', 0)} attempts ({self.stats})")
            grasps = self.rrt_expand(grasps, n - len(grasps), bar)
        finally:
            if bar is not None:
                bar.close()
        elapsed = time.perf_counter() - t0
        cache = GraspCache.from_grasps(self.object_name, grasps)
        counts = cache.counts()
        stats = {
            "elapsed_s": elapsed,
            "grasps_per_s": len(cache) / elapsed if elapsed > 0 else float("inf"),
            "heuristic_s": t_heur,
            "heuristic_grasps_per_s": counts["n_heuristic"] / t_heur if t_heur > 0 else float("inf"),
            "rrt_grasps_per_s": counts["n_rrt"] / max(elapsed - t_heur, 1e-9),
            "rejections": dict(self.stats),
        }
        cache.meta = {"object_name": self.object_name, "seed": self.seed, "requested": n,
                      "config": dataclasses.asdict(self.cfg), "stats": stats}
        if len(cache) < n:
            log.warning("%s: only %d of %d grasps within the attempt budget", self.object_name, len(cache), n)
        log.info("%s: %d grasps (%d heuristic, %d rrt) in %.1f s = %.1f grasps/s", self.object_name, len(cache),
                 counts["n_heuristic"], counts["n_rrt"], elapsed, stats["grasps_per_s"])
        return cache


def generate_grasps(object_name: str, n: int, cfg: GraspGenConfig | None = None, seed: int = 0,
                    progress: bool = False) -> GraspCache:
    """The paper's Grasp Generation for one object: HeuristicSample then GraspRRTExpand, as a GraspCache."""
    return GraspGenerator(object_name, cfg, seed).generate(n, progress=progress)
