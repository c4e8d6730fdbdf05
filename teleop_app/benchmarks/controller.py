"""Controller latency benchmark: one DexGenPolicy.act call (state encoding, guided DDIM, inverse dynamics) at batch 1."""

from __future__ import annotations

import logging
import platform
import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

from controller.model import DexGenNetwork, DexGenPolicy, Normalizer, config_by_name, count_parameters
from teleop_app.benchmarks import at_most, with_targets

log = logging.getLogger(__name__)


# Stated latency targets (docs/controller.md): `default` at 10 DDIM steps p99, `paper` p50.
DEFAULT_P99_TARGET_MS = 10.0
PAPER_P50_TARGET_MS = 27.0


@dataclass
class Config:
    config: str = "default"  # model configuration: default | paper | toy
    steps: int = 10  # DDIM steps
    n: int = 200  # timed act() calls
    threads: int = 1  # torch threads
    precision: str = "fp32"  # fp32 | bf16 | int8
    guidance_strength: float = 1.0
    warmup: int = 20
    seed: int = 0
    SHORT: ClassVar[dict] = {"n": 100}  # under `dexgen bench all`


def run(cfg: Config) -> dict:
    """Time `n` act() calls on a randomly initialized network of the named config; latency in milliseconds.

    Weights are random (latency does not depend on them); a command is given so the guidance path is timed too.
    """
    config, steps, n, threads, precision = cfg.config, cfg.steps, cfg.n, cfg.threads, cfg.precision
    guidance_strength, warmup, seed = cfg.guidance_strength, cfg.warmup, cfg.seed
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    cfg = config_by_name(config)
    network = DexGenNetwork(cfg)
    normalizer = Normalizer.identity({"state": cfg.state_dim, "keypoint_offsets": cfg.offset_dim,
                                      "hand_q_target": cfg.action_dim})
    policy = DexGenPolicy(network, normalizer, precision=precision, seed=seed)
    rng = np.random.default_rng(seed)
    states = rng.standard_normal((n + warmup, cfg.state_dim)).astype(np.float32)
    commands = 0.01 * rng.standard_normal((n + warmup, cfg.horizon, cfg.num_keypoints, 3))
    times_ms = []
    for i in range(n + warmup):
        t0 = time.perf_counter()
        policy.act(states[i], "default", commands[i], guidance_strength=guidance_strength, ddim_steps=steps)
        dt = (time.perf_counter() - t0) * 1e3
        if i >= warmup:
            times_ms.append(dt)
    t = np.array(times_ms)
    result = {
        "config": config, "precision": precision, "ddim_steps": steps, "threads": threads, "n": n,
        "p50_ms": float(np.percentile(t, 50)), "p99_ms": float(np.percentile(t, 99)),
        "mean_ms": float(t.mean()), "min_ms": float(t.min()), "max_ms": float(t.max()),
        "params": count_parameters(network),
        # Weights read at every DDIM step (FiLM is per action, so it is not counted).
        "params_per_step": sum(count_parameters(m) for b in network.unet.blocks() for m in (b.fc1, b.fc2, b.skip))
        + count_parameters(network.unet.out),
        "torch": torch.__version__, "cpu": platform.processor() or platform.machine(),
    }
    log.info("%s/%s %d steps %d threads: p50 %.2f ms, p99 %.2f ms", config, precision, steps, threads,
             result["p50_ms"], result["p99_ms"])
    targets = {}
    if config == "default" and steps == 10:
        targets["p99_ms"] = at_most(result["p99_ms"], DEFAULT_P99_TARGET_MS)
    elif config == "paper":
        targets["p50_ms"] = at_most(result["p50_ms"], PAPER_P50_TARGET_MS)
    return with_targets(result, targets)
