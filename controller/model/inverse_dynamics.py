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


def _layer_norm_backward(g: torch.Tensor, xhat: torch.Tensor, rstd: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Rows g (R, H) of d(out)/d(LayerNorm output) -> d(out)/d(LayerNorm input), given its normalized input xhat (H,)
    and 1/σ."""
    gx = g * weight
    return rstd * (gx - gx.mean(-1, keepdim=True) - xhat * (gx * xhat).mean(-1, keepdim=True))


def _normalized(h: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(x̂, 1/σ) of LayerNorm over the last axis of h (1, H): what its backward needs."""
    centred = h - h.mean(-1, keepdim=True)
    rstd = torch.rsqrt((centred * centred).mean(-1, keepdim=True) + eps)
    return centred * rstd, rstd


def _silu_grad(a: torch.Tensor) -> torch.Tensor:
    s = torch.sigmoid(a)
    return s * (1.0 + a * (1.0 - s))


@torch.no_grad()
def mean_and_offset_jacobian(model: InverseDynamics, state: torch.Tensor,
                             keypoint_offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The mean (action_dim,) at one (state (1, S), Δx (1, D)) and its Jacobian d mean / d Δx (action_dim, D).

    The forward runs the module's own ops in its order, so the mean is `model.mean`'s to the bit; the Jacobian is
    the chain rule written out (one pass of action_dim rows back through the MLP, in fp32): with its forward 1.5×
    cheaper than autograd's batched backward at this size (`dexgen bench guidance`) and equal to it to float rounding
    (tests/controller/test_model_sampling.py)."""
    dtype = model.inp.weight.dtype
    h = model.inp(torch.cat([state, keypoint_offsets], dim=-1).to(dtype))
    saved = []
    for block in model.blocks:
        a = block.fc1(block.norm(h))
        saved.append((h, a))
        h = h + block.fc2(F.silu(a))
    o = model.out_norm(h)
    action_dim = model.head.out_features // 2
    mean = model.head(F.silu(o))[0, :action_dim]

    g = model.head.weight[:action_dim].float() * _silu_grad(o.float())
    xhat, rstd = _normalized(h.float(), model.out_norm.eps)
    g = _layer_norm_backward(g, xhat, rstd, model.out_norm.weight.float())
    for block, (h_in, a) in zip(reversed(model.blocks), reversed(saved)):
        ga = (g @ block.fc2.weight.float()) * _silu_grad(a.float())
        xhat, rstd = _normalized(h_in.float(), block.norm.eps)
        g = g + _layer_norm_backward(ga @ block.fc1.weight.float(), xhat, rstd, block.norm.weight.float())
    jac = g @ model.inp.weight[:, state.shape[-1]:].float()
    return mean, jac
