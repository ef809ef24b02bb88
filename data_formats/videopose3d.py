"""VideoPose3D files: the exported 3D joints (``.npy``) onto the humanoid by inverse kinematics, and its 2D inputs.

* 3D: ``--viz-export`` ``.npy`` of shape (N, 17, 3), metres, camera axes (x right, y down, z forward), root-relative,
  Human3.6M-17 order (:data:`H36M_JOINTS`). Frames that are all zeros or hold NaN (no detection) are gaps: filled by
  linear interpolation and given confidence 0. The joints become humanoid rotations by
  :func:`motionfix.retarget.positions_to_humanoid`, after the skeleton is rescaled to the humanoid's bone lengths;
  the root stays above the origin (the file has no translation) with the lowest foot point on y = 0
  (``metadata["root"] == "absent"``).
* 2D (:func:`load_2d`, returns :class:`~data_formats.openpose.Keypoints2D` in COCO order): ``data_2d_custom_*.npz``
  (``positions_2d = {video: {"custom": [(N, 17, 2)]}}`` and ``metadata``) and Detectron2 ``.npz`` from
  ``infer_video_d2.py`` (``boxes`` per frame (n, 5) with scores, ``keypoints`` per frame (n, 4, 17): x, y, logit,
  probability; each frame's entry Detectron1-style per-class lists ``[[], person]`` as that script writes them, or
  the person's array itself; ``metadata`` with ``w``, ``h``); the most confident box per frame is the person.
  Their pickled fields are read with :mod:`data_formats.safe_pickle`. ``motionfix.load`` of a 2D file explains
  how to attach it.
"""
from __future__ import annotations

import tokenize

from pathlib import Path
from typing import Any

import numpy as np

from motionfix import limits as _limits
from motionfix.errors import FormatError
from motionfix.fileio import check_input_file
from motionfix.motion import Motion, Observations
from motionfix.retarget import (axis_conversion, humanoid_leg_length, leg_length, positions_to_humanoid,
                                rescale_to_humanoid)
from motionfix.skeleton import Skeleton

from .npz import npz_members

from .openpose import BODY_25B, Keypoints2D

__all__ = ["load", "load_2d", "sniff", "export_from_motion", "H36M_JOINTS", "TO_HUMANOID", "COCO_JOINTS"]

EXTENSIONS = (".npy", ".npz")

#: Human3.6M-17 joint names in VideoPose3D's order.
H36M_JOINTS: tuple[str, ...] = (
    "pelvis", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle", "spine", "thorax",
    "neck_nose", "head", "left_shoulder", "left_elbow", "left_wrist", "right_shoulder", "right_elbow", "right_wrist")
#: H36M joint -> humanoid joint name for inverse kinematics (``chest``: a mid-spine point; ``head``: the head top).
TO_HUMANOID: dict[str, str] = {
    "pelvis": "root", "spine": "chest", "thorax": "neck", "head": "head",
    **{f"{s}_{j}": f"{s}_{j}" for s in ("left", "right")
       for j in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")},
}
#: COCO-17 keypoint names (the 2D inputs' order).
COCO_JOINTS: tuple[str, ...] = BODY_25B[:17]


def sniff(path: Path) -> bool:
    """``.npy`` files are VideoPose3D's; ``.npz`` files if they hold ``positions_2d`` or ``keypoints`` + ``boxes``."""
    p = Path(path)
    if p.suffix.lower() == ".npy":
        return True  # after TRAM (a pickled dict) and MotionBERT (X3D*.npy) in FORMATS
    keys = npz_members(p)
    return "positions_2d" in keys or {"keypoints", "boxes"} <= keys


def _npz_field(path: Path, name: str) -> Any:
    """One member of an ``.npz``, its size checked first; object arrays are unpickled with the restricted
    unpickler."""
    from .archive import NpzArchive

    with NpzArchive(path, objects=True) as z:
        if name not in z:
            raise FormatError(path, "missing field", field=name)
        return z.read(name)


def _fill_gaps(path: Path, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, K, D) with gap frames (all zero or any NaN) linearly interpolated; confidence (N,) 1 or 0."""
    gap = np.any(~np.isfinite(x), axis=(1, 2)) | np.all(x == 0, axis=(1, 2))
    if gap.all():
        raise FormatError(path, "no frame holds a detection")
    good = np.flatnonzero(~gap)
    out = x.copy()
    t = np.arange(len(x))
    for k in range(x.shape[1]):
        for d in range(x.shape[2]):
            out[:, k, d] = np.interp(t, good, x[good, k, d])
    return out, (~gap).astype(float)


def read_npy(path: Path) -> np.ndarray:
    """A numeric ``.npy`` array, memory-mapped: a header declaring more than the file holds fails here, before any
    allocation; a garbled header is a FormatError too."""
    try:
        return np.load(path, allow_pickle=False, mmap_mode="r")
    except ValueError as e:
        raise FormatError(path, f"unreadable .npy: truncated (its header declares more data than the file holds) "
                                f"or not a numeric array: {e}") from None
    except (OSError, EOFError, SyntaxError, tokenize.TokenError) as e:  # also a garbled header
        raise FormatError(path, f"unreadable .npy (truncated or corrupt): {type(e).__name__}: {e}") from None


def load(path: str | Path, *, fps: float = 30.0, skeleton: Skeleton | None = None) -> Motion:
    """Read a VideoPose3D 3D export (``.npy``) onto the humanoid by inverse kinematics.

    Args:
        fps: the video's frame rate (the file stores none), Hz.

    Raises:
        FormatError: wrong shape, unreadable file, no detections; for 2D ``.npz`` inputs, a message pointing to
            :func:`load_2d` and :func:`data_formats.openpose.attach_keypoints`.
    """
    path = check_input_file(path)
    if path.suffix.lower() == ".npz":
        raise FormatError(path, "VideoPose3D .npz files hold 2D keypoints, not a motion: read them with "
                                "data_formats.videopose3d.load_2d and attach them to a motion with "
                                "data_formats.openpose.attach_keypoints")
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0 or fps > 1000:
        raise ValueError(f"{path}: fps must be in (0, 1000], got {fps}")
    x = read_npy(path)
    if x.ndim != 3 or x.shape[1:] != (17, 3) or x.shape[0] < 1:
        raise FormatError(path, f"wrong shape {x.shape}, expected (N, 17, 3) Human3.6M joints")
    return from_h36m(path, x, fps, fmt="videopose3d", skeleton=skeleton,
                     assumptions=["no translation in the file: the root stays above the origin"])


def _axes(x: np.ndarray) -> str:
    """``"camera"`` (x right, y down, z forward: the lifters' convention, the pelvis-to-head line along -y) unless
    the clip's median pelvis-to-head line runs more along +z than along -y (``"z-up"``: video2bvh's ``3d_pose.npy``,
    a z-up world); x is (N, 17, 3)."""
    up = np.nanmedian(x[:, H36M_JOINTS.index("head")] - x[:, H36M_JOINTS.index("pelvis")], axis=0)
    return "z-up" if np.all(np.isfinite(up)) and up[2] > max(-up[1], 0.0) else "camera"


def from_h36m(path: Path, x: np.ndarray, fps: float, *, fmt: str, assumptions: list[str] | None = None,
              skeleton: Skeleton | None = None) -> Motion:
    """Humanoid motion from (N, 17, 3) Human3.6M-17 joints in camera axes (x right, y down, z forward; any unit):
    gaps filled, bones rescaled to the humanoid's, rotations by inverse kinematics, the root held above the origin
    with the lowest foot point on y = 0 (``metadata["root"] == "absent"``: 3D-keypoint lifters give no trustworthy
    root trajectory). Shared by the VideoPose3D, MotionBERT and MHFormer/PoseFormer readers."""
    _limits.check_count(path, None, x.shape[0], "max_frames", "frames")
    try:
        x = np.array(x, float)
    except (TypeError, ValueError) as e:
        raise FormatError(path, f"not a numeric array ({x.dtype}): {e}") from None
    with np.errstate(invalid="ignore"):
        absurd = np.isfinite(x) & (np.abs(x) > _limits.current().max_position_m)
    if absurd.any():
        _limits.check_magnitude(path, None, x[absurd], "max_position_m", "joint position (metres)")
    x, conf = _fill_gaps(path, x)
    sk = skeleton or Skeleton.humanoid()
    axes = _axes(x)
    w = axis_conversion(axes)
    world = (x - x[:, :1]) @ w.T  # root-relative: a lifter's root position is no trajectory
    named = {TO_HUMANOID[n]: world[:, i] for i, n in enumerate(H36M_JOINTS) if n in TO_HUMANOID}
    leg = leg_length(named)
    if not np.isfinite(leg) or not 1e-3 <= leg <= 1e4:
        raise FormatError(path, f"the legs (hip to knee to ankle) are {leg:g} m long: not a body (expected about "
                                "0.8 m)")
    scale = humanoid_leg_length(sk) / leg
    named = {k: v * scale for k, v in named.items()}
    fitted = rescale_to_humanoid(named, sk)
    fitted["head"] = fitted["neck"] + (named["head"] - named["neck"])
    assumptions = [f"{fps:g} fps (the file stores none)",
                   ("camera axes (x right, y down, z forward) turned 180 degrees about x to y-up; camera assumed level"
                    if axes == "camera" else
                    "z-up joints (the pelvis-to-head line runs along +z, as video2bvh writes them) turned to y-up"),
                   f"bone lengths rescaled to the humanoid's (overall scale {scale:.3f})",
                   *(assumptions or []),
                   "no foot keypoints in Human3.6M-17: ankles keep the shank's orientation"]
    warnings = []
    if (conf == 0).any():
        warnings.append(f"{int((conf == 0).sum())} frames without detections interpolated (confidence 0)")
    meta = {"source": str(path), "format": fmt, "root": "absent", "assumptions": assumptions, "warnings": warnings}
    motion = positions_to_humanoid(fitted, fps, skeleton=sk, confidence=conf, metadata=meta)
    low = motion.kinematics.foot_points[..., 1].min(axis=1)
    h = -float(np.percentile(low[conf > 0], 1.0))
    motion = motion.translated([0.0, h, 0.0]).with_note("assumptions", f"lowest foot point put on y = 0 "
                                                                         f"(shift {h:+.3f} m)")
    offset = np.array([0.0, h, 0.0])
    pts = {k: np.where(conf[:, None] > 0, v + offset, np.nan) for k, v in fitted.items() if k != "head"}
    obs = Observations(pts, {k: conf for k in pts})
    return motion.replace(observations=obs)


def load_2d(path: str | Path, *, video: str | None = None, fps: float = 30.0) -> Keypoints2D:
    """Read VideoPose3D's 2D inputs (``data_2d_custom_*.npz`` or a Detectron2 ``.npz``) as COCO-order keypoints.

    Args:
        video: which video of a ``data_2d_custom`` file (default: the only one; required if several).
        fps: frame rate, Hz.
    """
    path = check_input_file(path)
    keys = npz_members(path)
    if not keys:
        raise FormatError(path, "not a readable .npz archive")
    assumptions = [f"{fps:g} fps (the file stores none)"]
    if "positions_2d" in keys:
        pos = _npz_field(path, "positions_2d")
        if isinstance(pos, np.ndarray) and pos.dtype == object and pos.shape == ():
            pos = pos.item()
        if not isinstance(pos, dict) or not pos:
            raise FormatError(path, "expected {video: {'custom': [array (N, 17, 2)]}}", field="positions_2d")
        if video is None:
            if len(pos) > 1:
                raise FormatError(path, f"several videos {sorted(map(str, pos))}; pass video=", field="positions_2d")
            video = next(iter(pos))
        if video not in pos:
            raise FormatError(path, f"no video {video!r}; videos are {sorted(map(str, pos))}", field="positions_2d")
        entry = pos[video]
        custom = entry.get("custom") if isinstance(entry, dict) else None
        if not isinstance(custom, (list, tuple)) or not custom:
            raise FormatError(path, "expected {'custom': [array (N, 17, 2)]}", field=f"positions_2d.{video}")
        a = _frame_array(path, f"positions_2d.{video}", custom[0])
        if a is None or a.ndim != 3 or a.shape[1:] != (17, 2):
            raise FormatError(path, f"wrong shape {None if a is None else a.shape}, expected (N, 17, 2)",
                              field=f"positions_2d.{video}")
        _limits.check_count(path, f"positions_2d.{video}", a.shape[0], "max_frames", "frames")
        size = (0, 0)
        if "metadata" in keys:
            md = _npz_field(path, "metadata")
            md = md.item() if isinstance(md, np.ndarray) and md.shape == () else md
            vms = md.get("video_metadata") if isinstance(md, dict) else None
            vm = vms.get(video) if isinstance(vms, dict) else None
            size = _image_size(path, vm) if isinstance(vm, dict) else (0, 0)
        conf = np.where(np.all(np.isfinite(a), axis=2), 1.0, 0.0)
        a = np.where(conf[..., None] > 0, a, np.nan)
        assumptions.append("no detector confidences in data_2d_custom: confidence 1")
        return Keypoints2D(COCO_JOINTS, a, conf, fps, "COCO", (), size,
                           {"source": str(path), "format": "videopose3d_2d", "video": video,
                            "assumptions": assumptions, "warnings": []})
    if {"keypoints", "boxes"} <= keys:
        boxes = _npz_field(path, "boxes")
        kps = _npz_field(path, "keypoints")
        for name, v in (("boxes", boxes), ("keypoints", kps)):
            if not isinstance(v, (list, tuple, np.ndarray)) or np.ndim(v) == 0:
                raise FormatError(path, f"expected one entry per frame, got {type(v).__name__}", field=name)
        _limits.check_count(path, "keypoints", len(kps), "max_frames", "frames")
        if len(boxes) != len(kps) or len(kps) == 0:
            raise FormatError(path, f"{len(boxes)} box frames vs {len(kps)} keypoint frames", field="keypoints")
        n = len(kps)
        pts = np.full((n, 17, 2), np.nan)
        conf = np.zeros((n, 17))
        for t in range(n):
            b, k = _person_class(boxes[t]), _person_class(kps[t])
            if not (_has_items(b) and _has_items(k)):
                continue
            b, k = _frame_array(path, "boxes", b, t), _frame_array(path, "keypoints", k, t)
            try:
                b = b.reshape(len(b), -1)
            except ValueError:
                raise FormatError(path, f"boxes of shape {b.shape} are not one row per box", field="boxes",
                                  frame=t) from None
            if k.ndim != 3 or k.shape[1:] != (4, 17):
                raise FormatError(path, f"wrong keypoint shape {k.shape}, expected (n, 4, 17)", field="keypoints",
                                  frame=t)
            if b.ndim != 2 or b.shape[0] != k.shape[0]:
                raise FormatError(path, f"boxes of shape {b.shape} for {k.shape[0]} keypoint sets", field="boxes",
                                  frame=t)
            score = np.nan_to_num(b[:, 4], nan=-np.inf) if b.shape[1] > 4 else np.zeros(len(b))
            best = int(np.argmax(score))
            c = np.nan_to_num(np.clip(k[best, 3], 0.0, 1.0), nan=0.0)
            xy = k[best, :2].T
            c[~np.all(np.isfinite(xy), axis=1)] = 0.0
            pts[t] = np.where(c[:, None] > 0, xy, np.nan)
            conf[t] = c
        size = (0, 0)
        if "metadata" in keys:
            md = _npz_field(path, "metadata")
            md = md.item() if isinstance(md, np.ndarray) and md.shape == () else md
            if isinstance(md, dict):
                size = _image_size(path, md)
        missing = int((conf.sum(axis=1) == 0).sum())
        return Keypoints2D(COCO_JOINTS, pts, conf, fps, "COCO", (), size,
                           {"source": str(path), "format": "detectron2", "assumptions":
                            assumptions + ["the most confident box of each frame is the person"],
                            "warnings": [f"{missing} frames without detections"] if missing else []})
    raise FormatError(path, f"neither a data_2d_custom file (positions_2d) nor a Detectron2 file (keypoints, "
                            f"boxes); members are {sorted(keys)}")


def _frame_array(path: Path, field: str, value: Any, frame: int | None = None) -> np.ndarray | None:
    """A file's (nested) numbers as a float array, its size checked before it is built; None for None."""
    if value is None:
        return None
    if isinstance(value, (str, bytes, dict)) or (isinstance(value, np.ndarray) and value.dtype.kind not in "biufO"):
        raise FormatError(path, f"not numbers ({type(value).__name__})", field=field, frame=frame)
    _limits.nested_size(path, field, value)
    try:
        return np.asarray(value, float)
    except (TypeError, ValueError, OverflowError) as e:
        raise FormatError(path, f"not numbers ({e})", field=field, frame=frame) from None


def _image_size(path: Path, md: dict) -> tuple[int, int]:
    out = []
    for key in ("w", "h"):
        v = md.get(key, 0)
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not 0 <= v <= 1e6:
            raise FormatError(path, f"image {'width' if key == 'w' else 'height'} {v!r:.40} is not a pixel count",
                              field=f"metadata.{key}")
        out.append(int(v))
    return out[0], out[1]


def _has_items(x) -> bool:
    """Whether a frame entry is a non-empty list or array (without converting a nested list to an array)."""
    if isinstance(x, np.ndarray):
        return x.ndim > 0 and len(x) > 0
    return isinstance(x, (list, tuple)) and len(x) > 0


def _person_class(entry):
    """A Detectron2 frame entry as ``infer_video_d2.py`` writes it, Detectron1-style per-class lists
    ``[[], person_array]`` (class 1 is the person), or already the person's array."""
    if entry is None:
        return None
    def empty(x) -> bool:  # without building an array of a (possibly huge) nested list
        if x is None:
            return True
        if isinstance(x, np.ndarray):
            return x.size == 0
        return isinstance(x, (list, tuple)) and len(x) == 0

    if isinstance(entry, (list, tuple)) or (isinstance(entry, np.ndarray) and entry.dtype == object and entry.ndim):
        items = list(entry)
        if len(items) == 2 and empty(items[0]):
            return items[1]
        if not items:
            return None
    return entry


def export_from_motion(motion: Motion) -> np.ndarray:
    """(T, 17, 3) root-relative camera-axes Human3.6M joints of a humanoid motion, as VideoPose3D exports them (for
    tests and benchmarks). The head top is 20 cm above the neck joint in the neck link's frame; the neck/nose slot
    repeats it."""
    fk = motion.kinematics
    head = fk.transform_points("neck", np.array([[0.0, 0.2, 0.0]]))[:, 0]
    src = {"pelvis": fk.position("root"), "spine": fk.position("chest"), "thorax": fk.position("neck"),
           "neck_nose": head, "head": head}
    for s in ("left", "right"):
        for j in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist"):
            src[f"{s}_{j}"] = fk.position(f"{s}_{j}")
    x = np.stack([src[n] for n in H36M_JOINTS], axis=1)
    pelvis = x[:, H36M_JOINTS.index("pelvis")]
    return (x - pelvis[:, None]) @ axis_conversion("camera").T
