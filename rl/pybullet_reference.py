"""PyBullet's own DeepMimic code as a reference: import ``pybullet_envs.deep_mimic`` modules for comparisons.

``pybullet_envs/__init__.py`` imports the old ``gym`` package (not installed); this loads the ``pybullet_envs``
package without running its ``__init__`` so that the deep_mimic modules (motion loader, environment) import.
Used by the FK/IO oracle tests and the environment throughput benchmark.
"""
from __future__ import annotations

import importlib
import importlib.util
import sys
import types

__all__ = ["import_pybullet_deepmimic"]


def import_pybullet_deepmimic(module: str):
    """Import ``pybullet_envs.deep_mimic.<module>`` (e.g. ``"env.motion_capture_data"``)."""
    if "pybullet_envs" not in sys.modules:
        spec = importlib.util.find_spec("pybullet_envs")
        if spec is None or not spec.submodule_search_locations:
            raise ImportError("pybullet_envs is not installed (it ships with the pybullet wheel)")
        pkg = types.ModuleType("pybullet_envs")
        pkg.__path__ = list(spec.submodule_search_locations)
        sys.modules["pybullet_envs"] = pkg
    return importlib.import_module(f"pybullet_envs.deep_mimic.{module}")
