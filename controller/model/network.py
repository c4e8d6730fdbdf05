"""DexGenNetwork: all trainable parts in one module whose forward() is the training loss (so DDP can wrap it)."""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .config import DexGenConfig
from .inverse_dynamics import InverseDynamics
from .schedule import NoiseSchedule
from .state_encoder import ModeEncoder, StateEncoder
from .unet import FiLMUNet


class DexGenNetwork(nn.Module):
    """Diffusion prior p(Δx | state, mode) (encoders + FiLM U-Net) and inverse dynamics p(q̃ | state, Δx)."""

    def __init__(self, config: DexGenConfig) -> None:
        super().__init__()
        self.config = config
        self.state_encoder = StateEncoder(config.state_dim, config.state_hidden, config.state_layers,
                                          config.state_embed_dim, config.norm_group_size)
        self.mode_encoder = ModeEncoder(config.num_modes, config.mode_embed_dim)
        self.unet = FiLMUNet(config.offset_dim, config.unet_hidden, config.unet_blocks,
                             config.state_embed_dim + config.mode_embed_dim, config.time_embed_dim,
                             config.norm_group_size)
        self.inverse_dynamics = InverseDynamics(config.state_dim, config.offset_dim, config.action_dim,
                                                config.id_hidden, config.id_blocks,
                                                config.id_log_std_min, config.id_log_std_max)
        self.schedule = NoiseSchedule(config.num_train_timesteps, config.beta_schedule)

    def encode_condition(self, state: torch.Tensor, mode: torch.Tensor) -> torch.Tensor:
        """Normalized state (B, S) and mode indices (B,) -> FiLM condition (B, state_embed + mode_embed)."""
        return torch.cat([self.state_encoder(state), self.mode_encoder(mode)], dim=-1)

    def forward(self, state: torch.Tensor, mode: torch.Tensor, keypoint_offsets: torch.Tensor,
                hand_q_target: torch.Tensor, nll_weight: float = 0.1,
                generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Losses on one normalized batch: ε-prediction MSE, inverse dynamics MSE on the mean and Gaussian NLL.

        The NLL sees a detached mean, so it only fits the log-std; the mean is trained by MSE as in the paper.
        """
        x0 = keypoint_offsets
        b = x0.shape[0]
        t = torch.randint(0, self.schedule.num_timesteps, (b,), device=x0.device, generator=generator)
        noise = torch.randn(x0.shape, device=x0.device, dtype=x0.dtype, generator=generator)
        x_t = self.schedule.add_noise(x0, noise, t)
        eps = self.unet(x_t, t, self.encode_condition(state, mode))
        diffusion = F.mse_loss(eps, noise)

        mean, log_std = self.inverse_dynamics(state, x0)
        id_mse = F.mse_loss(mean, hand_q_target)
        z = (hand_q_target - mean.detach()) * torch.exp(-log_std)
        id_nll = (0.5 * z * z + log_std).mean()
        total = diffusion + id_mse + nll_weight * id_nll
        return {"loss": total, "diffusion": diffusion.detach(), "id_mse": id_mse.detach(), "id_nll": id_nll.detach()}


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
