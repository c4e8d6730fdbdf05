"""Names the DexGen controller's users share, as plain constants (no torch, no MuJoCo), so every layer can import them:
the conditioning modes and the guidance strength α the app starts with."""

from __future__ import annotations

# The model's mode embedding order; a dataset row's `mode` field is the index into it.
MODES: tuple[str, ...] = ("default", "precision_rotation")
MODE_DEFAULT, MODE_PRECISION_ROTATION = MODES.index("default"), MODES.index("precision_rotation")

# α for the shipped checkpoint, chosen by `dexgen eval noisy` on seeds 0-99 (MODEL_CARD.md): the app's, the
# console's and the evaluations' default. DexGenPolicy.act itself defaults to 0 (the plain prior).
DEFAULT_GUIDANCE_STRENGTH = 0.2
