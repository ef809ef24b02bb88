"""VIBE output (``vibe_output.pkl``, a joblib dump) onto the humanoid, with its 3D joints and 2D keypoints kept as
observations.

File schema: ``{track_id: {pred_cam (n, 3) s, tx, ty crop space; orig_cam (n, 4) sx, sy, tx, ty image space;
verts (n, 6890, 3); pose (n, 72) SMPL axis-angle in camera axes; betas (n, 10); joints3d (n, 49, 3) SPIN order
(25 OpenPose joints, then 24 regressed); joints2d (n, 21, 3) or None; joints2d_img_coord (n, 49, 2) pixels;
bboxes (n, 4) cx, cy, w, h pixels; frame_ids (n,)}}``. Loaded with :mod:`data_formats.safe_pickle`.

VIBE has no world translation. Its weak-perspective camera maps a body point ``X`` (camera axes: x right, y down,
z forward) to normalised image coordinates ``sx (X + tx), sy (Y + ty)``; a pinhole camera of focal length ``f``
pixels sees the same image when the body's translation is ``(tx, ty, 2 f / (sx W))`` (``W`` the image width). The
focal length is an assumption (``focal_length=``, default the image diagonal); the image size follows from
``pred_cam``, ``bboxes`` and ``orig_cam``. The camera is assumed level; camera axes become y-up by a 180 degree turn
about x, and the floor is put under the lowest foot point unless ``camera_height=`` is given. Every assumption is
written to ``metadata["assumptions"]``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from motionfix import limits as _limits
from motionfix.errors import FormatError
from motionfix.fileio import check_input_file
from motionfix.motion import Camera, Motion, Observations
from motionfix.retarget import axis_conversion, humanoid_leg_length, source_leg_length
from motionfix.skeleton import Skeleton

from . import smpl
from .smpl_family import choose_track
from .openpose import BODY_25, TO_HUMANOID as OPENPOSE_TO_HUMANOID

__all__ = ["load", "sniff", "read_tracks", "track_ids", "synthesize", "SPIN_JOINTS", "camera_translation",
           "image_size_from_cameras"]

EXTENSIONS = (".pkl",)

#: The 49 joints of VIBE/SPIN ``joints3d`` / ``joints2d_img_coord``: OpenPose BODY_25, then 24 regressed joints.
SPIN_JOINTS: tuple[str, ...] = tuple(f"op_{n}" for n in BODY_25) + (
    "right_ankle", "right_knee", "right_hip", "left_hip", "left_knee", "left_ankle", "right_wrist", "right_elbow",
    "right_shoulder", "left_shoulder", "left_elbow", "left_wrist", "neck_lsp", "head_top", "pelvis_mpii",
    "thorax_mpii", "spine_h36m", "jaw_h36m", "head_h36m", "nose", "left_eye", "right_eye", "left_ear", "right_ear")
#: SPIN joint -> humanoid joint / foot point observed (the OpenPose part, which includes heels and toes).
TO_HUMANOID: dict[str, str] = {f"op_{k}": v for k, v in OPENPOSE_TO_HUMANOID.items()}

_REQUIRED = {"pose": "(n, 72) SMPL axis-angle", "orig_cam": "(n, 4) sx, sy, tx, ty", "frame_ids": "(n,) frame ids"}


def sniff(path: Path) -> bool:
    """True if the pickle's first bytes (decompressed if joblib compressed it) name VIBE's camera fields."""
    from .safe_pickle import head

    start = head(path)
    return b"orig_cam" in start or b"pred_cam" in start


def read_tracks(path: str | Path) -> dict[Any, dict[str, Any]]:
    """The raw VIBE dict ``{track_id: {field: array}}`` (restricted unpickling), checked to be non-empty."""
    from .safe_pickle import load as safe_load

    d = safe_load(path)
    if not isinstance(d, Mapping):
        raise FormatError(path, f"expected a dict of tracks, got {type(d).__name__}")
    if not d:
        raise FormatError(path, "no tracks in the file (VIBE found nobody)")
    for k, v in d.items():
        if not isinstance(v, Mapping):
            raise FormatError(path, f"track {k!r} is a {type(v).__name__}, expected a dict of arrays",
                              field=f"track {k}")
    return dict(d)


def _field(path, track_id, tr: Mapping, key: str, shape: tuple, desc: str) -> np.ndarray:
    if key not in tr or tr[key] is None:
        raise FormatError(path, f"missing field (expected {desc})", field=f"{track_id}.{key}")
    a = smpl.numeric(path, f"{track_id}.{key}", tr[key], desc)
    if a.ndim != len(shape) or any(s is not None and s != a.shape[i] for i, s in enumerate(shape)):
        raise FormatError(path, f"wrong shape {a.shape}, expected {desc}", field=f"{track_id}.{key}")
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        raise FormatError(path, "non-finite value", field=f"{track_id}.{key}", frame=int(bad[0][0]))
    return a


def _length(v) -> int:
    """Frames a track's ``frame_ids`` holds, without building an array from it."""
    if isinstance(v, np.ndarray):
        return int(v.shape[0]) if v.ndim else 1
    return len(v) if isinstance(v, (list, tuple)) else 0


def image_size_from_cameras(pred_cam: np.ndarray, orig_cam: np.ndarray, bboxes: np.ndarray) -> tuple[float, float]:
    """(width, height) pixels that VIBE's crop-to-image camera conversion implies: ``sx = s h / W``, ``sy = s h / H``
    with ``s`` the crop scale and ``h`` the (square) box size."""
    w = np.median(pred_cam[:, 0] * bboxes[:, 2] / orig_cam[:, 0])
    h = np.median(pred_cam[:, 0] * bboxes[:, 2] / orig_cam[:, 1])
    return float(w), float(h)


def camera_translation(orig_cam: np.ndarray, focal_length: float, width: float) -> np.ndarray:
    """(n, 3) body translation in camera axes that a pinhole camera of ``focal_length`` pixels needs to reproduce
    VIBE's weak-perspective image: ``(tx, ty, 2 f / (sx W))``, metres."""
    return np.stack([orig_cam[:, 2], orig_cam[:, 3], 2.0 * focal_length / (orig_cam[:, 0] * width)], axis=1)


def track_ids(path: str | Path) -> list:
    """The file's track ids, the longest track first (what ``load(track=...)`` takes)."""
    tracks = read_tracks(path)
    return sorted(tracks, key=lambda k: -len(np.atleast_1d(tracks[k].get("frame_ids", ()))))


def _frame_ids(path: Path, tr: dict, track: Any) -> np.ndarray:
    """(n,) the track's frame ids, int64, strictly increasing, their span and gaps within the limits."""
    ids_field = f"{track}.frame_ids"
    frame_ids = smpl.numeric(path, ids_field, tr["frame_ids"], "(n,) integer frame ids").ravel()
    n = len(frame_ids)
    if n == 0:
        raise FormatError(path, "track has no frames", field=ids_field)
    _limits.check_count(path, ids_field, n, "max_frames", "frames")
    if not np.all(np.isfinite(frame_ids)) or np.any(frame_ids != np.round(frame_ids)):
        raise FormatError(path, "frame ids must be integers", field=ids_field)
    if np.any(np.abs(frame_ids) > 2.0 ** 52):
        raise FormatError(path, f"frame id {frame_ids[np.argmax(np.abs(frame_ids))]:.0f} is absurd", field=ids_field)
    frame_ids = frame_ids.astype(np.int64)
    if np.any(np.diff(frame_ids) <= 0):
        i = int(np.flatnonzero(np.diff(frame_ids) <= 0)[0]) + 1
        raise FormatError(path, "frame ids must be strictly increasing", field=ids_field, frame=i)
    span = int(frame_ids[-1] - frame_ids[0]) + 1
    ids = f"frame ids {frame_ids[0]}..{frame_ids[-1]}"
    _limits.check_count(path, ids_field, span, "max_frames", ids + " span {n} frames")
    _limits.check_count(path, ids_field, span - n, "max_created_frames", ids + " leave {n} missing frames to fill")
    return frame_ids


def _intrinsics(path: Path, track: Any, tr: dict, orig_cam: np.ndarray, image_size, focal_length,
                assumptions: list[str]) -> tuple[float, float, float]:
    """``(width, height, focal length)`` in pixels: given, or inferred (the image from ``pred_cam``, ``bboxes`` and
    ``orig_cam``, the focal length as the image diagonal), each stated in ``assumptions``."""
    n = len(orig_cam)
    if image_size is None:
        pred_cam = _field(path, track, tr, "pred_cam", (n, 3), f"({n}, 3) s, tx, ty (or pass image_size)")
        bboxes = _field(path, track, tr, "bboxes", (n, 4), f"({n}, 4) cx, cy, w, h (or pass image_size)")
        width, height = image_size_from_cameras(pred_cam, orig_cam, bboxes)
        if not (np.isfinite(width) and np.isfinite(height)) or width <= 0 or height <= 0:
            raise FormatError(path, "cannot infer the image size from pred_cam/bboxes/orig_cam; pass image_size",
                              field=f"{track}.orig_cam")
        assumptions.append(f"image size {width:.0f} x {height:.0f} px inferred from pred_cam, bboxes and orig_cam")
    else:
        width, height = (float(v) for v in image_size)
        if width <= 0 or height <= 0:
            raise ValueError(f"image_size must be positive, got {image_size}")
    if focal_length is None:
        focal_length = float(np.hypot(width, height))
        assumptions.append(f"focal length {focal_length:.0f} px assumed (the image diagonal; pass focal_length=)")
    else:
        focal_length = float(focal_length)
        if not np.isfinite(focal_length) or focal_length <= 0:
            raise ValueError(f"focal_length must be positive, got {focal_length}")
        assumptions.append(f"focal length {focal_length:g} px (given)")
    return width, height, focal_length


def _observations(path: Path, track: Any, tr: dict, root_world: np.ndarray, scale: float, w: np.ndarray, on_grid,
                  conf: np.ndarray, cam: Camera, assumptions: list[str]) -> Observations:
    """``joints3d`` (camera frame, relative to the root) moved to the world at ``root_world`` (n, 3) and
    ``joints2d_img_coord`` as the humanoid's observations through ``cam``, on the full frame grid (``on_grid``)."""
    n = len(root_world)
    points3d, conf3d, kp2d, conf2d = {}, {}, {}, {}
    if tr.get("joints3d") is not None:
        j3 = _field(path, track, tr, "joints3d", (n, 49, 3), f"({n}, 49, 3) metres")
        _limits.check_magnitude(path, f"{track}.joints3d", j3, "max_position_m", "joint position (metres)")
        world_pts = scale * (j3 @ w.T) + root_world[:, None, :]
        for src, name in TO_HUMANOID.items():
            points3d[name] = on_grid(world_pts[:, SPIN_JOINTS.index(src)])
            conf3d[name] = conf
    if tr.get("joints2d_img_coord") is not None:
        j2 = _field(path, track, tr, "joints2d_img_coord", (n, 49, 2), f"({n}, 49, 2) pixels")
        for src, name in TO_HUMANOID.items():
            kp2d[name] = on_grid(j2[:, SPIN_JOINTS.index(src)])
            conf2d[name] = conf
        assumptions.append("2D keypoints are VIBE's reprojected joints (joints2d_img_coord), confidence 1")
    return Observations(points3d, conf3d, kp2d, conf2d, cam)


def load(path: str | Path, *, track: Any = None, fps: float = 30.0, focal_length: float | None = None,
         image_size: tuple[float, float] | None = None, camera_height: float | None = None,
         skeleton: Skeleton | None = None) -> Motion:
    """Read one VIBE track onto the humanoid.

    Args:
        track: track id (default: the longest track).
        fps: the video's frame rate (VIBE stores none), Hz.
        focal_length: assumed focal length in pixels (default: the image diagonal).
        image_size: (width, height) in pixels (default: from ``pred_cam``, ``bboxes`` and ``orig_cam``).
        camera_height: height of the camera above the floor, metres (default: the floor goes under the lowest foot
            point).

    Returns:
        The motion on the humanoid over frames ``min(frame_ids) .. max(frame_ids)``; frames missing from the track
        are interpolated (slerp) with confidence 0. ``observations``: ``points3d`` from ``joints3d`` and
        ``keypoints2d`` from ``joints2d_img_coord`` keyed by humanoid names (heels and toes as foot points), with
        the assumed :class:`~motionfix.Camera`.

    Raises:
        UnsafePickleError, FormatError: unsafe, truncated or malformed file, missing fields, wrong shapes, empty or
            unknown track, bad frame ids.
    """
    path = check_input_file(path)
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0 or fps > 1000:
        raise ValueError(f"{path}: fps must be in (0, 1000], got {fps}")
    tracks = read_tracks(path)
    track = choose_track(path, tracks, track, lambda t: _length(t.get("frame_ids")))
    tr = tracks[track]
    for key in _REQUIRED:
        if key not in tr or tr[key] is None:
            raise FormatError(path, f"missing field (expected {_REQUIRED[key]})", field=f"{track}.{key}")
    frame_ids = _frame_ids(path, tr, track)
    n = len(frame_ids)
    pose = _field(path, track, tr, "pose", (n, 72), f"({n}, 72) SMPL axis-angle")
    _limits.check_magnitude(path, f"{track}.pose", pose, "max_angle_rad", "axis-angle component (radians)")
    orig_cam = _field(path, track, tr, "orig_cam", (n, 4), f"({n}, 4) sx, sy, tx, ty")
    if np.any(orig_cam[:, :2] <= 0):
        i = int(np.flatnonzero(np.any(orig_cam[:, :2] <= 0, axis=1))[0])
        raise FormatError(path, "weak-perspective scales sx, sy must be positive", field=f"{track}.orig_cam", frame=i)
    assumptions = [f"{fps:g} fps (VIBE stores no frame rate)",
                   "SMPL neutral body proportions (betas not used for the rotations)",
                   "camera axes (x right, y down, z forward) turned 180 degrees about x to y-up; camera assumed level"]
    warnings: list[str] = []
    width, height, focal_length = _intrinsics(path, track, tr, orig_cam, image_size, focal_length, assumptions)
    assumptions.append("root depth from the weak-perspective scale: depth = 2 f / (sx W)")
    trans = camera_translation(orig_cam, focal_length, width)
    _limits.check_magnitude(path, f"{track}.orig_cam", trans, "max_position_m",
                            "root translation (metres) implied by the weak-perspective camera")
    sk = skeleton or Skeleton.humanoid()
    scale = humanoid_leg_length(sk) / source_leg_length(smpl.source_skeleton(), smpl.joint_map())
    assumptions.append(f"positions scaled by {scale:.3f} about the camera (humanoid / neutral SMPL leg length); "
                       "the image is unchanged")
    meta = {"source": str(path), "format": "vibe", "root": "camera", "track": str(track), "assumptions": assumptions,
            "warnings": warnings, "focal_length_px": focal_length, "image_size_px": [width, height]}
    motion = smpl.to_humanoid(pose, trans, fps, world="camera", scale=scale, skeleton=sk, metadata=meta)
    fidelity = motion.metadata_dict()["fidelity"]
    w = axis_conversion("camera")

    # ---- gaps: the full frame range, missing frames interpolated with zero confidence
    full = np.arange(frame_ids[0], frame_ids[-1] + 1)
    observed = np.isin(full, frame_ids)
    if not observed.all():
        from motionfix.resample import interpolate_frames

        motion = interpolate_frames(motion, frame_ids / fps, full / fps, fps, confidence=observed.astype(float))
        warnings.append(f"{int((~observed).sum())} frames missing from track {track} interpolated "
                        f"(confidence 0)")
    rows = np.searchsorted(full, frame_ids)

    def on_grid(a: np.ndarray) -> np.ndarray:
        out = np.full((len(full),) + a.shape[1:], np.nan)
        out[rows] = a
        return out

    def regrid(v):
        if isinstance(v, dict):
            return {k: regrid(x) for k, x in v.items()}
        if isinstance(v, (list, np.ndarray)) and len(v) == n and len(full) != n:
            return on_grid(np.asarray(v, float))
        return v

    fidelity = regrid(fidelity)  # per-frame figures on the full frame range, NaN at gaps

    # ---- ground and camera
    if camera_height is None:
        low = motion.kinematics.foot_points[..., 1].min(axis=1)
        h = -float(np.percentile(low[observed], 1.0))
        assumptions.append(f"floor put under the lowest foot point: camera height {h:.3f} m")
    else:
        h = float(camera_height)
        assumptions.append(f"camera height {h:g} m (given)")
    motion = motion.translated([0.0, h, 0.0])
    centre = np.array([0.0, h, 0.0])
    cam = Camera(np.array([[focal_length, 0, width / 2], [0, focal_length, height / 2], [0, 0, 1.0]]),
                 rotation=w.T, translation=-w.T @ centre, width=int(round(width)), height=int(round(height)))

    # ---- observations
    obs = _observations(path, track, tr, scale * (trans @ w.T) + centre, scale, w, on_grid, observed.astype(float),
                        cam, assumptions)
    meta = motion.metadata_dict()
    meta.update(assumptions=assumptions, warnings=warnings, fidelity=fidelity)
    if len(tracks) > 1:
        meta["warnings"].append(f"{len(tracks)} tracks in the file; read track {track} (pass track= to choose)")
    return motion.replace(observations=obs, metadata=meta)


def synthesize(motion: Motion, camera_centre, *, focal_length: float = 1100.0, image_size=(1280.0, 720.0),
               box_size: float = 380.0) -> dict[str, np.ndarray]:
    """The track a perfect VIBE would output for a humanoid ``motion`` filmed by a level pinhole camera at
    ``camera_centre`` (3,) (world, metres) looking along -z: for tests and benchmarks of this reader.

    SMPL pose from the humanoid's rotations (the inverse retarget map, in camera axes), the weak-perspective
    ``orig_cam``/``pred_cam``/``bboxes`` that give the root depth back with ``focal_length``, ``joints3d`` from the
    humanoid's FK in the OpenPose slots :data:`TO_HUMANOID` names (others zero), ``joints2d_img_coord`` by pinhole
    projection. Returns one track's dict (wrap it as ``{track_id: track}`` and ``joblib.dump`` it).
    """
    n = motion.n_frames
    width, height = (float(v) for v in image_size)
    c = np.asarray(camera_centre, float)
    w = axis_conversion("camera")
    poses, trans = smpl.from_humanoid(motion.translated(-c), world="camera")
    scale = (humanoid_leg_length(motion.skeleton)
             / source_leg_length(smpl.source_skeleton(), smpl.joint_map()))
    sx = 2 * focal_length / (trans[:, 2] * width)
    sy = 2 * focal_length / (trans[:, 2] * height)
    box = np.full(n, float(box_size))
    fk = motion.kinematics
    foot = {p.name: i for i, p in enumerate(motion.skeleton.foot_points)}
    world = np.zeros((n, len(SPIN_JOINTS), 3))
    for src, name in TO_HUMANOID.items():
        world[:, SPIN_JOINTS.index(src)] = (fk.position(name) if name in motion.skeleton
                                            else fk.foot_points[:, foot[name]])
    cam_pts = (world - c) @ w.T
    return dict(
        pred_cam=np.stack([sx * width / box, np.zeros(n), np.zeros(n)], axis=1),
        orig_cam=np.stack([sx, sy, trans[:, 0], trans[:, 1]], axis=1),
        verts=np.zeros((n, 1, 3), np.float32), pose=poses, betas=np.zeros((n, 10)),
        joints3d=cam_pts / scale - trans[:, None, :], joints2d=None,
        joints2d_img_coord=cam_pts[..., :2] / cam_pts[..., 2:3] * focal_length + [width / 2, height / 2],
        bboxes=np.stack([np.full(n, width / 2), np.full(n, height / 2), box, box], axis=1),
        frame_ids=np.arange(n))
