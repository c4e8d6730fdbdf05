"""Why everything drops: hold still and the MPC with each perturbation of the task switched off in turn.

Conditions (`episodes.PERTURBATIONS`): all (the yardstick as it is), no_random_force, no_action_noise,
no_wrist_motion, no_obs_noise, palm_up (the wrist's start orientation fixed palm-up), none (all five off). The
domain-randomized model (object mass, friction, scale; hand friction; gains) is in every condition. Switching one
off keeps the others' random draws in step (the world draws the same numbers, scaled to zero).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .episodes import PERTURBATIONS, Setup, check_overrides, check_setup, run_episodes, setup_dict, summary


@dataclass
class Config(Setup):
    seed: int = 0
    episodes: int = 6
    episode_len_s: float = 20.0
    controllers: tuple[str, ...] = ("hold", "mpc")
    conditions: tuple[str, ...] = tuple(PERTURBATIONS)
    # more conditions, name -> AnygraspConfig overrides, e.g. {"light": ["randomization.object_mass_kg=[0.03,0.1]"]}
    extra: dict = field(default_factory=dict)


def _conditions(cfg: Config) -> dict[str, tuple[str, ...]]:
    unknown = [c for c in cfg.conditions if c not in PERTURBATIONS]
    if unknown:
        raise ValueError(f"unknown conditions {unknown}; known: {tuple(PERTURBATIONS)} (or add them in `extra`)")
    out = {c: PERTURBATIONS[c] for c in cfg.conditions}
    out.update({k: tuple(v) for k, v in cfg.extra.items()})
    return out


def run(cfg: Config) -> dict:
    """{controller: {condition: summary}} and, per controller, the condition whose switch-off lowers the drop rate
    most against `all` (`largest_effect`)."""
    check_setup(cfg, cfg.controllers)
    conditions = _conditions(cfg)
    check_overrides(cfg, conditions)
    results, effects = {}, {}
    for controller in cfg.controllers:
        results[controller] = {name: summary(run_episodes(cfg, controller, overrides, label=name))
                               for name, overrides in conditions.items()}
        base = results[controller].get("all")
        if base is not None:
            drops = {n: base["drop_rate"] - r["drop_rate"] for n, r in results[controller].items()
                     if n not in ("all", "none")}
            best = max(drops, key=drops.get) if drops else None
            effects[controller] = best if best is not None and drops[best] > 0 else None  # None: no switch helps
    return {"results": results, "largest_effect": effects, "conditions": {k: list(v) for k, v in conditions.items()},
            "config": setup_dict(cfg)}


def format_text(result: dict) -> str:
    lines = []
    for controller, rows in result["results"].items():
        lines.append(f"{controller}:")
        for name, r in rows.items():
            lines.append(f"  {name:<16} drops {r['drop_rate']:.2f}  mean hold {r['mean_hold_s']:.1f} s  "
                         f"median {r['median_hold_s']:.1f} s  goals {r['goals_per_episode']:.2f}  "
                         f"redraws {r['start_redraws']}")
        lines.append(f"  largest effect: {result['largest_effect'].get(controller)}")
    return "\n".join(lines)
