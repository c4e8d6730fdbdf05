"""Human hand to robot hand retargeting and wrist-to-arm IK; robot-agnostic, configured by files."""

from .arm_model import ArmModel
from .config import PinchSpec, RetargetConfig, SolverSpec, VectorSpec
from .retargeter import Retargeter, RetargetResult
from .wrist_ik import DifferentialIK, IKResult, WristCalibration, WristCalibrationConfig, WristIKConfig

__all__ = ["ArmModel", "DifferentialIK", "IKResult", "PinchSpec", "RetargetConfig", "RetargetResult", "Retargeter",
           "SolverSpec", "VectorSpec", "WristCalibration", "WristCalibrationConfig", "WristIKConfig"]
