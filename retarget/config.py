"""Retargeting configuration: dataclasses read from a JSON file that names the robot model, its sites and the vector loss."""

from __future__ import annotations

import dataclasses
import importlib
import json
from pathlib import Path
from typing import Any

CONFIG_DIR = Path(__file__).parent / "configs"
# The robot-side name of the fixed point that stands for the human wrist keypoint (see RetargetConfig.robot_wrist_m).
WRIST = "wrist"


@dataclasses.dataclass(frozen=True)
class VectorSpec:
    """One loss vector: robot `robot_to − robot_from` should equal scale · (human_to − human_from).

    Robot ends are site names or "wrist"; human ends are lists of MANO keypoint indices whose mean is the point
    (a single index for a keypoint, two for the middle of a phalanx). A `pinch` vector gets DexPilot's
    distance-dependent target and weight (PinchSpec).
    """

    name: str
    robot_from: str
    robot_to: str
    human_from: tuple[int, ...]
    human_to: tuple[int, ...]
    weight: float = 1.0
    pinch: bool = False


@dataclasses.dataclass(frozen=True)
class PinchSpec:
    """DexPilot's pinch switch, made continuous: below `near_m` human distance the robot target length is
    `target_m` with weight `near_weight`; above `far_m` the scaled human vector with the vector's own weight;
    linear in between so the command does not jump when a pinch opens."""

    near_m: float = 0.02
    far_m: float = 0.04
    near_weight: float = 10.0
    target_m: float = 0.005
    # True: an open pinch vector asks only for the scaled human distance, not its direction, so a thumb that cannot
    # reach the human thumb's place (the Allegro's is mounted low) does not drag the fingers after it.
    open_length_only: bool = False


@dataclasses.dataclass(frozen=True)
class SolverSpec:
    """Projected Gauss–Newton with IRLS Huber weights; `reg_weight` is λ in λ‖q − q_prev‖² (rad⁻² · m²)."""

    huber_delta_m: float = 0.02
    reg_weight: float = 5e-5
    damping: float = 1e-4  # smallest Levenberg–Marquardt μ; ≈ 1% of the normal matrix diagonal, saves rejected steps
    max_iterations: int = 12  # 8 left 3 % of real 30 Hz camera frames at the cap; the rest converge in ≤ 8 as before
    tol_rad: float = 1e-3  # stop when the largest joint step is below this (≈ 0.1 mm at a fingertip)
    rtol: float = 3e-3  # ... or when a step lowered the objective by less than this fraction
    max_step_rad: float = 0.5  # a trust region: GN steps from a cold start can overshoot far past a minimum


@dataclasses.dataclass(frozen=True)
class RetargetConfig:
    """Everything a Retargeter needs; `model` is "module:function" (returns MJCF text) or a path to an MJCF/URDF.

    `robot_wrist_m` is the point of the robot base frame matched to the human wrist keypoint, and `scale` the
    human → robot length ratio; both are fitted by retarget.calibrate (see docs/retarget.md).
    """

    name: str
    model: str
    base_body: str
    joint_names: tuple[str, ...]
    keypoint_sites: tuple[str, ...]  # robot_keypoints output order
    tip_sites: tuple[str, ...]  # tip_error order
    human_tips: tuple[int, ...]  # MANO indices matched to tip_sites
    scale: float
    robot_wrist_m: tuple[float, float, float]
    vectors: tuple[VectorSpec, ...]
    pinch: PinchSpec = PinchSpec()
    solver: SolverSpec = SolverSpec()
    kinematics: str = "mujoco"  # "mujoco" (mj_kinematics + mj_jacSite) or "numpy" (retarget.kinematics chains)
    lowpass_alpha: float = 0.5  # q_cmd ← q_cmd + α (q_solved − q_cmd) per frame; 1 disables the filter
    # The frame rate lowpass_alpha is tuned for: given frame times, α is rescaled to the actual interval so the
    # filter keeps its time constant in seconds (a 30 Hz camera is smoothed as long as a 60 Hz glove, not twice).
    lowpass_reference_hz: float = 60.0
    # Given frame times, no commanded joint moves faster than this (rad/s; None: no cap): the hand's rated speed.
    max_joint_speed_rad_s: float | None = None
    source_dir: str = "."  # where relative model paths are resolved (the config file's folder)

    def __post_init__(self) -> None:
        if len(self.tip_sites) != len(self.human_tips):
            raise ValueError("tip_sites and human_tips must have the same length")
        if not 0.0 < self.lowpass_alpha <= 1.0:
            raise ValueError(f"lowpass_alpha must be in (0, 1], got {self.lowpass_alpha}")
        if self.lowpass_reference_hz <= 0:
            raise ValueError(f"lowpass_reference_hz must be positive, got {self.lowpass_reference_hz}")
        if self.max_joint_speed_rad_s is not None and self.max_joint_speed_rad_s <= 0:
            raise ValueError(f"max_joint_speed_rad_s must be positive or null, got {self.max_joint_speed_rad_s}")
        if self.scale <= 0:
            raise ValueError("scale must be positive")
        if not self.vectors:
            raise ValueError("a retarget config needs at least one vector")
        for v in self.vectors:
            for idx in (*v.human_from, *v.human_to):
                if not 0 <= idx < 21:
                    raise ValueError(f"vector {v.name!r}: human keypoint index {idx} is not in 0..20")
            if not v.human_from or not v.human_to:
                raise ValueError(f"vector {v.name!r}: human ends need at least one keypoint index")

    @classmethod
    def from_dict(cls, d: dict[str, Any], source_dir: str | Path = ".") -> RetargetConfig:
        """Build from plain data (the parsed JSON); unknown keys raise so a typo does not pass silently."""
        d = dict(d)
        vectors = tuple(
            VectorSpec(
                name=v["name"], robot_from=v["robot_from"], robot_to=v["robot_to"],
                human_from=tuple(int(i) for i in _as_list(v["human_from"])),
                human_to=tuple(int(i) for i in _as_list(v["human_to"])),
                weight=float(v.get("weight", 1.0)), pinch=bool(v.get("pinch", False)),
            )
            for v in d.pop("vectors")
        )
        pinch = PinchSpec(**d.pop("pinch", {}))
        solver = SolverSpec(**d.pop("solver", {}))
        d.pop("comment", None)
        try:
            return cls(
                name=d.pop("name"), model=d.pop("model"), base_body=d.pop("base_body"),
                joint_names=tuple(d.pop("joint_names")), keypoint_sites=tuple(d.pop("keypoint_sites")),
                tip_sites=tuple(d.pop("tip_sites")), human_tips=tuple(int(i) for i in d.pop("human_tips")),
                scale=float(d.pop("scale")), robot_wrist_m=tuple(float(x) for x in d.pop("robot_wrist_m")),
                vectors=vectors, pinch=pinch, solver=solver,
                kinematics=str(d.pop("kinematics", "mujoco")),
                lowpass_alpha=float(d.pop("lowpass_alpha", 0.5)),
                lowpass_reference_hz=float(d.pop("lowpass_reference_hz", 60.0)),
                max_joint_speed_rad_s=_float_or_none(d.pop("max_joint_speed_rad_s", None)), source_dir=str(source_dir),
                **_no_extra(d),
            )
        except KeyError as exc:
            raise ValueError(f"retarget config lacks field {exc.args[0]!r}") from None

    @classmethod
    def load(cls, path_or_name: str | Path) -> RetargetConfig:
        """A JSON file path, or the name of a bundled config (e.g. "allegro_right" → retarget/configs/allegro_right.json)."""
        path = Path(path_or_name)
        if not path.suffix and not path.exists():
            path = CONFIG_DIR / f"{path_or_name}.json"
        if not path.exists():
            known = ", ".join(sorted(p.stem for p in CONFIG_DIR.glob("*.json")))
            raise FileNotFoundError(f"no retarget config {str(path_or_name)!r} (bundled: {known})")
        return cls.from_dict(json.loads(path.read_text()), source_dir=path.parent)

    def replace(self, **changes: Any) -> RetargetConfig:
        """A copy with fields changed; `solver`/`pinch` may be given as dicts of the fields to change."""
        for key, cur in (("solver", self.solver), ("pinch", self.pinch)):
            if isinstance(changes.get(key), dict):
                changes[key] = dataclasses.replace(cur, **changes[key])
        return dataclasses.replace(self, **changes)

    def model_xml_or_path(self) -> tuple[str, bool]:
        """(MJCF text, False) for a "module:function" model, else (absolute file path, True)."""
        if ":" in self.model and not Path(self.model).exists():
            module_name, func_name = self.model.split(":", 1)
            func = getattr(importlib.import_module(module_name), func_name)
            return str(func()), False
        path = Path(self.model)
        if not path.is_absolute():
            path = Path(self.source_dir) / path
        return str(path.resolve()), True


def _as_list(v: Any) -> list[Any]:
    return list(v) if isinstance(v, (list, tuple)) else [v]


def _float_or_none(v: Any) -> float | None:
    return None if v is None else float(v)


def _no_extra(d: dict[str, Any]) -> dict[str, Any]:
    if d:
        raise ValueError(f"unknown retarget config fields: {', '.join(sorted(d))}")
    return {}
