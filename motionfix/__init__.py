"""motionfix: kinematic-first cleaning of estimated human motion into physically consistent reference motion.

The core package imports numpy and scipy only; torch and pybullet are imported by the stages that need them.
See :mod:`motionfix.conventions` for axes, units and quaternion order.
"""
from __future__ import annotations

from .conventions import GRAVITY, UP_AXIS
from .errors import FormatError, MotionfixError, SolveError, UnsafePickleError
from .io import example_clips, example_path, load, save
from .limits import Limits
from .kinematics import Kinematics, forward_kinematics
from .motion import Camera, Motion, Observations
from .skeleton import Skeleton

__version__ = "0.1.0"

__all__ = [
    "Motion", "Observations", "Camera", "Skeleton", "Kinematics", "forward_kinematics",
    "load", "save", "example_path", "example_clips", "Limits",
    "MotionfixError", "FormatError", "SolveError", "UnsafePickleError",
    "GRAVITY", "UP_AXIS", "__version__",
]

#: Submodules imported on first attribute access (``motionfix.metrics``, ``motionfix.report``, ...), so that
#: ``import motionfix`` stays light.
_LAZY_SUBMODULES = ("metrics", "report", "contacts", "ground", "batch", "bench", "noise", "baselines", "centroidal",
                    "derivatives", "rotations", "resample", "retarget", "video", "progress")


def __getattr__(name: str):
    if name in _LAZY_SUBMODULES:
        import importlib

        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY_SUBMODULES))
