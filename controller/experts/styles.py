"""Manipulation styles: the paper's w_style / w_reg variety (plus the action step) that makes fast or slow experts."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .rewards import RewardConfig


@dataclass(frozen=True)
class Style:
    """One style: reward weights on the fingertip-velocity and regularization terms and the largest target step."""

    name: str
    w_style: float
    w_reg: float
    action_scale_rad: float  # largest joint-target change per 0.1 s control step
    description: str


STYLES: dict[str, Style] = {
    "default": Style("default", w_style=0.2, w_reg=1.0, action_scale_rad=0.10,
                     description="moderate speed: the defaults of RewardConfig"),
    "fast": Style("fast", w_style=0.0, w_reg=0.3, action_scale_rad=0.20,
                  description="no fingertip-velocity penalty, light regularization, twice the target step"),
    "slow": Style("slow", w_style=1.5, w_reg=3.0, action_scale_rad=0.05,
                  description="strong fingertip-velocity and work/torque penalties, half the target step"),
}


def get_style(name: str) -> Style:
    """The style called `name`; ValueError listing the known ones otherwise."""
    try:
        return STYLES[name]
    except KeyError:
        raise ValueError(f"unknown style {name!r}; known: {', '.join(STYLES)}") from None


def apply_style(reward: RewardConfig, style: Style | str) -> RewardConfig:
    """A copy of `reward` with the style's w_style and w_reg."""
    style = get_style(style) if isinstance(style, str) else style
    return dataclasses.replace(reward, w_style=style.w_style, w_reg=style.w_reg)
