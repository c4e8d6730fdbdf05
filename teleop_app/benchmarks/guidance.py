"""One guidance tick's cost: the app's guided action (controller.model.guidance.guided_action, the shipped checkpoint)
per command target, taking turns call by call, and the inverse dynamics' Jacobian that the inverse-dynamics target's
Gauss-Newton solve steps with, written out against autograd's (the same maths; the code used autograd before)."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from controller.model.command import current_keypoints_from_state
from controller.model.guidance import CommandShaper, GuidanceSettings, guided_action, load_guidance_policy
from controller.model.inverse_dynamics import mean_and_offset_jacobian
from teleop_app.benchmarks import at_most, cpu_model, ms_stats, with_targets

# The whole app tick (the default target) within a third of the 10 Hz period on one core, leaving the rest of the
# robot's 200 ms stale rule to the frame's age, the transits and the next tick (docs/benchmarks.md, "Holds under
# load").
TICK_P99_TARGET_MS = 33.0


@dataclass
class Config:
    n: int = 200  # timed calls of each
    warmup: int = 10
    threads: int = 1  # torch threads, as the guidance node runs
    seed: int = 0
    state_noise: float = 0.1  # the proprioception drawn around the data's mean, in data standard deviations
    SHORT: ClassVar[dict] = {"n": 50}


def _autograd_jacobian(inverse, state_n: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return torch.autograd.functional.jacobian(lambda v: inverse.mean(state_n, v[None])[0], x[0], vectorize=True)


def run(cfg: Config) -> dict[str, Any]:
    torch.set_num_threads(cfg.threads)
    default = GuidanceSettings()
    fk = dataclasses.replace(default.with_command_target("fk"), command_filter=0.0)  # the paper's FK offset
    policy = load_guidance_policy(default, cfg.seed)
    norm = policy.normalizer
    rng = np.random.default_rng(cfg.seed)
    mean, std = norm.mean["state"].numpy(), norm.std["state"].numpy()
    states = (mean + cfg.state_noise * rng.standard_normal((cfg.n + cfg.warmup, mean.size)) * std).astype(np.float32)
    hand_target = np.zeros(policy.config.action_dim)
    commands = hand_target + 0.05 * rng.standard_normal((cfg.n + cfg.warmup, policy.config.action_dim))
    inverse = policy.net.inverse_dynamics
    times: dict[str, list[float]] = {"tick_default": [], "tick_fk": [], "jacobian_written_out": [],
                                     "jacobian_autograd": []}
    worst = 0.0
    for i in range(cfg.n + cfg.warmup):
        state, command = states[i], commands[i]
        keypoints = current_keypoints_from_state(state)
        state_n = norm.normalize("state", torch.from_numpy(state)[None])
        x = torch.as_tensor(rng.standard_normal((1, policy.config.offset_dim)), dtype=torch.float32)
        calls = {  # name -> (function, arguments)
            "tick_default": (guided_action, (policy, CommandShaper(), default, state, keypoints, hand_target, command)),
            "tick_fk": (guided_action, (policy, CommandShaper(), fk, state, keypoints, hand_target, command)),
            "jacobian_written_out": (mean_and_offset_jacobian, (inverse, state_n, x)),
            "jacobian_autograd": (_autograd_jacobian, (inverse, state_n, x)),
        }
        out = {}
        for name, (fn, args) in calls.items():  # taking turns: both sides of each ratio meet the same machine
            t0 = time.perf_counter()
            out[name] = fn(*args)
            if i >= cfg.warmup:
                times[name].append((time.perf_counter() - t0) * 1e3)
        ref = out["jacobian_autograd"]
        worst = max(worst, float((out["jacobian_written_out"][1] - ref).abs().max() / ref.abs().max()))
    result = {name: ms_stats(ms) for name, ms in times.items()}
    result.update({
        "n": cfg.n, "threads": cfg.threads, "cpu": cpu_model(),
        "default_over_fk": round(result["tick_default"]["p50_ms"] / result["tick_fk"]["p50_ms"], 2),
        "autograd_over_written_out": round(result["jacobian_autograd"]["p50_ms"]
                                           / result["jacobian_written_out"]["p50_ms"], 2),
        "jacobian_max_rel_diff": worst,
    })
    return with_targets(result, {"tick_default_p99_ms": at_most(result["tick_default"]["p99_ms"],
                                                                 TICK_P99_TARGET_MS)})
