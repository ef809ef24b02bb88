"""TRAM output (``hps/hps_track_<i>.npy`` + ``camera.npy``) onto the humanoid, world frame.

Layout (yufu-wang/TRAM ``scripts/estimate_humans.py`` and ``scripts/visualize_tram.py``, 2024 release):
``hps_track_<i>.npy`` is ``np.save`` of a dict ``{"pred_rotmat" (T, 24, 3, 3) SMPL local rotation matrices in the
camera frame, "pred_shape" (T, 10) betas, "pred_trans" (T, 1, 3) camera-frame translation (metres), "frame" (T,)
video frame numbers}`` (values torch tensors or numpy arrays); ``camera.npy`` is a dict with ``world_cam_R``
(F, 3, 3) and ``world_cam_T`` (F, 3) per video frame (camera to world: ``x_world = R x_cam + T``), ``img_focal``,
``img_center``. TRAM's world is gravity-aligned and metric (y up; checked from the pelvis, see
:func:`data_formats.smpl_family.upright_world`). No frame rate is stored (30 fps assumed, ``fps=``).

Both files are read with the restricted unpickler of :mod:`data_formats.torch_pickle` (tensors as numpy arrays, no
code runs, torch not imported). ``camera.npy`` is looked for next to the track file and one folder up (TRAM's
``results/<video>/camera.npy`` beside ``hps/``), or given as ``camera=``; without it the camera-frame motion is read
(``metadata["root"] == "camera"``, with a warning). With it ``root == "world"``.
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

__all__ = ["load", "sniff", "find_camera", "synthesize"]

EXTENSIONS = (".npy",)


def sniff(path: Path) -> bool:
    """A pickled ``.npy`` naming TRAM's ``pred_rotmat`` (searched past the tensors stored before it)."""
    try:
        with open(path, "rb") as f:
            if not f.read(6).startswith(b"\x93NUMPY"):
                return False
    except OSError:
        return False
    return sf.stream_contains(path, (b"pred_rotmat",))


def find_camera(path: Path) -> Path | None:
    for d in (path.parent, path.parent.parent):
        c = d / "camera.npy"
        if c.is_file():
            return c
    return None


def load(path: str | Path, *, camera: str | Path | None = None, fps: float = 30.0, ground: str = "lowest",
         skeleton: Skeleton | None = None, body_model: str | Path | None = None) -> Motion:
    """Read one TRAM track onto the humanoid (world frame when ``camera.npy`` is found or given).

    ``body_model``: an SMPL body-model ``.npz`` (see :func:`data_formats.smpl_family.shaped_source`) for a rest
    skeleton that follows the file's betas (default: the neutral template).

    Raises:
        UnsafePickleError, FormatError: pickled code, unreadable file, missing fields, wrong shapes, frames outside
            the camera's, non-finite values.
    """
    from .torch_pickle import load_npy

    path = check_input_file(path)
    fps = sf.check_fps(path, fps)
    d = load_npy(path)
    if not isinstance(d, Mapping):
        raise FormatError(path, f"expected a dict (pred_rotmat, pred_trans, ...), got {type(d).__name__}")
    rm = sf.field(path, d, "pred_rotmat", (None, 24, 3, 3), "(T, 24, 3, 3) SMPL rotation matrices")
    n = len(rm)
    if n == 0:
        raise FormatError(path, "track has no frames", field="pred_rotmat")
    tr = sf.field(path, d, "pred_trans", (n, None, 3) if np.ndim(d.get("pred_trans")) == 3 else (n, 3),
                  f"({n}, 1, 3) metres")
    tr = tr.reshape(n, 3)
    betas = sf.field(path, d, "pred_shape", (n, None), f"({n}, 10) betas", optional=True)
    ids = sf.frame_ids(path, d["frame"], n, "frame") if d.get("frame") is not None else np.arange(n)
    poses = sf.matrices_to_poses(path, rm, "pred_rotmat")
    shaped = sf.shaped_source(body_model, betas)
    assumptions = [f"{fps:g} fps (TRAM stores no frame rate)"]
    warnings: list[str] = []
    cam_path = Path(camera) if camera is not None else find_camera(path)
    extra = {}
    if cam_path is None:
        world, root = "camera", "camera"
        warnings.append("no camera.npy beside the track: read in the camera frame (pass camera=)")
        assumptions.append("camera axes (x right, y down, z forward) turned 180 degrees about x to y-up; camera "
                           "assumed level")
    else:
        cam_path = check_input_file(cam_path)
        c = load_npy(cam_path)
        if not isinstance(c, Mapping):
            raise FormatError(cam_path, f"expected a dict (world_cam_R, world_cam_T), got {type(c).__name__}")
        r = sf.field(cam_path, c, "world_cam_R", (None, 3, 3), "(F, 3, 3) camera-to-world rotations")
        t = sf.field(cam_path, c, "world_cam_T", (len(r), 3), f"({len(r)}, 3) camera-to-world translations")
        if ids.min() < 0 or ids.max() >= len(r):
            raise FormatError(cam_path, f"track frames {ids.min()}..{ids.max()} outside the camera's {len(r)} "
                                        "frames", field="world_cam_R")
        poses, tr = sf.to_frame(poses, tr, r[ids], t[ids], pelvis_rest=shaped[0].rest_positions[0])
        world = sf.upright_world(poses)
        root = "world"
        assumptions.append(f"camera-frame SMPL moved into TRAM's world by {cam_path.name} (world_cam_R, world_cam_T)")
        assumptions.append("world frame y up" if world[1, 1] > 0 else
                           "world frame read as y down (the pelvis points down in +y): turned 180 degrees about x")
        extra["camera_file"] = str(cam_path)
        if c.get("img_focal") is not None:
            try:
                extra["focal_length_px"] = float(np.asarray(c["img_focal"], float).ravel()[0])
            except (TypeError, ValueError, IndexError):
                pass
    return sf.build(path, poses, tr, fps, fmt="tram", root=root, world=world, assumptions=assumptions,
                    warnings=warnings, ids=ids, betas=betas, ground=ground, skeleton=skeleton, extra=extra,
                    body_model=body_model, source=shaped)


def synthesize(motion: Motion, *, camera_height: float = 1.2, camera_distance: float = 4.0
               ) -> tuple[dict, dict]:
    """``(hps_track, camera)`` dicts a perfect TRAM would save for a humanoid ``motion`` (numpy arrays): a
    level camera at ``(0, camera_height, camera_distance)`` in a y-up world looking along -z."""
    from motionfix.retarget import axis_conversion, humanoid_leg_length, source_leg_length

    from . import smpl
    from .wham import synthesize as wham_synthesize

    n = motion.n_frames
    t = wham_synthesize(motion, camera_height=camera_height, camera_distance=camera_distance, verts=False)
    scale = humanoid_leg_length(motion.skeleton) / source_leg_length(smpl.source_skeleton(), smpl.joint_map())
    local = smpl.pose_matrices(t["pose"])
    w = axis_conversion("camera")
    centre = np.array([0.0, camera_height, camera_distance]) / scale
    hps = {"pred_rotmat": local.astype(np.float32), "pred_shape": np.zeros((n, 10), np.float32),
           "pred_trans": t["trans"][:, None, :].astype(np.float32), "frame": np.arange(n)}
    cam = {"world_cam_R": np.repeat(w[None], n, axis=0), "world_cam_T": np.repeat(centre[None], n, axis=0),
           "img_focal": 1000.0, "img_center": np.array([640.0, 360.0])}
    return hps, cam
