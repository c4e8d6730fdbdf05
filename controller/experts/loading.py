"""What an Anygrasp run is built from: the expert (scripted or trained), the object's grasp cache, the task config.

Shared by the expert data source (`dexgen datagen --set source=expert`) and the evaluations.
"""
from __future__ import annotations

from pathlib import Path

EXPERT_NAMES: tuple[str, ...] = ("scripted", "mpc")  # besides a folder with a trained ExpertPolicy


def check_expert(expert: str) -> None:
    """ValueError unless `expert` is a known expert name or a folder that holds a trained ExpertPolicy: callers check
    before any worker starts, so a typo ends the run at once with this line."""
    # deferred: it pulls in mujoco, torch, which importing this module does not need
    from controller.experts.policy import CONFIG_FILE

    if expert in EXPERT_NAMES or (Path(expert) / CONFIG_FILE).is_file():
        return
    raise ValueError(f"expert {expert!r} is neither one of {EXPERT_NAMES} nor a folder with a trained expert "
                     f"({CONFIG_FILE}, from `dexgen expert train`)")


def load_expert(expert: str, object_name: str):
    """"scripted" -> ScriptedExpert(object_name); "mpc" -> MPCExpert(object_name) (privileged: `attach(task)` before
    acting); else a folder with a trained ExpertPolicy (dexgen expert train)."""
    # deferred: they pull in mujoco, torch, which importing this module does not need
    from controller.experts.mpc import MPCExpert
    from controller.experts.policy import ExpertPolicy, ScriptedExpert

    check_expert(expert)
    if expert == "scripted":
        return ScriptedExpert(object_name)
    if expert == "mpc":
        return MPCExpert(object_name)
    return ExpertPolicy.load(expert)


def grasp_cache(object_name: str, cache_dir: str | Path, seed: int):
    """`<cache_dir>/<object>.npz`, generated, hold-filtered and saved there on first use."""
    # deferred: they pull in mujoco, torch, which importing this module does not need
    from controller.experts.policy import default_cache
    from controller.grasps import GraspCache

    path = Path(cache_dir) / f"{object_name}.npz"
    if path.is_file():
        return GraspCache.load(path)
    return default_cache(object_name, seed, save_dir=cache_dir)


def task_config(object_name: str, episode_len_s: float, domain_randomization: bool, wrist_orientation: str,
                seed: int):
    # deferred: it pulls in mujoco, which importing this module does not need
    from controller.experts.anygrasp_env import AnygraspConfig, WristConfig

    return AnygraspConfig(object_name=object_name, episode_len_s=episode_len_s,
                          domain_randomization=domain_randomization, seed=seed,
                          wrist=WristConfig(orientation=wrist_orientation))
