"""motionfix: kinematic-first cleaning of estimated human motion into physically consistent reference motion.

The core package imports numpy and scipy only; torch and pybullet are imported by the stages that need them.
See :mod:`motionfix.conventions` for axes, units and quaternion order.
"""
from __future__ import annotations

from .conventions import GRAVITY, UP_AXIS
from .errors import FormatError, MotionfixError, SolveError, UnsafePickleError
from .io import example_clips, example_path, load, save
from .kinematics import Kinematics, forward_kinematics
from .motion import Camera, Motion, Observations
from .skeleton import Skeleton

__version__ = "0.1.0"

__all__ = [
    "Motion", "Observations", "Camera", "Skeleton", "Kinematics", "forward_kinematics",
    "load", "save", "example_path", "example_clips",
    "MotionfixError", "FormatError", "SolveError", "UnsafePickleError",
    "GRAVITY", "UP_AXIS", "__version__",
]
