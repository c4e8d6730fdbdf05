"""Inverse dynamics: a residual MLP giving a Gaussian (mean, log-std) over joint targets q̃ from state and Δx."""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class ResidualMLPBlock(nn.Module):
    """x + Linear(SiLU(Linear(LayerNorm(x))))."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.fc1 = nn.Linear(dim, dim)
        self.fc2 = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.fc2(F.silu(self.fc1(self.norm(x))))


class InverseDynamics(nn.Module):
    """p(q̃ | state, Δx) = N(mean, exp(log_std)²), all in normalized units."""

    def __init__(self, state_dim: int, offset_dim: int, action_dim: int, hidden: int, num_blocks: int,
                 log_std_min: float = -6.0, log_std_max: float = 1.0) -> None:
        super().__init__()
        self.inp = nn.Linear(state_dim + offset_dim, hidden)
        self.blocks = nn.Sequential(*[ResidualMLPBlock(hidden) for _ in range(num_blocks)])
        self.out_norm = nn.LayerNorm(hidden)
        self.head = nn.Linear(hidden, 2 * action_dim)
        self.log_std_min = log_std_min
        self.log_std_max = log_std_max

    def forward(self, state: torch.Tensor, keypoint_offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """state (B, S) and flattened Δx (B, T·K·3), normalized -> (mean, log_std), each (B, action_dim)."""
        h = self.blocks(self.inp(torch.cat([state, keypoint_offsets], dim=-1)))
        mean, raw_log_std = self.head(F.silu(self.out_norm(h))).chunk(2, dim=-1)
        # A smooth squash into [min, max] keeps the NLL from diverging on near-deterministic targets.
        span = self.log_std_max - self.log_std_min
        log_std = self.log_std_min + 0.5 * span * (torch.tanh(raw_log_std) + 1.0)
        return mean, log_std

    def mean(self, state: torch.Tensor, keypoint_offsets: torch.Tensor) -> torch.Tensor:
        return self.forward(state, keypoint_offsets)[0]
