"""`dexgen expert train|eval`: train the Anygrasp-to-Anygrasp PPO expert pi_exp, or evaluate it / the scripted expert."""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger("dexgen.expert")


def _task_config():
    # deferred: it pulls in mujoco, torch, which importing this module does not need
    from controller.experts import AnygraspConfig

    return AnygraspConfig()


def _ppo_config():
    # deferred: it pulls in mujoco, torch, which importing this module does not need
    from controller.experts import cpu_config

    return cpu_config()


@dataclass
class ExpertTrainConfig:
    """What `dexgen expert train` runs; override as task.x=… / task.wrist.x=… / task.reward.x=… / ppo.x=…."""

    task: object = field(default_factory=_task_config)
    ppo: object = field(default_factory=_ppo_config)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="expert_command", required=True, metavar="{train,eval}")
    train = sub.add_parser("train", help="PPO on Anygrasp-to-Anygrasp; writes the policy, curve.csv (+ .png), summary")
    train.add_argument("--object", default="cube_large", metavar="NAME")
    train.add_argument("--minutes", type=float, default=3.0, help="wall-clock training budget")
    train.add_argument("--iterations", type=int, default=None, help="stop after this many PPO iterations instead")
    train.add_argument("--out", default="runs/expert", metavar="DIR")
    train.add_argument("--config", default="cpu", choices=["cpu", "paper"], help="PPO size (default cpu)")
    train.add_argument("--style", default="default", help="default | fast | slow (controller.experts.STYLES)")
    train.add_argument("--warm-start", choices=["none", "scripted"], default="none",
                       help="clone the scripted expert before PPO (its rollout is the curve's row 0)")
    train.add_argument("--warm-start-steps", type=int, default=256, help="batched steps of the warm-start expert")
    train.add_argument("--eval-episodes", type=int, default=20, help="evaluate the result on this many episodes (0: skip)")
    _common(train)
    ev = sub.add_parser("eval", help="goal success rate, hold duration and goals per episode of an expert")
    who = ev.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", metavar="DIR", help="a saved pi_exp (policy.safetensors + policy.json)")
    who.add_argument("--scripted", action="store_true", help="the scripted PD expert (no training)")
    ev.add_argument("--object", default="cube_large", metavar="NAME", help="object for --scripted")
    ev.add_argument("--episodes", type=int, default=20)
    _common(ev)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--grasps", metavar="NPZ", help="grasp cache (default data/grasps/NAME.npz, else generated)")
    p.add_argument("--n-grasps", type=int, default=1500, help="grasps to generate when there is no cache")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override the config, e.g. --set task.wrist.orientation=palm_up --set ppo.lr=1e-4")


def main(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(1)  # the machine's cores are shared; one thread per process
    try:
        return _train(args) if args.expert_command == "train" else _eval(args)
    except ValueError as exc:
        log.error("%s", exc)
        return 2


def _cache(args: argparse.Namespace, object_name: str, save_dir: Path | None):
    # deferred: they pull in mujoco, torch, which importing this module does not need
    from controller.experts import default_cache
    from controller.grasps import GraspCache

    if args.grasps:
        return GraspCache.load(args.grasps)
    return default_cache(object_name, seed=args.seed, n=args.n_grasps, save_dir=save_dir)


def _train(args: argparse.Namespace) -> int:
    # deferred: they pull in mujoco, torch, which importing this module does not need
    from controller.experts import PPO_CONFIGS, AnygraspEnv, ExpertPolicy, ScriptedExpert, evaluate, get_style, train
    from controller.experts.styles import apply_style
    from controller.world import get_object
    from teleop_app.overrides import apply_overrides

    get_object(args.object)
    style = get_style(args.style)
    base = ExpertTrainConfig(ppo=PPO_CONFIGS[args.config]())
    base.task = dataclasses.replace(base.task, object_name=args.object, seed=args.seed,
                                    action_scale_rad=style.action_scale_rad,
                                    reward=apply_style(base.task.reward, style))
    base.ppo = dataclasses.replace(base.ppo, seed=args.seed)
    cfg = apply_overrides(base, args.set)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = _cache(args, args.object, out / "grasps")
    log.info("grasp cache: %d grasps of %s; PPO %s, style %s, %d envs x %d steps", len(cache), args.object,
             args.config, style.name, cfg.ppo.n_envs, cfg.ppo.rollout_steps)
    env = AnygraspEnv(cfg.task, cache, n_envs=cfg.ppo.n_envs)
    warm = ScriptedExpert(args.object) if args.warm_start == "scripted" else None
    ppo, curve = train(env, cfg.ppo, minutes=None if args.iterations else args.minutes, iterations=args.iterations,
                       warm_start=warm, warm_start_steps=args.warm_start_steps)
    n_iterations = sum(1 for row in curve if row["iteration"] > 0)
    write_curve(curve, out / "curve.csv")
    plot_curve(curve, out / "curve.png")
    policy = ExpertPolicy.from_actor_critic(ppo.model, cfg.task, style=style.name,
                                            extra={"ppo": dataclasses.asdict(cfg.ppo), "train_iterations": n_iterations,
                                                   "train_env_steps": curve[-1]["env_steps"],
                                                   "train_wall_s": curve[-1]["wall_s"]})
    policy.save(out)
    summary = {"out": str(out), "iterations": n_iterations, "env_steps": curve[-1]["env_steps"],
               "wall_s": curve[-1]["wall_s"], "env_steps_per_s": curve[-1]["env_steps"] / max(curve[-1]["wall_s"], 1e-9),
               "first": curve[0], "last": curve[-1]}
    if args.eval_episodes > 0:
        summary["eval"] = evaluate(policy, args.eval_episodes, seed=args.seed + 1, cache=cache, cfg=cfg.task)
    (out / "train.json").write_text(json.dumps(summary, indent=2) + "\n")
    log.info("wrote %s (policy.safetensors, policy.json, curve.csv, train.json)", out)
    if args.json:
        sys.stdout.write(json.dumps(summary) + "\n")
    return 0


def _eval(args: argparse.Namespace) -> int:
    # deferred: they pull in mujoco, torch, which importing this module does not need
    from controller.experts import ExpertPolicy, ScriptedExpert, evaluate
    from controller.world import get_object
    from teleop_app.overrides import apply_overrides

    if args.policy:
        policy = ExpertPolicy.load(args.policy)
        task = policy.task_config()
    else:
        get_object(args.object)
        policy = ScriptedExpert(args.object)
        task = ExpertTrainConfig().task
    task = dataclasses.replace(task, object_name=policy.object_name, seed=args.seed)
    task = apply_overrides(ExpertTrainConfig(task=task), args.set).task
    result = evaluate(policy, args.episodes, seed=args.seed, cache=_cache(args, policy.object_name, None), cfg=task)
    result["expert"] = args.policy or "scripted"
    log.info("%s: goal success %.2f, hold %.2f s, goals/episode %.2f, drops %.2f", result["expert"],
             result["goal_success_rate"], result["mean_hold_duration_s"], result["goals_per_episode"], result["drop_rate"])
    if args.json:
        sys.stdout.write(json.dumps(result) + "\n")
    return 0


def write_curve(curve: list[dict], path: Path) -> Path:
    """The learning curve, one row per PPO iteration."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(curve[0]))
        writer.writeheader()
        writer.writerows(curve)
    return path


def plot_curve(curve: list[dict], path: Path) -> Path | None:
    """Reward per step, goals per 100 steps and episode duration against env steps (skipped without matplotlib)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.info("matplotlib not installed: no %s", path)
        return None
    steps = [r["env_steps"] for r in curve]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.5))
    for ax, key, label in zip(axes, ("reward_per_step", "goals_per_100_steps", "episode_duration_s"),
                              ("reward per step", "goals reached per 100 steps", "episode duration (s)")):
        ax.plot(steps, [r[key] for r in curve], marker=".")
        ax.set_xlabel("env steps")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
