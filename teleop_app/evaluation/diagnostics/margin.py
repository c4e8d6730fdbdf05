"""The margin curve of the goal draw: goals per episode of hold still and the scripted expert at each
`GoalConfig.unreached_margin`, and how far the first goal is from the state at its draw.

A goal drawn at margin m is one the state at the draw does not meet with every reach tolerance × m; at 0 nothing is
refused (the old draw). `first_goal_met_at_draw` is the share of first goals that the start state already meets
(margin 1): a goal holding still "reaches" at once.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .episodes import Setup, check_setup, run_episodes, setup_dict, summary


@dataclass
class Config(Setup):
    seed: int = 100
    episodes: int = 60
    episode_len_s: float = 60.0
    margins: tuple[float, ...] = (0.0, 1.0, 2.0)
    controllers: tuple[str, ...] = ("hold", "scripted")


def _first_goals(rows: list[dict], reach) -> dict:
    fg = [r["first_goal"] for r in rows]
    met = [f["pos_mm"] < 1e3 * reach.reach_pos_m and f["rot_rad"] < reach.reach_rot_rad
           and f["dq_rad"] < reach.reach_hand_q_rad for f in fg]
    return {"pos_mm_median": float(np.median([f["pos_mm"] for f in fg])),
            "rot_rad_median": float(np.median([f["rot_rad"] for f in fg])),
            "dq_rad_median": float(np.median([f["dq_rad"] for f in fg])),
            "first_goal_met_at_draw": float(np.mean(met))}


def run(cfg: Config) -> dict:
    """{margin: {controller: summary, first_goal: medians}} (margins as strings, JSON keys)."""
    from controller.experts.anygrasp_env import GoalConfig

    check_setup(cfg, cfg.controllers)
    if any(m < 0 for m in cfg.margins):
        raise ValueError(f"margins must be >= 0, got {cfg.margins}")
    out = {}
    for m in cfg.margins:
        overrides = [f"goal.unreached_margin={float(m)}"]
        row, first = {}, None
        for controller in cfg.controllers:
            rows = run_episodes(cfg, controller, overrides, label=f"margin {m}")
            row[controller] = summary(rows)
            first = first or _first_goals(rows, GoalConfig())  # the start and its first goal: the same per controller
        row["first_goal"] = first
        out[str(float(m))] = row
    return {"margins": out, "config": setup_dict(cfg)}


def format_text(result: dict) -> str:
    lines = []
    for m, row in result["margins"].items():
        f = row["first_goal"]
        goals = "  ".join(f"{c} {r['goals_per_episode']:.3f}" for c, r in row.items() if c != "first_goal")
        lines.append(f"margin {m}: goals/episode {goals}; first goal {f['pos_mm_median']:.1f} mm, "
                     f"{f['rot_rad_median']:.2f} rad, {f['dq_rad_median']:.2f} rad; met at the draw "
                     f"{f['first_goal_met_at_draw']:.2f}")
    return "\n".join(lines)
