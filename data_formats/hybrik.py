"""HybrIK video output (``res.pk``, a plain pickle written by ``scripts/demo_video.py``) onto the humanoid.

Layout (Jeff-sjtu/HybrIK ``scripts/demo_video.py``, 2022-2023 releases): a dict of per-frame arrays stacked over
frames: ``pred_thetas`` (N, 216) = 24 SMPL local rotation matrices (``(N, 96)`` = 24 w-first quaternions in the
releases that return quaternions; ``(N, 24, 3, 3)`` is read too), ``pred_betas`` (N, 10), ``transl`` (N, 3) body
translation in the crop camera's frame, ``transl_camsys`` (N, 3) in the full image's camera frame (used when
present), ``pred_xyz_17/24/29`` joints, ``pred_scores``, ``bbox``, ``img_path``. Camera axes (x right, y down,
z forward) are turned to y-up; the root trajectory is camera-relative (``metadata["root"] == "camera"``) and the
floor goes under the lowest foot point. No frame rate is stored (30 fps assumed, ``fps=``). Read with the
restricted unpickler (:mod:`data_formats.safe_pickle`): a pickle that would run code is refused.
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

EXTENSIONS = (".pk",)


def sniff(path: Path) -> bool:
    from .safe_pickle import head

    return b"pred_thetas" in head(path)


def load(path: str | Path, *, fps: float = 30.0, ground: str = "lowest", skeleton: Skeleton | None = None,
         body_model: str | Path | None = None) -> Motion:
    """Read HybrIK's ``res.pk`` onto the humanoid.

    ``body_model``: an SMPL body-model ``.npz`` (see :func:`data_formats.smpl_family.shaped_source`) for a rest
    skeleton that follows the file's betas (default: the neutral template).

    Raises:
        UnsafePickleError, FormatError: pickled code, corrupt pickle, missing fields, wrong shapes, non-rotations.
    """
    from .safe_pickle import load as safe_load

    path = check_input_file(path)
    fps = sf.check_fps(path, fps)
    d = safe_load(path)
    if not isinstance(d, Mapping):
        raise FormatError(path, f"expected a dict of per-frame arrays, got {type(d).__name__}")
    if "pred_thetas" not in d:
        raise FormatError(path, "missing field (expected (N, 216) rotation matrices)", field="pred_thetas")
    try:
        raw = np.asarray(d["pred_thetas"], dtype=float)
    except (TypeError, ValueError):
        raise FormatError(path, "not a numeric array (expected (N, 216) rotation matrices)",
                          field="pred_thetas") from None
    width = raw.shape[1:] if raw.ndim > 1 else ()
    if width in ((216,), (24, 3, 3)):
        th = sf.field(path, d, "pred_thetas", (None,) + width, "(N, 216) rotation matrices")
        n = len(th)
        poses = sf.matrices_to_poses(path, th.reshape(n, 24, 3, 3), "pred_thetas")
        form = "rotation matrices"
    elif width == (96,):
        th = sf.field(path, d, "pred_thetas", (None, 96), "(N, 96) quaternions")
        n = len(th)
        poses = sf.quaternions_wxyz_to_poses(path, th.reshape(n, 24, 4), "pred_thetas")
        form = "w-first quaternions"
    else:
        raise FormatError(path, f"wrong shape {raw.shape}, expected (N, 216) rotation matrices or (N, 96) "
                                "quaternions", field="pred_thetas")
    if n == 0:
        raise FormatError(path, "no frames", field="pred_thetas")
    key = "transl_camsys" if "transl_camsys" in d else "transl"
    trans = sf.field(path, d, key, (n, 3), f"({n}, 3) metres")
    betas = sf.field(path, d, "pred_betas", (n, None), f"({n}, 10) betas", optional=True)
    assumptions = [f"{fps:g} fps (the file stores none)", f"pred_thetas read as 24 SMPL {form}",
                   f"root translation from {key} (camera frame)",
                   "camera axes (x right, y down, z forward) turned 180 degrees about x to y-up; camera assumed level"]
    return sf.build(path, poses, trans, fps, fmt="hybrik", root="camera", world="camera", assumptions=assumptions,
                    betas=betas, ground=ground, skeleton=skeleton, body_model=body_model)


def synthesize(motion: Motion, *, quaternions: bool = False, camera_height: float = 1.2,
               camera_distance: float = 4.0) -> dict:
    """The ``res_db`` dict a perfect HybrIK would pickle for a humanoid ``motion`` (tests)."""
    from motionfix import rotations as rot

    from . import smpl
    from .wham import synthesize as wham_synthesize

    t = wham_synthesize(motion, camera_height=camera_height, camera_distance=camera_distance, verts=False)
    n = motion.n_frames
    local = smpl.pose_matrices(t["pose"])
    if quaternions:
        q = rot.from_matrix(local)  # x, y, z, w
        thetas = np.concatenate([q[..., 3:], q[..., :3]], axis=-1).reshape(n, 96)
    else:
        thetas = local.reshape(n, 216)
    return {"pred_thetas": thetas.astype(np.float32), "pred_betas": np.zeros((n, 10), np.float32),
            "transl": t["trans"].astype(np.float32), "transl_camsys": t["trans"].astype(np.float32),
            "pred_scores": np.ones((n, 29, 1), np.float32), "img_path": np.array([f"{k:06d}.jpg" for k in range(n)]),
            "height": np.full(n, 720), "width": np.full(n, 1280)}
