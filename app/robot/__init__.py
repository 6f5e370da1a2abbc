"""The simulated arm: MJCF model (MuJoCo), Pinocchio kinematics, differential IK."""
from .ik import DiffIK, IKConfig, IKInfo
from .kinematics import Kinematics
from .sim import DEFAULT_EE_SITE, DEFAULT_MJCF, UPRIGHT, Robot

__all__ = ["Robot", "Kinematics", "DiffIK", "IKConfig", "IKInfo", "DEFAULT_MJCF", "DEFAULT_EE_SITE", "UPRIGHT"]
