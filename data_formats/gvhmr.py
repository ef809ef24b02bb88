"""GVHMR output (``hmr4d_results.pt``, a ``torch.save`` zip archive) onto the humanoid, read without torch.

Layout (zju3dv/GVHMR ``tools/demo/demo.py`` of the SIGGRAPH Asia 2024 release): ``smpl_params_global`` and
``smpl_params_incam``, each ``{"body_pose" (T, 63): 21 SMPL-X body joints axis-angle, "global_orient" (T, 3),
"transl" (T, 3) metres, "betas" (T, 10)}``, and ``K_fullimg`` (T, 3, 3) pixels. The global frame is gravity-aligned
and y up; the in-camera one has camera axes (x right, y down, z forward). No frame rate is stored (30 fps assumed,
``fps=``).

The archive's pickle is read by :mod:`data_formats.torch_pickle` (tensors rebuilt as numpy arrays, anything else
refused: no code runs, torch is not imported). SMPL-X's first 22 joints are SMPL's body joints and drive the
humanoid the same way; SMPL's hand joints stay at rest. ``frame="world"`` (default, ``metadata["root"] ==
"world"``) or ``"camera"`` (``root == "camera"``). Betas are recorded in ``metadata["betas"]``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from motionfix.errors import FormatError
from motionfix.fileio import check_input_file
from motionfix.motion import Motion
from motionfix.skeleton import Skeleton

from . import smpl_family as sf

__all__ = ["load", "sniff", "synthesize"]

EXTENSIONS = (".pt",)
_GROUPS = {"world": "smpl_params_global", "camera": "smpl_params_incam"}


def sniff(path: Path) -> bool:
    from .torch_pickle import is_torch_zip

    return is_torch_zip(path)


def load(path: str | Path, *, frame: str = "world", fps: float = 30.0, ground: str = "lowest",
         skeleton: Skeleton | None = None, body_model: str | Path | None = None) -> Motion:
    """Read GVHMR's motion onto the humanoid.

    Args:
        frame: ``"world"`` (``smpl_params_global``, default) or ``"camera"`` (``smpl_params_incam``).
        fps: the video's frame rate (GVHMR stores none), Hz.
        ground: ``"lowest"`` (default: lowest foot point on y = 0) or ``"file"`` (GVHMR's own floor, y = 0).
        body_model: an SMPL body-model ``.npz`` (see :func:`data_formats.smpl_family.shaped_source`): the
            rest skeleton then follows the file's betas (default: the neutral template).

    Raises:
        UnsafePickleError, FormatError: pickled code, not a torch zip archive, missing groups or fields, wrong
            shapes, non-finite values.
    """
    from .torch_pickle import load as torch_load

    path = check_input_file(path)
    fps = sf.check_fps(path, fps)
    if frame not in _GROUPS:
        raise ValueError(f"{path}: frame must be 'world' or 'camera', got {frame!r}")
    d = torch_load(path)
    if not isinstance(d, Mapping):
        raise FormatError(path, f"expected a dict of SMPL parameter groups, got {type(d).__name__}")
    group = _GROUPS[frame]
    g = d.get(group)
    if not isinstance(g, Mapping):
        raise FormatError(path, "missing group (expected a dict of body_pose, global_orient, transl, betas)",
                          field=group)
    bp = sf.field(path, g, "body_pose", (None, 63), "(T, 63) SMPL-X body joints axis-angle",
                  name=f"{group}.body_pose")
    n = len(bp)
    if n == 0:
        raise FormatError(path, "no frames", field=f"{group}.body_pose")
    go = sf.field(path, g, "global_orient", (n, 3), f"({n}, 3) axis-angle", name=f"{group}.global_orient")
    transl = sf.field(path, g, "transl", (n, 3), f"({n}, 3) metres", name=f"{group}.transl")
    betas = sf.field(path, g, "betas", (n, None), f"({n}, 10) shape coefficients", name=f"{group}.betas",
                     optional=True)
    poses = np.concatenate([go, bp, np.zeros((n, 6))], axis=1)
    extra = {"frame": frame}
    k = sf.field(path, d, "K_fullimg", (None, 3, 3), "(T, 3, 3) intrinsics, pixels", optional=True)
    if k is not None and len(k):
        extra["focal_length_px"] = float(np.median(k[:, 0, 0]))
    assumptions = [f"{fps:g} fps (GVHMR stores no frame rate)",
                   "SMPL-X body joints (21 + pelvis) read as SMPL's; hands at rest"]
    if frame == "world":
        world, root = np.eye(3), "world"
        assumptions.append("world frame gravity-aligned, y up (GVHMR's global frame)")
    else:
        world, root = "camera", "camera"
        assumptions.append("camera axes (x right, y down, z forward) turned 180 degrees about x to y-up; camera "
                           "assumed level")
    return sf.build(path, poses, transl, fps, fmt="gvhmr", root=root, world=world, assumptions=assumptions,
                    betas=betas, ground=ground, skeleton=skeleton, body_model=body_model, extra=extra)


def synthesize(motion: Motion, *, camera_height: float = 1.2, camera_distance: float = 4.0,
               focal_length: float = 1000.0) -> dict:
    """The dict a perfect GVHMR would save for a humanoid ``motion`` (numpy arrays; ``torch.save`` it with tensors
    for a real archive): both groups from the inverse retarget map, zero betas."""
    from .wham import synthesize as wham_synthesize

    t = wham_synthesize(motion, camera_height=camera_height, camera_distance=camera_distance, verts=False)
    n = motion.n_frames

    def group(pose, trans):
        return {"body_pose": pose[:, 3:66], "global_orient": pose[:, :3], "transl": trans,
                "betas": np.zeros((n, 10))}

    k = np.array([[focal_length, 0, 640.0], [0, focal_length, 360.0], [0, 0, 1]])
    return {"smpl_params_global": group(t["pose_world"], t["trans_world"]),
            "smpl_params_incam": group(t["pose"], t["trans"]), "K_fullimg": np.repeat(k[None], n, axis=0)}
