"""Condition encoders: the proprioception history through an MLP with GroupNorm, and the one-hot mode."""

from __future__ import annotations

import torch
from torch import nn


class StateEncoder(nn.Module):
    """MLP over the normalized state history; GroupNorm (groups of `group_size` channels) and SiLU after each layer."""

    def __init__(self, state_dim: int, hidden: int, num_layers: int, embed_dim: int, group_size: int = 8) -> None:
        super().__init__()
        if num_layers < 1:
            raise ValueError("state encoder needs at least one layer")
        layers: list[nn.Module] = []
        widths = [state_dim] + [hidden] * (num_layers - 1) + [embed_dim]
        for d_in, d_out in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(d_in, d_out), nn.GroupNorm(d_out // group_size, d_out), nn.SiLU()]
        self.net = nn.Sequential(*layers)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.net(state)


class ModeEncoder(nn.Module):
    """One-hot mode -> learned embedding (a Linear on the one-hot, i.e. a lookup table)."""

    def __init__(self, num_modes: int, embed_dim: int) -> None:
        super().__init__()
        self.num_modes = num_modes
        self.net = nn.Sequential(nn.Linear(num_modes, embed_dim), nn.SiLU())

    def forward(self, mode: torch.Tensor) -> torch.Tensor:
        """mode: (B,) integer indices."""
        one_hot = nn.functional.one_hot(mode.long(), self.num_modes).to(self.net[0].weight.dtype)
        return self.net(one_hot)
