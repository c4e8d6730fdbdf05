"""Names the DexGen controller's parts and users share, as plain constants (no torch, no MuJoCo), so every layer can
import them: the conditioning modes, the keys of a training batch and the guidance strength α the app starts with."""

from __future__ import annotations

# The model's mode embedding order; a dataset row's `mode` field is the index into it.
MODES: tuple[str, ...] = ("default", "precision_rotation")
MODE_DEFAULT, MODE_PRECISION_ROTATION = MODES.index("default"), MODES.index("precision_rotation")

# A training batch (controller.data.ShardDataset yields it, controller.model.batch_to_tensors checks it): state (B, 288),
# mode (B,) int, keypoint_offsets (B, T, K, 3) metres, hand_q_target (B, 16).
BATCH_KEYS: tuple[str, ...] = ("state", "mode", "keypoint_offsets", "hand_q_target")

# α for the shipped checkpoint, chosen by `dexgen eval noisy` on seeds 0-99 (MODEL_CARD.md): the app's, the
# console's and the evaluations' default. DexGenPolicy.act itself defaults to 0 (the plain prior).
DEFAULT_GUIDANCE_STRENGTH = 0.2
