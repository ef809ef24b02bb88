"""MotionBERT ``X3D.npy`` (3D keypoints, Human3.6M-17, normalised camera coordinates) onto the humanoid by inverse
kinematics; see :mod:`data_formats.lifters`. ``metadata["root"] == "absent"``."""
from __future__ import annotations

from .lifters import load_motionbert as load, sniff_motionbert as sniff

__all__ = ["load", "sniff"]

EXTENSIONS = (".npy",)
