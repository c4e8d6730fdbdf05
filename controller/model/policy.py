"""DexGenPolicy: state + mode + optional command -> (joint targets q̃, keypoint offsets Δx) by guided sampling."""

from __future__ import annotations

import copy
import logging
import warnings
from collections.abc import Sequence
from functools import partial

import numpy as np
import torch
from torch import nn

from controller.world import HAND_Q_LOWER, HAND_Q_UPPER

from .config import DexGenConfig
from .fast_unet import FastUNet
from .inverse_dynamics import mean_and_offset_jacobian
from .network import DexGenNetwork
from .normalizer import Normalizer
from .sampling import DDIMPlan, build_ddim_plan, check_guidance, guided_ddim
from .traced import TracedCall

log = logging.getLogger(__name__)

PRECISIONS: tuple[str, ...] = ("fp32", "bf16", "int8")


class DexGenPolicy:
    """Inference wrapper holding the network, its normalizer and per-step-count DDIM plans.

    precision: "fp32"; "bf16" (weights and activations of the large Linear stacks in bfloat16, guidance in fp32);
    "int8" (dynamic int8 quantization of the Linear layers of the state encoder, U-Net and inverse dynamics).
    guidance_schedule, guidance_norm: how α is spread over the DDIM steps and whether the pull is normalized
    (`sampling.GUIDANCE_SCHEDULES`, `sampling.GUIDANCE_NORMS`). command_horizon: how many of the T future steps
    the command guides (0 = all); the later ones are the prior's.
    """

    def __init__(self, network: DexGenNetwork, normalizer: Normalizer, *, precision: str = "fp32",
                 seed: int | None = None, guidance_schedule: str = "variance", guidance_norm: str = "none",
                 command_horizon: int = 0) -> None:
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        check_guidance(guidance_schedule, guidance_norm, command_horizon, network.config.horizon)
        self.guidance_schedule = guidance_schedule
        self.guidance_norm = guidance_norm
        self.command_horizon = int(command_horizon)
        self.config: DexGenConfig = network.config
        self.normalizer = normalizer
        self.precision = precision
        self.net = _prepare(network, precision)
        self.fast_unet = FastUNet(network.unet, precision)
        self._gauss_newton_calls: dict[tuple[int, float], TracedCall] = {}  # (iterations, damping) -> the solve
        self._dtype = torch.bfloat16 if precision == "bf16" else torch.float32
        self._plans: dict[int, tuple[DDIMPlan, torch.Tensor]] = {}
        self.generator = torch.Generator()
        self.reseed(seed)
        self._clip_lo, self._clip_hi = normalizer.normalized_bounds("keypoint_offsets", self.config.clip_margin,
                                                                    self.config.clip_sample)
        self._q_lower = torch.as_tensor(HAND_Q_LOWER, dtype=torch.float32)
        self._q_upper = torch.as_tensor(HAND_Q_UPPER, dtype=torch.float32)

    @property
    def offset_clip_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(low, high) of the normalized keypoint offsets that sampling clips to (the model's clip_margin)."""
        return self._clip_lo, self._clip_hi

    @property
    def modes(self) -> tuple[str, ...]:
        return self.config.modes

    def reseed(self, seed: int | None) -> None:
        """Restart the sampling noise stream (None: from OS entropy)."""
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(int(seed))

    def plan(self, ddim_steps: int) -> tuple[DDIMPlan, torch.Tensor]:
        """The cached DDIM plan for a step count and its FiLM time table (K, blocks·2H), built on first use."""
        if ddim_steps not in self._plans:
            with torch.inference_mode():
                plan = build_ddim_plan(self.net.unet, self.net.schedule, ddim_steps)
                self._plans[ddim_steps] = (plan, self.fast_unet.time_table(plan.time_emb))
        return self._plans[ddim_steps]

    def act(self, state: np.ndarray, mode: str | int = "default", input_offsets: np.ndarray | None = None,
            guidance_strength: float = 0.0, ddim_steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One action: sample Δx from the prior, guided toward the command, and q̃ from the inverse dynamics.

        Args:
            state: the proprioception history (288,) (`controller.world.ProprioHistory`).
            mode: a mode name of `config.modes` or its index.
            input_offsets: the operator's command as keypoint offsets (T, K, 3) or (K, 3), metres; None: no command.
            guidance_strength: α; 0 (or no command) samples the prior.
            ddim_steps: DDIM steps (default: the checkpoint's).
        Returns:
            (q̃ (16,) joint targets, the inverse dynamics mean clamped to the joint limits; Δx (T, K, 3) metres).
        Raises:
            ValueError: a wrong shape, non-finite inputs, a negative α or ddim_steps out of range.
        """
        state = np.asarray(state, dtype=np.float32)
        if state.shape != (self.config.state_dim,):
            raise ValueError(f"state must have shape ({self.config.state_dim},), got {state.shape}")
        offsets = None if input_offsets is None else np.asarray(input_offsets, dtype=np.float32)[None]
        q, dx = self.sample(state[None], [mode], offsets, guidance_strength, ddim_steps)
        return q[0], dx[0]

    def sample(self, state: np.ndarray, mode: Sequence[str | int] | str | int = "default",
               input_offsets: np.ndarray | None = None, guidance_strength: float = 0.0,
               ddim_steps: int | None = None, noise: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Batched `act`: state (B, 288), mode per row (or one for all), input_offsets (B, T, K, 3) / (B, K, 3).

        noise: optional initial x_T (B, T·K·3) in normalized units, instead of drawing from the policy's generator.
        Returns float64 arrays q̃ (B, 16) and Δx (B, T, K, 3).
        """
        cfg = self.config
        state_t = torch.as_tensor(np.asarray(state, dtype=np.float32))
        if state_t.ndim != 2 or state_t.shape[1] != cfg.state_dim:
            raise ValueError(f"state must have shape (B, {cfg.state_dim}), got {tuple(state_t.shape)}")
        if not torch.isfinite(state_t).all():
            raise ValueError("state contains non-finite values")
        b = state_t.shape[0]
        modes = [mode] * b if isinstance(mode, (str, int, np.integer)) else list(mode)
        if len(modes) != b:
            raise ValueError(f"got {len(modes)} modes for a batch of {b}")
        mode_t = torch.tensor([cfg.mode_index(m) for m in modes], dtype=torch.long)
        alpha = float(guidance_strength)
        if not np.isfinite(alpha) or alpha < 0:
            raise ValueError(f"guidance_strength must be finite and >= 0, got {guidance_strength}")
        steps = cfg.ddim_steps if ddim_steps is None else int(ddim_steps)
        target = None if input_offsets is None else self._check_offsets(input_offsets, b)
        if noise is None:
            x = torch.randn((b, cfg.offset_dim), generator=self.generator)
        else:
            x = torch.as_tensor(np.asarray(noise, dtype=np.float32)).reshape(b, cfg.offset_dim).clone()
        if not 1 <= steps <= cfg.num_train_timesteps:
            raise ValueError(f"ddim_steps must be in 1..{cfg.num_train_timesteps}, got {steps}")
        plan, time_table = self.plan(steps)
        norm = self.normalizer
        with torch.inference_mode():
            state_n = norm.normalize("state", state_t)
            cond = self.net.encode_condition(state_n.to(self._dtype), mode_t)
            mods = self.fast_unet.modulation(cond, time_table)
            fast = self.fast_unet
            x0_n = guided_ddim(lambda x_k, k: fast(x_k, mods[k]), plan, x,
                               offset_mean=norm.mean["keypoint_offsets"], offset_std=norm.std["keypoint_offsets"],
                               clip_lo=self._clip_lo, clip_hi=self._clip_hi, input_offsets=target, guidance_strength=alpha,
                               guidance_schedule=self.guidance_schedule, guidance_norm=self.guidance_norm,
                               guided_dims=self.command_horizon * cfg.num_keypoints * 3)
            q_n = self.net.inverse_dynamics.mean(state_n.to(self._dtype), x0_n.to(self._dtype)).float()
            q = torch.maximum(torch.minimum(norm.unnormalize("hand_q_target", q_n), self._q_upper), self._q_lower)
            dx = norm.unnormalize("keypoint_offsets", x0_n)
        return (q.double().numpy(),
                dx.double().numpy().reshape(b, cfg.horizon, cfg.num_keypoints, 3))

    def traced_calls(self) -> list[TracedCall]:
        """The graphs this policy replays from traces: the U-Net, and one Gauss-Newton solve per setting used."""
        return [self.fast_unet.traced, *self._gauss_newton_calls.values()]

    def warm_up(self) -> None:
        """Record the batch-1 traces (`controller.model.traced`: the U-Net, the Gauss-Newton solve) now rather than in
        the first real action, which they would delay by ~0.3 s; draws nothing from the policy's generator."""
        cfg = self.config
        state = self.normalizer.mean["state"].numpy().astype(np.float32)
        zeros = np.zeros((1, cfg.horizon, cfg.num_keypoints, 3), np.float32)
        self.sample(state[None], input_offsets=zeros, guidance_strength=0.1, noise=zeros.reshape(1, -1))
        if self.precision != "int8":
            self.motion_for_targets(state, np.zeros(cfg.action_dim, np.float32))

    def motion_for_targets(self, state: np.ndarray, q_target: np.ndarray, iterations: int = 4,
                           damping: float = 1e-3) -> np.ndarray:
        """The keypoint motion Δx whose inverse dynamics is q_target: the command as the motion it would cause.

        A command's FK offset from the keypoints is not the motion its targets produce (a held object stops the
        fingers short of their targets), so guiding by it asks the prior for motion the hand never makes. This
        inverts the learned inverse dynamics instead: damped Gauss-Newton steps (min-norm, from the data's mean
        motion) on ‖ID(state, Δx) − q_target‖ in normalized units, Δx kept inside the data's bounds.

        Args:
            state: the proprioception history (288,).
            q_target: the command's joint targets (16,), rad.
            iterations: Gauss-Newton steps; damping: the λ of (J Jᵀ + λ I).
        Returns:
            Δx (T, K, 3) metres, to pass as `input_offsets` to `act`.
        Raises:
            ValueError: wrong shapes, non-finite inputs, or int8 precision (its quantized layers have no gradient).
        """
        cfg = self.config
        if self.precision == "int8":
            raise ValueError("motion_for_targets needs gradients: use precision fp32 or bf16, not int8")
        state = np.asarray(state, dtype=np.float32)
        q_target = np.asarray(q_target, dtype=np.float32)
        if state.shape != (cfg.state_dim,) or q_target.shape != (cfg.action_dim,):
            raise ValueError(f"state must be ({cfg.state_dim},) and q_target ({cfg.action_dim},), "
                             f"got {state.shape} and {q_target.shape}")
        if not (np.all(np.isfinite(state)) and np.all(np.isfinite(q_target))):
            raise ValueError("state or q_target contains non-finite values")
        norm = self.normalizer
        state_n = norm.normalize("state", torch.from_numpy(state)[None]).to(self._dtype)
        goal_n = norm.normalize("hand_q_target", torch.from_numpy(q_target)[None])[0]
        key = (int(iterations), float(damping))
        solve = self._gauss_newton_calls.get(key)
        if solve is None:  # replayed from a trace: the loop is ~40 small ops an iteration at batch 1
            solve = TracedCall(partial(self._gauss_newton, iterations=key[0], damping=key[1]), "motion_for_targets")
            self._gauss_newton_calls[key] = solve
        with torch.no_grad():
            dx = norm.unnormalize("keypoint_offsets", solve(state_n, goal_n))
        return dx.double().numpy().reshape(cfg.horizon, cfg.num_keypoints, 3)

    def _gauss_newton(self, state_n: torch.Tensor, goal_n: torch.Tensor, iterations: int, damping: float
                      ) -> torch.Tensor:
        """motion_for_targets' solve in normalized units: Δx (1, T·K·3) from the data's mean motion (zero)."""
        cfg = self.config
        inverse = self.net.inverse_dynamics
        x = torch.zeros(1, cfg.offset_dim)
        eye = damping * torch.eye(cfg.action_dim)
        with torch.no_grad():
            for _ in range(iterations):
                q, jac = mean_and_offset_jacobian(inverse, state_n, x)  # (16,), (16, T·K·3)
                residual = q.float() - goal_n
                x = x - (jac.T @ torch.linalg.solve(jac @ jac.T + eye, residual))[None]
                x = torch.maximum(torch.minimum(x, self._clip_hi), self._clip_lo)
        return x

    def _check_offsets(self, input_offsets: np.ndarray, b: int) -> torch.Tensor:
        cfg = self.config
        arr = np.asarray(input_offsets, dtype=np.float32)
        if arr.shape == (b, cfg.num_keypoints, 3):  # one target offset for every future step, as in the paper
            arr = np.repeat(arr[:, None], cfg.horizon, axis=1)
        if arr.shape != (b, cfg.horizon, cfg.num_keypoints, 3):
            raise ValueError(f"input_offsets must have shape ({cfg.horizon}, {cfg.num_keypoints}, 3) per sample, "
                             f"got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("input_offsets contains non-finite values")
        return torch.from_numpy(arr.reshape(b, cfg.offset_dim))


def _prepare(network: DexGenNetwork, precision: str) -> DexGenNetwork:
    """An eval-mode copy converted for inference; the caller's network is left untouched."""
    net = copy.deepcopy(network).eval()
    for p in net.parameters():
        p.requires_grad_(False)
    if precision == "bf16":
        # The U-Net runs through FastUNet (its own bf16 copy); its timestep MLP runs once per plan, in fp32.
        for module in (net.state_encoder, net.mode_encoder, net.inverse_dynamics):
            module.to(torch.bfloat16)
    elif precision == "int8":
        with warnings.catch_warnings():
            # torch.ao dynamic quantization is deprecated in favour of torchao, but is what torch 2.13 ships.
            warnings.simplefilter("ignore")
            from torch.ao.quantization import quantize_dynamic

            net.state_encoder = quantize_dynamic(net.state_encoder, {nn.Linear}, dtype=torch.qint8)
            net.inverse_dynamics = quantize_dynamic(net.inverse_dynamics, {nn.Linear}, dtype=torch.qint8)
    return net
