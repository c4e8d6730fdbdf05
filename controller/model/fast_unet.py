"""Inference-only form of the FiLM U-Net: plain functional calls, FiLM folded per DDIM step, fp32 / bf16 / int8."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from functools import partial

import torch
from torch import nn
from torch.nn import functional as F

from .traced import TracedCall
from .unet import FiLMUNet

Linear = Callable[[torch.Tensor], torch.Tensor]


def make_linear(layer: nn.Linear, precision: str) -> Linear:
    """A callable for one Linear layer without nn.Module call overhead (a few µs each at batch 1)."""
    weight = layer.weight.detach()
    bias = None if layer.bias is None else layer.bias.detach()
    if precision == "fp32":
        return partial(F.linear, weight=weight.clone(), bias=None if bias is None else bias.clone())
    if precision == "bf16":
        return partial(F.linear, weight=weight.to(torch.bfloat16), bias=None if bias is None else bias.to(torch.bfloat16))
    if precision == "int8":
        with warnings.catch_warnings():
            # torch.ao dynamic quantization is deprecated in favour of torchao, but is what torch 2.13 ships.
            warnings.simplefilter("ignore")
            from torch.ao.quantization import quantize_dynamic

            q = quantize_dynamic(nn.Sequential(copy_linear(layer)), {nn.Linear}, dtype=torch.qint8)[0]
        packed = q._packed_params._packed_params
        return partial(torch.ops.quantized.linear_dynamic, W_prepack=packed, reduce_range=True)
    raise ValueError(f"unknown precision {precision!r}")


def copy_linear(layer: nn.Linear) -> nn.Linear:
    out = nn.Linear(layer.in_features, layer.out_features, bias=layer.bias is not None)
    out.load_state_dict(layer.state_dict())
    return out


class FastUNet:
    """Same maths as FiLMUNet.forward_with_film. Per action, FiLM (condition part, one fused matmul over all blocks)
    plus the tabulated time part gives each block's (1 + scale, shift) for every DDIM step in three tensor ops."""

    def __init__(self, unet: FiLMUNet, precision: str = "fp32") -> None:
        self.precision = precision
        self.dtype = torch.bfloat16 if precision == "bf16" else torch.float32
        blocks = unet.blocks()
        self.num_blocks = len(blocks)
        self.num_down = len(unet.down)
        self.hidden = blocks[0].out_dim
        self.groups = blocks[0].norm1.num_groups
        self.fc1 = [make_linear(b.fc1, precision) for b in blocks]
        self.fc2 = [make_linear(b.fc2, precision) for b in blocks]
        self.skip = [make_linear(b.skip, precision) if isinstance(b.skip, nn.Linear) else None for b in blocks]
        self.norm2 = [(b.norm2.weight.detach().to(self.dtype), b.norm2.bias.detach().to(self.dtype)) for b in blocks]
        self.norm1_w = torch.stack([b.norm1.weight.detach() for b in blocks]).float()   # (nb, H)
        self.norm1_b = torch.stack([b.norm1.bias.detach() for b in blocks]).float()
        self.out = make_linear(unet.out, precision)
        fused = nn.Linear(blocks[0].film_cond.in_features, self.num_blocks * 2 * self.hidden)
        with torch.no_grad():
            fused.weight.copy_(torch.cat([b.film_cond.weight for b in blocks]))
            fused.bias.copy_(torch.cat([b.film_cond.bias for b in blocks]))
        self.film_cond = make_linear(fused, precision)
        # Rows of the time table: per step, all blocks' film_time(t_emb) concatenated (built by the DDIM plan).
        self.film_time_weight = torch.cat([b.film_time.weight.detach() for b in blocks]).float()
        self.traced = TracedCall(self.forward, "fast_unet")  # how __call__ runs forward

    def time_table(self, t_emb: torch.Tensor) -> torch.Tensor:
        """(K, time_dim) timestep embeddings -> (K, nb·2H), fp32."""
        return F.linear(t_emb.float(), self.film_time_weight)

    def modulation(self, cond: torch.Tensor, time_table: torch.Tensor) -> list[tuple[torch.Tensor, ...]]:
        """cond (B, C) and a plan's time table (K, nb·2H) -> per step (gain₀, offset₀, gain₁, offset₁, …), each (B, H).

        GroupNorm's affine and FiLM compose into one per-sample affine: n·w·(1+s) + (b·(1+s) + shift).
        """
        b = cond.shape[0]
        film = self.film_cond(cond.to(self.dtype)).float()                      # (B, nb·2H)
        film = (film[None] + time_table[:, None]).view(-1, b, self.num_blocks, 2, self.hidden)
        scale1 = 1.0 + film[:, :, :, 0]
        gain = (scale1 * self.norm1_w).to(self.dtype)
        offset = (scale1 * self.norm1_b + film[:, :, :, 1]).to(self.dtype)      # (K, B, nb, H)
        return [tuple(t for pair in zip(g.unbind(1), o.unbind(1)) for t in pair) for g, o in zip(gain, offset)]

    def __call__(self, x: torch.Tensor, mods: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """ε̂ for x (B, D) given one step's modulation; returns fp32. Replayed from a trace (`traced.TracedCall`):
        at batch 1 ~0.6× the Python path's time, to the bit."""
        return self.traced(x, *mods)

    def forward(self, x: torch.Tensor, *mods: torch.Tensor) -> torch.Tensor:
        """The Python path: ε̂ for x (B, D) given one step's flat modulation (gain₀, offset₀, …)."""
        h = x.to(self.dtype)
        skips = []
        for i in range(self.num_blocks):
            if i > self.num_down:
                h = torch.cat([h, skips.pop()], dim=-1)
            gain, offset = mods[2 * i], mods[2 * i + 1]
            y = torch.addcmul(offset, F.group_norm(self.fc1[i](h), self.groups), gain)
            y = F.silu(y, inplace=True)
            w2, b2 = self.norm2[i]
            y = F.silu(F.group_norm(self.fc2[i](y), self.groups, w2, b2), inplace=True)
            skip = self.skip[i]
            h = y + (h if skip is None else skip(h))
            if i < self.num_down:
                skips.append(h)
        return self.out(h).float()
