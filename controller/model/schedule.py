"""Noise schedule of the diffusion prior: cosine ᾱ_t over few training steps, forward noising and the DDIM step set."""

from __future__ import annotations

import math

import torch


def cosine_alphas_cumprod(num_timesteps: int, s: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    """ᾱ_t for t = 0..N−1 from the cosine schedule (Nichol & Dhariwal), β_t clipped to max_beta; float64."""
    def f(t: float) -> float:
        return math.cos((t / num_timesteps + s) / (1 + s) * math.pi / 2) ** 2

    betas = [min(1.0 - f(t + 1) / f(t), max_beta) for t in range(num_timesteps)]
    return torch.cumprod(1.0 - torch.tensor(betas, dtype=torch.float64), dim=0)


def linear_alphas_cumprod(num_timesteps: int, beta_start: float = 1e-4, beta_end: float = 0.02) -> torch.Tensor:
    """ᾱ_t for a linear β schedule scaled to N steps (so 100 steps still reach ᾱ ≈ 0); float64."""
    scale = 1000.0 / num_timesteps
    betas = torch.linspace(beta_start * scale, min(beta_end * scale, 0.999), num_timesteps, dtype=torch.float64)
    return torch.cumprod(1.0 - betas, dim=0)


class NoiseSchedule:
    """x_t = √ᾱ_t x₀ + √(1−ᾱ_t) ε, with ᾱ from the named schedule."""

    def __init__(self, num_timesteps: int = 100, kind: str = "cosine") -> None:
        if kind == "cosine":
            self.alphas_cumprod = cosine_alphas_cumprod(num_timesteps)
        elif kind == "linear":
            self.alphas_cumprod = linear_alphas_cumprod(num_timesteps)
        else:
            raise ValueError(f"unknown beta schedule {kind!r} (cosine, linear)")
        self.num_timesteps = num_timesteps
        self._sqrt_ab = self.alphas_cumprod.sqrt().float()
        self._sqrt_1mab = (1.0 - self.alphas_cumprod).sqrt().float()

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Forward process q(x_t | x₀) for integer timesteps t of shape (B,)."""
        a = self._sqrt_ab.to(x0.device)[t].unsqueeze(-1)
        b = self._sqrt_1mab.to(x0.device)[t].unsqueeze(-1)
        return a * x0 + b * noise

    def ddim_timesteps(self, num_steps: int) -> list[int]:
        """Evenly spaced, descending, ending at 0 ("leading": 90, 80, …, 0 for 10 of 100).

        Starting at N−1 instead would put the first x̂₀ = (x − √(1−ᾱ) ε̂)/√ᾱ at ᾱ ≈ 1e-7, where any ε̂ error is
        amplified ~10³×; at t = 90 of the cosine schedule ᾱ ≈ 0.02, so x_T ~ N(0, I) is still a close stand-in.
        """
        if not 1 <= num_steps <= self.num_timesteps:
            raise ValueError(f"ddim steps must be in 1..{self.num_timesteps}, got {num_steps}")
        stride = self.num_timesteps / num_steps
        return [int(round((num_steps - 1 - k) * stride)) for k in range(num_steps)]
