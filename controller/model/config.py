"""Model configuration: one dataclass for the diffusion prior and inverse dynamics, with named presets."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from controller.vocabulary import MODES
from controller.world import NUM_KEYPOINTS, PROPRIO_STEP_DIM


@dataclass(frozen=True)
class DexGenConfig:
    """Sizes of the DexGen diffusion model (state/mode encoders + FiLM U-Net) and the inverse dynamics MLP."""

    name: str = "default"
    # Interface (fixed by the world): state = 4 steps × 72 proprio values; Δx = T × K × 3 metres; q̃ = 16 joints.
    history_len: int = 4
    horizon: int = 2
    num_keypoints: int = NUM_KEYPOINTS
    action_dim: int = 16
    modes: tuple[str, ...] = MODES
    # State encoder: MLP, GroupNorm with `norm_group_size` channels per group after every layer.
    state_hidden: int = 512
    state_layers: int = 3
    state_embed_dim: int = 256
    norm_group_size: int = 8
    mode_embed_dim: int = 32
    time_embed_dim: int = 64
    # U-Net over the flattened Δx: fully connected blocks, `unet_blocks` down, one middle, `unet_blocks` up.
    unet_hidden: int = 256
    unet_blocks: int = 3
    # Inverse dynamics: residual MLP -> Gaussian over q̃.
    id_hidden: int = 256
    id_blocks: int = 3
    id_log_std_min: float = -6.0
    id_log_std_max: float = 1.0
    # Diffusion: few training steps so DDIM with 8–12 steps skips little; cosine ᾱ keeps early steps informative.
    num_train_timesteps: int = 100
    beta_schedule: str = "cosine"
    ddim_steps: int = 10
    # x̂₀ is clipped at every DDIM step to the per-dimension range seen in training, widened by clip_margin data
    # standard deviations, and never beyond ±clip_sample: the prior never proposes motion outside its data.
    clip_sample: float = 5.0
    clip_margin: float = 0.25

    @property
    def state_dim(self) -> int:
        return self.history_len * PROPRIO_STEP_DIM

    @property
    def offset_dim(self) -> int:
        return self.horizon * self.num_keypoints * 3

    @property
    def num_modes(self) -> int:
        return len(self.modes)

    def mode_index(self, mode: str | int) -> int:
        """Index of a mode given by name or index; ValueError if unknown."""
        if isinstance(mode, str):
            if mode not in self.modes:
                raise ValueError(f"unknown mode {mode!r}; known: {self.modes}")
            return self.modes.index(mode)
        index = int(mode)
        if not 0 <= index < self.num_modes:
            raise ValueError(f"mode index {index} out of range 0..{self.num_modes - 1}")
        return index

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["modes"] = list(self.modes)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "DexGenConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown DexGenConfig fields: {sorted(unknown)}")
        data = dict(data)
        if "modes" in data:
            data["modes"] = tuple(data["modes"])
        return cls(**data)

    def __post_init__(self) -> None:
        for width in (self.state_hidden, self.state_embed_dim, self.unet_hidden):
            if width % self.norm_group_size:
                raise ValueError(f"width {width} is not a multiple of norm_group_size {self.norm_group_size}")
        if self.time_embed_dim % 2:
            raise ValueError("time_embed_dim must be even (sin/cos pairs)")
        if not 1 <= self.ddim_steps <= self.num_train_timesteps:
            raise ValueError("ddim_steps must be in 1..num_train_timesteps")


_PRESETS: dict[str, DexGenConfig] = {
    # Chosen for a CPU: ~3–4 M parameters, p99 well under 10 ms for 10 DDIM steps on one core.
    "default": DexGenConfig(name="default"),
    # The paper's appendix: U-Net hidden 768 with 3 blocks down/up, state encoder 6 layers × 1024.
    "paper": DexGenConfig(
        name="paper", state_hidden=1024, state_layers=6, state_embed_dim=512, mode_embed_dim=32,
        time_embed_dim=128, unet_hidden=768, unet_blocks=3, id_hidden=1024, id_blocks=4,
    ),
    # For tests and toy problems: trains in seconds.
    "toy": DexGenConfig(
        name="toy", state_hidden=64, state_layers=2, state_embed_dim=64, mode_embed_dim=16,
        time_embed_dim=32, unet_hidden=96, unet_blocks=3, id_hidden=64, id_blocks=2,
    ),
}


def config_by_name(name: str, **overrides) -> DexGenConfig:
    """A named preset ("default", "paper", "toy"), optionally with fields replaced."""
    if name not in _PRESETS:
        raise ValueError(f"unknown config {name!r}; known: {sorted(_PRESETS)}")
    return dataclasses.replace(_PRESETS[name], **overrides) if overrides else _PRESETS[name]


def config_names() -> tuple[str, ...]:
    return tuple(_PRESETS)
