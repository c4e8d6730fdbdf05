"""How much a firmer grip buys: hold still with its start targets pressed `squeeze` rad further along the fingers'
closing direction (reached at the task's 0.1 rad per step, then held), on the same episodes for every squeeze.

`mean_grip_rad` is Σ (target − q) along the closing direction over the episode: how hard the fingers press."""
from __future__ import annotations

from dataclasses import dataclass

from .episodes import Hold, Setup, check_setup, run_episodes, setup_dict, summary


@dataclass
class Config(Setup):
    seed: int = 1000
    episodes: int = 30
    episode_len_s: float = 60.0
    squeeze_rad: tuple[float, ...] = (0.0, 0.1, 0.2)


def run(cfg: Config) -> dict:
    """{squeeze (str): summary of hold still at that extra squeeze}."""
    check_setup(cfg)
    out = {str(float(s)): summary(run_episodes(cfg, "hold", controller_factory=lambda s=s: Hold(s),
                                       label=f"+{s} rad"))
           for s in cfg.squeeze_rad}
    return {"squeeze": out, "config": setup_dict(cfg)}


def format_text(result: dict) -> str:
    return "\n".join(f"+{s} rad: mean hold {r['mean_hold_s']:.1f} s, median {r['median_hold_s']:.1f} s, drops "
                     f"{r['drop_rate']:.2f}, grip {r['mean_grip_rad']:.2f} rad" for s, r in result["squeeze"].items())
