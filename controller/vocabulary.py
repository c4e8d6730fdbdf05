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

# How a command (joint targets) becomes the motion DexGen is guided by: "fk", FK(command) − current keypoints (the
# paper's offset); "inverse_dynamics", the motion whose inverse dynamics is the command. The app's and the
# evaluations' default (controller.model.GuidanceSettings) is the README headline's "chosen target": the
# inverse-dynamics motion of the command low-passed by DEFAULT_COMMAND_FILTER (docs/dexgen-diagnostics.md).
COMMAND_MOTIONS: tuple[str, ...] = ("fk", "inverse_dynamics")
DEFAULT_COMMAND_MOTION = "inverse_dynamics"
DEFAULT_COMMAND_FILTER = 0.8
