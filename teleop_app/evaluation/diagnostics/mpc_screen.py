"""A screen of MPC cost variants on the same episodes, beside hold still: each variant is a list of MPCConfig
overrides on top of `Setup.mpc`. The defaults are the screen behind the grip term (no grip term; the first grip
term, 2·(1 − grip / 0.6 rad)₊²; the shipped weights)."""
from __future__ import annotations

from dataclasses import dataclass, field

from .episodes import Setup, base_setup, check_setup, mpc_config, run_episodes, setup_dict, summary


@dataclass
class Config(Setup):
    seed: int = 1000
    episodes: int = 12
    episode_len_s: float = 30.0
    variants: dict = field(default_factory=lambda: {
        "no_grip": ["w_grip=0"], "grip_0.6": ["w_grip=2", "grip_min_rad=0.6"], "shipped": []})
    hold: bool = True  # hold still on the same episodes


def run(cfg: Config) -> dict:
    """{variant: summary} and hold still's summary."""
    check_setup(cfg)
    if not cfg.variants:
        raise ValueError("variants is empty: name at least one, e.g. {\"shipped\": []}")
    for name, overrides in cfg.variants.items():
        try:
            mpc_config(list(cfg.mpc) + list(overrides))
        except ValueError as exc:
            raise ValueError(f"variant {name!r}: {exc}") from None
    out = {}
    for name, overrides in cfg.variants.items():
        variant = base_setup(cfg, mpc=tuple(cfg.mpc) + tuple(overrides))
        out[name] = summary(run_episodes(variant, "mpc", label=name))
    hold = summary(run_episodes(cfg, "hold")) if cfg.hold else None
    return {"variants": out, "hold": hold, "config": setup_dict(cfg)}


def format_text(result: dict) -> str:
    rows = dict(result["variants"])
    if result["hold"] is not None:
        rows["hold still"] = result["hold"]
    return "\n".join(f"{name:<12} mean hold {r['mean_hold_s']:.1f} s, median {r['median_hold_s']:.1f} s, drops "
                     f"{r['drop_rate']:.2f}, goals {r['goals_per_episode']:.2f}" for name, r in rows.items())
