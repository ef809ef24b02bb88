"""3D-keypoint lifters' outputs onto the humanoid by inverse kinematics, as for VideoPose3D
(:func:`data_formats.videopose3d.from_h36m`).

* **MotionBERT** ``X3D.npy`` (Walter0807/MotionBERT ``infer_wild.py``): (T, 17, 3) float32, Human3.6M-17 order,
  normalised camera coordinates (image coordinates divided by half the shorter image side; x right, y down, depth
  in the same unit), the pelvis not at the origin (only the first frame's depth is zeroed). The ``--pixel`` variant
  is in pixels; both read the same (bones are rescaled to the humanoid's). Its layout is VideoPose3D's, so it is
  told apart by the file name (``X3D*.npy``, as MotionBERT names it); ``format="motionbert"`` overrides.
* **MHFormer / PoseFormer** ``output_keypoints_3d.npz`` (Vegetebird/MHFormer ``demo/vis.py``): member
  ``reconstruction`` (T, 17, 3), Human3.6M-17, root-relative, normalised camera coordinates.

Neither stores a frame rate (30 fps assumed, ``fps=``). The root trajectory is absent (``metadata["root"] ==
"absent"``): the root is held above the origin with the lowest foot point on y = 0.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from motionfix.errors import FormatError
from motionfix.fileio import check_input_file
from motionfix.motion import Motion
from motionfix.skeleton import Skeleton

from .npz import npz_members
from .archive import NpzArchive
from .videopose3d import from_h36m, read_npy

__all__ = ["load_motionbert", "load_mhformer", "sniff_motionbert", "sniff_mhformer"]


def sniff_motionbert(path: Path) -> bool:
    """``X3D*.npy`` (MotionBERT's output name)."""
    p = Path(path)
    return p.suffix.lower() == ".npy" and p.name.upper().startswith("X3D")


def sniff_mhformer(path: Path) -> bool:
    """An ``.npz`` with a ``reconstruction`` member."""
    return "reconstruction" in npz_members(path)


def _check(path: Path, x, what: str) -> np.ndarray:
    if not isinstance(x, np.ndarray) or x.dtype.kind not in "fiu":
        raise FormatError(path, "not a numeric array (expected (T, 17, 3) Human3.6M joints)", field=what)
    if x.ndim != 3 or x.shape[1:] != (17, 3) or x.shape[0] < 1:
        raise FormatError(path, f"wrong shape {x.shape}, expected (T, 17, 3) Human3.6M joints", field=what)
    return np.asarray(x, float)


def load_motionbert(path: str | Path, *, fps: float = 30.0, skeleton: Skeleton | None = None) -> Motion:
    """Read MotionBERT's ``X3D.npy`` onto the humanoid (see the module docstring).

    Raises:
        FormatError: not a numeric .npy, wrong shape, no frame with a detection.
    """
    from .smpl_family import check_fps

    path = check_input_file(path)
    fps = check_fps(path, fps)
    x = _check(path, read_npy(path), "X3D")
    return from_h36m(path, x, fps, fmt="motionbert", skeleton=skeleton,
                     assumptions=["normalised camera coordinates (no metric scale), root trajectory not used"])


def load_mhformer(path: str | Path, *, fps: float = 30.0, skeleton: Skeleton | None = None) -> Motion:
    """Read MHFormer / PoseFormer ``output_keypoints_3d.npz`` onto the humanoid (see the module docstring).

    Raises:
        FormatError: not an .npz, no ``reconstruction`` member, object arrays, wrong shape, no detections.
    """
    from .smpl_family import check_fps

    path = check_input_file(path)
    fps = check_fps(path, fps)
    with NpzArchive(path) as z:  # members read (and size-checked) only when used; object arrays refused
        if "reconstruction" not in z:
            raise FormatError(path, f"missing field (members are {sorted(z)})", field="reconstruction")
        x = z["reconstruction"]
    x = _check(path, x, "reconstruction")
    return from_h36m(path, x, fps, fmt="mhformer", skeleton=skeleton,
                     assumptions=["normalised camera coordinates (no metric scale), root-relative"])
