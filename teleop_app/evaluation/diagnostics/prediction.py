"""How well the MPC's model predicts the object one control step (0.1 s) ahead, per perturbation condition.

Each step the MPC's own `predict` rolls the world out under the targets about to be applied (from the privileged
state, the wrist moving on at its present velocity, the random force held); then the task steps. The error is the
world-frame distance between the predicted and the real object position; the motion is how far the object really
moved in that step. With an error as large as the motion, a plan is scored on a future that does not happen.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controller.experts.anygrasp_env import AnygraspTask
from controller.experts.loading import grasp_cache
from controller.world import HAND_Q_LOWER, HAND_Q_UPPER

from .episodes import PERTURBATIONS, Setup, check_overrides, check_setup, episode_config, make_controller, setup_dict


def _default_conditions() -> dict:
    named = ("all", "no_random_force", "no_action_noise", "no_wrist_motion")
    return {"no_dr": ["domain_randomization=false"], **{n: list(PERTURBATIONS[n]) for n in named}}


@dataclass
class Config(Setup):
    seed: int = 0
    episodes: int = 3
    episode_len_s: float = 6.0  # up to 60 predictions per episode (fewer where the object drops)
    controller: str = "hold"  # what acts while the predictions are checked: hold | scripted | mpc
    # name -> AnygraspConfig overrides; "no_dr" is the nominal model without any randomization
    conditions: dict = field(default_factory=_default_conditions)


def _applied(task: AnygraspTask, targets: np.ndarray) -> np.ndarray:
    """The targets step_targets will apply: within action_scale_rad of the present ones, inside the joint range."""
    cur, a = task.world.hand_target, task.cfg.action_scale_rad
    return np.clip(np.clip(targets, cur - a, cur + a), HAND_Q_LOWER, HAND_Q_UPPER)


def _condition(cfg: Config, overrides) -> dict:
    from controller.experts.mpc import MPCConfig, MPCExpert

    cache = grasp_cache(cfg.object_name, cfg.grasp_cache_dir, cfg.seed)
    errors, motions = [], []
    for e in range(cfg.episodes):
        task = AnygraspTask(episode_config(cfg, e, overrides), cache, seed=cfg.seed + e)
        task.reset()
        controller = make_controller(cfg.controller, cfg)
        controller.start(task, cfg.seed + e)
        model = MPCExpert(cfg.object_name, MPCConfig(rollouts=4, horizon_steps=1))
        model.attach(task, seed=cfg.seed + e)
        o = task.world.layout.object_qpos
        while True:
            q = _applied(task, controller.targets(task))
            predicted = model.predict(q[None, None])[0][0, 0, o:o + 3]
            before = task.world.data.qpos[o:o + 3].copy()
            info = task.step_targets(q)
            after = task.world.data.qpos[o:o + 3]
            errors.append(float(np.linalg.norm(predicted - after)))
            motions.append(float(np.linalg.norm(after - before)))
            if info.dropped or info.timeout:
                break
        model.close()
    err, mot = 1e3 * np.asarray(errors), 1e3 * np.asarray(motions)
    return {"predictions": len(err), "error_mm_median": float(np.median(err)), "error_mm_p90": float(np.percentile(err, 90)),
            "motion_mm_median": float(np.median(mot)), "error_over_motion": float(np.median(err) / max(np.median(mot), 1e-9))}


def run(cfg: Config) -> dict:
    """{condition: prediction error and real motion (mm, medians)}."""
    check_setup(cfg, (cfg.controller,))
    conditions = {k: tuple(v) for k, v in cfg.conditions.items()}
    if not conditions:
        raise ValueError("conditions is empty")
    check_overrides(cfg, conditions)
    return {"conditions": {name: _condition(cfg, ovr) for name, ovr in conditions.items()}, "config": setup_dict(cfg)}


def format_text(result: dict) -> str:
    return "\n".join(f"{name:<16} error {r['error_mm_median']:.2f} mm median (p90 {r['error_mm_p90']:.2f}), real "
                     f"motion {r['motion_mm_median']:.2f} mm, {r['predictions']} predictions"
                     for name, r in result["conditions"].items())
