"""MHFormer / PoseFormer ``output_keypoints_3d.npz`` (``reconstruction``: 3D keypoints, Human3.6M-17, normalised
camera coordinates) onto the humanoid by inverse kinematics; see :mod:`data_formats.lifters`.
``metadata["root"] == "absent"``."""
from __future__ import annotations

from .lifters import load_mhformer as load, sniff_mhformer as sniff

__all__ = ["load", "sniff"]

EXTENSIONS = (".npz",)
