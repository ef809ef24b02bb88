"""motionfix: kinematic-first cleaning of estimated human motion into physically consistent reference motion.

The core package imports numpy and scipy only; torch and pybullet are imported by the stages that need them.
See :mod:`motionfix.conventions` for axes, units and quaternion order.
"""
from __future__ import annotations

from ._version import __version__
from .conventions import GRAVITY, UP_AXIS
from .errors import FormatError, MotionfixError, SolveError, UnsafePickleError
from .io import example_clips, example_path, load, save
from .limits import Limits
from .kinematics import Kinematics, forward_kinematics
from .motion import Camera, Motion, Observations
from .skeleton import Skeleton

__all__ = [
    "Motion", "Observations", "Camera", "Skeleton", "Kinematics", "forward_kinematics",
    "load", "save", "example_path", "example_clips", "Limits",
    "MotionfixError", "FormatError", "SolveError", "UnsafePickleError",
    "GRAVITY", "UP_AXIS", "__version__",
]

#: Submodules imported on first attribute access (``motionfix.metrics``, ``motionfix.report``, ...), so that
#: ``import motionfix`` stays light.
_LAZY_SUBMODULES = ("metrics", "report", "contacts", "ground", "noise", "baselines", "centroidal", "derivatives",
                    "rotations", "resample", "retarget", "video", "progress", "options", "figures", "plausibility",
                    "root", "limb_ik", "contact_evidence", "physical_metrics")

#: Names kept for the application floor's modules, which moved to :mod:`motionfix.app`: ``motionfix.batch.clean_many``
#: and ``motionfix.bench.bench`` still work (imported on first access). This is the one place where the core refers to
#: the application floor (``tests/test_layers.py`` allows exactly these); ``import motionfix.batch`` spelled as a
#: submodule import needs the new name, ``motionfix.app.batch``.
_APP_ALIASES = {"batch": "motionfix.app.batch", "bench": "motionfix.app.bench"}


def __getattr__(name: str):
    import importlib

    if name in _LAZY_SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    if name in _APP_ALIASES:
        return importlib.import_module(_APP_ALIASES[name])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY_SUBMODULES) + list(_APP_ALIASES))
