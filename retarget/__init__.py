"""Human hand to robot hand retargeting and wrist-to-arm IK; robot-agnostic, configured by files."""

from .config import PinchSpec, RetargetConfig, SolverSpec, VectorSpec
from .retargeter import RetargetResult, Retargeter

__all__ = ["PinchSpec", "RetargetConfig", "RetargetResult", "Retargeter", "SolverSpec", "VectorSpec"]
