"""The denoiser: a U-Net over the flattened Δx whose 1-D convolutions are fully connected layers, with FiLM blocks."""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


class TimestepEmbedding(nn.Module):
    """Sinusoidal embedding of the integer diffusion timestep, then a 2-layer MLP."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        half = dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / max(half - 1, 1))
        self.register_buffer("freqs", freqs, persistent=False)
        self.mlp = nn.Sequential(nn.Linear(dim, dim * 2), nn.SiLU(), nn.Linear(dim * 2, dim), nn.SiLU())

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        angles = t.float().unsqueeze(-1) * self.freqs
        return self.mlp(torch.cat([angles.sin(), angles.cos()], dim=-1))


class FiLMBlock(nn.Module):
    """Residual FC block: Linear → GroupNorm → FiLM → SiLU → Linear → GroupNorm → SiLU, plus a (projected) skip.

    FiLM's (scale, shift) is a linear function of [state, mode, time] embeddings, split into a condition part and a
    bias-free time part. The split is exactly one Linear on the concatenation, but lets inference compute the
    condition part once per action and tabulate the time part per DDIM step.
    """

    def __init__(self, in_dim: int, out_dim: int, cond_dim: int, time_dim: int, group_size: int) -> None:
        super().__init__()
        self.out_dim = out_dim
        self.fc1 = nn.Linear(in_dim, out_dim)
        self.norm1 = nn.GroupNorm(out_dim // group_size, out_dim)
        self.fc2 = nn.Linear(out_dim, out_dim)
        self.norm2 = nn.GroupNorm(out_dim // group_size, out_dim)
        self.film_cond = nn.Linear(cond_dim, 2 * out_dim)
        self.film_time = nn.Linear(time_dim, 2 * out_dim, bias=False)
        self.skip = nn.Linear(in_dim, out_dim) if in_dim != out_dim else nn.Identity()
        # Start as identity modulation (scale 0 ⇒ ×1) so early training is a plain residual MLP.
        nn.init.zeros_(self.film_cond.weight)
        nn.init.zeros_(self.film_cond.bias)
        nn.init.zeros_(self.film_time.weight)

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """film: (B, 2·out_dim) = [scale, shift]."""
        scale, shift = film.chunk(2, dim=-1)
        h = self.norm1(self.fc1(x))
        h = F.silu(h * (1.0 + scale) + shift)
        h = F.silu(self.norm2(self.fc2(h)))
        return h + self.skip(x)


class FiLMUNet(nn.Module):
    """ε-predictor ε̂(x_t, t, c): `num_blocks` FiLM blocks down, one middle block, `num_blocks` up on [h, skip]."""

    def __init__(self, x_dim: int, hidden: int, num_blocks: int, cond_dim: int, time_dim: int,
                 group_size: int = 8) -> None:
        super().__init__()
        self.time_embedding = TimestepEmbedding(time_dim)

        def block(d_in: int) -> FiLMBlock:
            return FiLMBlock(d_in, hidden, cond_dim, time_dim, group_size)

        self.down = nn.ModuleList([block(x_dim if i == 0 else hidden) for i in range(num_blocks)])
        self.mid = block(hidden)
        self.up = nn.ModuleList([block(2 * hidden) for _ in range(num_blocks)])
        self.out = nn.Linear(hidden, x_dim)

    def blocks(self) -> list[FiLMBlock]:
        """All FiLM blocks in execution order (the order of the `films` lists)."""
        return [*self.down, self.mid, *self.up]

    def film_from_condition(self, cond: torch.Tensor) -> list[torch.Tensor]:
        """Per block, the condition part of FiLM (with its bias): (B, 2H) each."""
        return [b.film_cond(cond) for b in self.blocks()]

    def film_from_time(self, t_emb: torch.Tensor) -> list[torch.Tensor]:
        """Per block, the timestep part of FiLM: (B, 2H) each."""
        return [b.film_time(t_emb) for b in self.blocks()]

    def forward_with_film(self, x: torch.Tensor, films: list[torch.Tensor]) -> torch.Tensor:
        n = len(self.down)
        skips = []
        h = x
        for i, b in enumerate(self.down):
            h = b(h, films[i])
            skips.append(h)
        h = self.mid(h, films[n])
        for i, b in enumerate(self.up):
            h = b(torch.cat([h, skips.pop()], dim=-1), films[n + 1 + i])
        return self.out(h)

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        t_emb = self.time_embedding(t)
        films = [c + s for c, s in zip(self.film_from_condition(cond), self.film_from_time(t_emb))]
        return self.forward_with_film(x, films)
