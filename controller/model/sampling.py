"""Guided DDIM: deterministic DDIM over normalized Δx, with x̂₀ pulled toward the command by −α Σ_t ∇Dist in metres."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from .schedule import NoiseSchedule
from .unet import FiLMUNet


def keypoint_distance(keypoint_offsets: torch.Tensor, input_offsets: torch.Tensor) -> torch.Tensor:
    """Dist(Δx, Δx_input) = Σ_i ‖Δx_i − Δx_input,i‖² over the flattened (…, T·K·3) offsets, in m²."""
    d = keypoint_offsets - input_offsets
    return (d * d).sum(-1)


def keypoint_distance_grad(keypoint_offsets: torch.Tensor, input_offsets: torch.Tensor) -> torch.Tensor:
    """∇_Δx Dist = 2 (Δx − Δx_input): Dist is a quadratic, so no autograd."""
    return 2.0 * (keypoint_offsets - input_offsets)


@dataclass
class DDIMPlan:
    """Everything about a DDIM step set that does not depend on the state: per-step scalars and time embeddings."""

    timesteps: tuple[int, ...]
    sqrt_ab: tuple[float, ...]          # √ᾱ_t
    sqrt_1mab: tuple[float, ...]        # √(1−ᾱ_t)
    sqrt_ab_prev: tuple[float, ...]     # √ᾱ of the next (less noisy) step; 1 after the last
    sqrt_1mab_prev: tuple[float, ...]
    guidance_var: tuple[float, ...]     # Σ_t = 1 − ᾱ_t, the noise variance at that step
    time_emb: torch.Tensor              # (K, time_dim) timestep embeddings, fp32


@torch.inference_mode()
def build_ddim_plan(unet: FiLMUNet, schedule: NoiseSchedule, num_steps: int) -> DDIMPlan:
    ts = schedule.ddim_timesteps(num_steps)
    ab = schedule.alphas_cumprod
    ab_prev = [float(ab[t]) for t in ts[1:]] + [1.0]
    return DDIMPlan(
        timesteps=tuple(ts),
        sqrt_ab=tuple(float(ab[t]) ** 0.5 for t in ts),
        sqrt_1mab=tuple((1.0 - float(ab[t])) ** 0.5 for t in ts),
        sqrt_ab_prev=tuple(a ** 0.5 for a in ab_prev),
        sqrt_1mab_prev=tuple((1.0 - a) ** 0.5 for a in ab_prev),
        guidance_var=tuple(1.0 - float(ab[t]) for t in ts),
        time_emb=unet.time_embedding(torch.tensor(ts)).float(),
    )


Denoiser = Callable[[torch.Tensor, int], torch.Tensor]


def reference_denoiser(unet: FiLMUNet, cond: torch.Tensor, plan: DDIMPlan) -> Denoiser:
    """ε̂(x, step k) through the nn.Module path (FiLMUNet.forward); the fast path must match it."""
    def eps(x: torch.Tensor, k: int) -> torch.Tensor:
        t = torch.full((x.shape[0],), plan.timesteps[k], dtype=torch.long)
        return unet(x, t, cond)

    return eps


# How α is spread over the DDIM steps: "variance" scales it by the step's noise variance Σ_t (the paper's α Σ_t:
# strong while the sample is noisy, fading at the end, so the last steps are the prior's); "constant" pulls by α at
# every step, the last included, so the sample ends partway to the command (a measured ablation, not the default).
GUIDANCE_SCHEDULES: tuple[str, ...] = ("variance", "constant")


def guidance_fraction(guidance_strength: float, guidance_var: float, schedule: str = "variance") -> float:
    """How far one step moves x̂₀ toward the command: 2αΣ_t ("variance") or 2α ("constant"), capped at 1 so a step
    never overshoots the minimiser."""
    if schedule == "variance":
        return min(2.0 * guidance_strength * guidance_var, 1.0)
    if schedule == "constant":
        return min(2.0 * guidance_strength, 1.0)
    raise ValueError(f"guidance schedule must be one of {GUIDANCE_SCHEDULES}, got {schedule!r}")


# How the pull's size depends on how far x̂₀ is from the command: "none" is the gradient of Dist as it is (a fixed
# fraction of the distance: a far, noisy command pulls hard); "unit" divides it by its norm, so each step moves x̂₀ a
# fixed α Σ_t metres toward the command (α in metres then), never past it.
GUIDANCE_NORMS: tuple[str, ...] = ("none", "unit")


def check_guidance(schedule: str = "variance", norm: str = "none", guided_steps: int = 0, horizon: int = 1) -> None:
    """ValueError naming the first guidance setting out of range: schedule, norm, or guided_steps (0 = all)."""
    if schedule not in GUIDANCE_SCHEDULES:
        raise ValueError(f"guidance schedule must be one of {GUIDANCE_SCHEDULES}, got {schedule!r}")
    if norm not in GUIDANCE_NORMS:
        raise ValueError(f"guidance norm must be one of {GUIDANCE_NORMS}, got {norm!r}")
    if not 0 <= int(guided_steps) <= horizon:
        raise ValueError(f"guided steps (the command horizon) must be in 0..{horizon} (0 = all), got {guided_steps}")


def guidance_step(x0_m: torch.Tensor, input_offsets: torch.Tensor, guidance_strength: float, guidance_var: float,
                  schedule: str = "variance", norm: str = "none", guided_dims: int = 0) -> torch.Tensor:
    """x̂₀ (B, D) metres moved toward the command by one guidance step; only its first `guided_dims` entries
    (0 = all: the command horizon, in T·K·3 order) are pulled, the rest are left to the prior."""
    grad = keypoint_distance_grad(x0_m, input_offsets)  # a fresh tensor: masking it in place is safe
    if guided_dims:
        grad[:, guided_dims:] = 0.0
    if norm == "none":
        return x0_m - 0.5 * guidance_fraction(guidance_strength, guidance_var, schedule) * grad  # α Σ_t ∇, capped
    # unit: ∇/‖∇‖ times a length α Σ_t (or α), capped at the distance left, so a step never overshoots the command
    dist = 0.5 * torch.linalg.vector_norm(grad, dim=1, keepdim=True)
    length = guidance_strength * (guidance_var if schedule == "variance" else 1.0)
    return x0_m - torch.clamp(length / torch.clamp(dist, min=1e-9), max=1.0) * 0.5 * grad


def guided_ddim(denoise: Denoiser, plan: DDIMPlan, x: torch.Tensor, *,
                offset_mean: torch.Tensor, offset_std: torch.Tensor, clip_lo: torch.Tensor, clip_hi: torch.Tensor,
                input_offsets: torch.Tensor | None = None, guidance_strength: float = 0.0,
                guidance_schedule: str = "variance", guidance_norm: str = "none",
                guided_dims: int = 0) -> torch.Tensor:
    """Run the DDIM steps of `plan` from noise x (B, D) (normalized); returns normalized x̂₀ (B, D), float32.

    denoise(x, k): ε̂ at the plan's k-th step (the condition is bound in). input_offsets: (B, D) metres.
    clip_lo/clip_hi: (D,) bounds for x̂₀ in normalized units.
    At each step x̂₀ is clipped, then (if guided) moved in metres by −α Σ_t ∇Dist, re-normalized and clipped again
    so the next iterate stays where the denoiser was trained; ε̂ is kept, giving x_{t−1} = √ᾱ' x̂₀ + √(1−ᾱ') ε̂.
    guidance_norm and guided_dims: see `guidance_step`.
    """
    guided = input_offsets is not None and guidance_strength > 0.0
    for k in range(len(plan.timesteps)):
        eps = denoise(x, k)
        x0 = torch.clamp((x - plan.sqrt_1mab[k] * eps) / plan.sqrt_ab[k], clip_lo, clip_hi)
        if guided:
            x0_m = x0 * offset_std + offset_mean
            x0_m = guidance_step(x0_m, input_offsets, guidance_strength, plan.guidance_var[k], guidance_schedule,
                                 guidance_norm, guided_dims)
            x0 = torch.clamp((x0_m - offset_mean) / offset_std, clip_lo, clip_hi)
        x = plan.sqrt_ab_prev[k] * x0 + plan.sqrt_1mab_prev[k] * eps
    return x
