"""Controller latency benchmark: one DexGenPolicy.act call (state encoding, guided DDIM, inverse dynamics) at batch 1."""

from __future__ import annotations

import argparse
import json
import logging
import platform
import sys
import time

import numpy as np
import torch

from controller.model import DexGenNetwork, DexGenPolicy, Normalizer, config_by_name, count_parameters

log = logging.getLogger(__name__)


def run_bench(config: str = "default", steps: int = 10, n: int = 200, threads: int = 1, precision: str = "fp32",
              guidance_strength: float = 1.0, warmup: int = 20, seed: int = 0) -> dict:
    """Time `n` act() calls on a randomly initialized network of the named config; latency in milliseconds.

    Weights are random (latency does not depend on them); a command is given so the guidance path is timed too.
    """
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
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", default="default", help="default | paper | toy")
    parser.add_argument("--steps", type=int, default=10, help="DDIM steps")
    parser.add_argument("--n", type=int, default=200, help="timed calls")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--precision", default="fp32", help="fp32 | bf16 | int8")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    result = run_bench(args.config, args.steps, args.n, args.threads, args.precision)
    if args.json:
        sys.stdout.write(json.dumps(result, indent=2) + "\n")
    else:
        for key, value in result.items():
            sys.stdout.write(f"{key}: {value}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
