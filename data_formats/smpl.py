"""SMPL body-model parameters: AMASS ``.npz`` and plain SMPL pickles, retargeted onto the humanoid by rotation.

* **AMASS** ``.npz``: ``poses`` (T, 72) SMPL, (T, 156) SMPL-H or (T, 165) SMPL-X axis-angle (the first 22 joints
  are the body; hand and face joints are ignored), ``trans`` (T, 3) metres, ``mocap_framerate`` (Hz), world **z up**, floor at z = 0.
* **Plain pickles** (e.g. AIST++-style ``{"smpl_poses" (T, 72), "smpl_trans" (T, 3)}``, or ``poses``/``trans``,
  or ``global_orient`` + ``body_pose``): world **y up** unless ``up="z"`` is given; the floor height is not stated,
  so by default the motion is shifted to put its lowest foot point at y = 0 (recorded in the metadata). Loaded with
  :mod:`data_formats.safe_pickle` (no code runs).

The SMPL kinematic tree and its neutral rest joint positions are data (:data:`JOINTS`, :data:`PARENTS`,
:data:`REST_POSITIONS`); the humanoid mapping is the name table :data:`TO_HUMANOID` (see :mod:`motionfix.retarget`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from motionfix import limits as _limits
from motionfix import rotations as rot
from motionfix.errors import FormatError
from motionfix.fileio import check_input_file
from motionfix.motion import Motion, Observations
from motionfix.retarget import (JointMap, SourceSkeleton, axis_conversion, humanoid_leg_length, retarget_rotations,
                                source_global_rotations, source_leg_length)
from motionfix.skeleton import Skeleton

from .npz import npz_members

__all__ = ["load", "sniff", "JOINTS", "PARENTS", "REST_POSITIONS", "TO_HUMANOID", "source_skeleton", "joint_map",
           "to_humanoid", "from_humanoid", "pose_matrices"]

EXTENSIONS = (".npz", ".pkl")

#: SMPL's 24 joints in parameter order.
JOINTS: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle", "right_ankle",
    "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand")
#: Parent index of each joint (-1 for the pelvis).
PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
#: (24, 3) joint positions of the neutral SMPL template in its T-pose (y up, facing +z, left at +x), metres.
#: The hand joints are approximate (they drive nothing on the humanoid).
REST_POSITIONS = np.array([
    [-0.001795, -0.223333, 0.028219], [0.067725, -0.314740, 0.021404], [-0.069466, -0.313855, 0.023899],
    [-0.004328, -0.114370, 0.001523], [0.102001, -0.689938, 0.016908], [-0.107756, -0.696424, 0.015049],
    [0.001159, 0.020810, 0.002615], [0.088406, -1.087899, -0.026785], [-0.091982, -1.094839, -0.027263],
    [0.002616, 0.073732, 0.028040], [0.114764, -1.143690, 0.092503], [-0.117354, -1.142983, 0.096085],
    [-0.000162, 0.287603, -0.014817], [0.081461, 0.195482, -0.006050], [-0.079143, 0.192565, -0.010575],
    [0.004990, 0.352572, 0.036532], [0.172438, 0.225951, -0.014918], [-0.175155, 0.225116, -0.019719],
    [0.432050, 0.213179, -0.042374], [-0.428897, 0.211787, -0.041119], [0.681284, 0.222165, -0.043545],
    [-0.684196, 0.219560, -0.046679], [0.77, 0.215, -0.055], [-0.77, 0.212, -0.058],
])
REST_POSITIONS.setflags(write=False)

#: Humanoid joint -> SMPL joint whose world rotation it takes (wrists: positions only, for the arm direction).
#: The spine chain drives the chest, neck and head the humanoid's neck; collars are absorbed in the shoulders.
TO_HUMANOID: dict[str, str] = {
    "root": "pelvis", "chest": "spine3", "neck": "head",
    **{f"{s}_{j}": f"{s}_{j}" for s in ("left", "right")
       for j in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")},
}


def source_skeleton() -> SourceSkeleton:
    """The neutral SMPL skeleton at rest."""
    return SourceSkeleton("smpl", JOINTS, PARENTS, REST_POSITIONS)


def joint_map() -> JointMap:
    return JointMap("smpl", TO_HUMANOID)


def pose_matrices(poses: np.ndarray) -> np.ndarray:
    """(T, 24, 3, 3) local rotation matrices of (T, 72) axis-angle SMPL poses."""
    aa = np.asarray(poses, float).reshape(len(poses), -1, 3)
    return rot.to_matrix(rot.from_rotvec(aa))


def _hip_midpoint(source: SourceSkeleton, positions: np.ndarray) -> np.ndarray:
    return 0.5 * (positions[:, source.index("left_hip")] + positions[:, source.index("right_hip")])


def to_humanoid(poses: np.ndarray, trans: np.ndarray | None, fps: float, *, world: str | np.ndarray = "y-up",
                scale: float | None = None, skeleton: Skeleton | None = None, confidence=None,
                observations: Observations | None = None, metadata: Mapping | None = None) -> Motion:
    """Retarget SMPL poses onto the humanoid.

    Args:
        poses: (T, 72) axis-angle, radians, SMPL joint order.
        trans: (T, 3) SMPL root translation in the source world, metres (``None``: zero).
        fps: frame rate, Hz.
        world: source world axes (``"y-up"``, ``"z-up"``, ``"camera"``) or a (3, 3) rotation to y-up.
        scale: factor on positions (default: humanoid leg length / SMPL neutral leg length, so that stride and
            height fit the humanoid's proportions).

    The humanoid root goes to the SMPL hips' midpoint (the humanoid's root lies between its hip joints).
    """
    skeleton = skeleton or Skeleton.humanoid()
    source = source_skeleton()
    mapping = joint_map()
    local = pose_matrices(poses)
    g = source.global_rotations(local)
    n = len(poses)
    trans = np.zeros((n, 3)) if trans is None else np.asarray(trans, float)
    pos = source.positions(g, trans + source.rest_positions[0])
    w = axis_conversion(world) if isinstance(world, str) else np.asarray(world, float)
    if scale is None:
        scale = humanoid_leg_length(skeleton) / source_leg_length(source, mapping)
    root = scale * (_hip_midpoint(source, pos) @ w.T)
    return retarget_rotations(source, mapping, g, root, fps, world=w, skeleton=skeleton, confidence=confidence,
                              observations=observations, metadata=metadata)


def from_humanoid(motion: Motion, *, world: str | np.ndarray = "y-up", scale: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`to_humanoid`: ``(poses (T, 72), trans (T, 3))`` SMPL parameters that retarget back to
    ``motion`` (unmapped SMPL joints get identity rotations)."""
    source = source_skeleton()
    mapping = joint_map()
    w = axis_conversion(world) if isinstance(world, str) else np.asarray(world, float)
    g = source_global_rotations(motion, source, mapping, w)
    n = motion.n_frames
    glob = np.empty((n, len(JOINTS), 3, 3))
    local = np.empty_like(glob)
    for i, name in enumerate(JOINTS):
        pa = PARENTS[i]
        parent = np.broadcast_to(np.eye(3), (n, 3, 3)) if pa < 0 else glob[:, pa]
        if name in g:
            glob[:, i] = g[name]
            local[:, i] = np.swapaxes(parent, -1, -2) @ g[name]
        else:
            glob[:, i] = parent
            local[:, i] = np.eye(3)
    poses = rot.to_rotvec(rot.from_matrix(local)).reshape(n, -1)
    if scale is None:
        scale = humanoid_leg_length(motion.skeleton) / source_leg_length(source, mapping)
    pos0 = source.positions(glob, np.zeros((n, 3)) + source.rest_positions[0])
    hips0 = _hip_midpoint(source, pos0)  # hip midpoint for zero translation
    trans = motion.root_position @ w / scale - hips0
    return poses, trans


# ---- files -------------------------------------------------------------------------------------------------------

def sniff(path: Path) -> bool:
    """True for an AMASS-style ``.npz`` (``poses``) or a pickle whose keys look like SMPL parameters."""
    p = Path(path)
    if p.suffix.lower() == ".npz":
        return "poses" in npz_members(p)
    from .safe_pickle import head

    start = head(p)
    if b"orig_cam" in start or b"pred_cam" in start:
        return False
    return any(k in start for k in (b"smpl_poses", b"poses", b"body_pose", b"global_orient"))


def _array(path, d: Mapping[str, Any], key: str, shape_desc: str, *, ndim: int, width: tuple[int, ...] | None = None
           ) -> np.ndarray:
    if key not in d:
        raise FormatError(path, f"missing field (expected {shape_desc})", field=key)
    a = numeric(path, key, d[key], shape_desc)
    if a.ndim != ndim or (width is not None and a.shape[-1] not in width) or a.shape[0] == 0:
        raise FormatError(path, f"wrong shape {a.shape}, expected {shape_desc}", field=key)
    _limits.check_count(path, key, a.shape[0], "max_frames", "frames")
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        raise FormatError(path, "non-finite value", field=key, frame=int(bad[0][0]))
    return a


def numeric(path, key: str, value: Any, desc: str) -> np.ndarray:
    """``value`` (from a file) as a float array, its size checked (:func:`motionfix.limits.nested_size`) before it
    is built; FormatError naming ``key`` if it is not numeric."""
    if (isinstance(value, (str, bytes, Mapping, complex)) or value is None
            or (isinstance(value, np.ndarray) and value.dtype.kind not in "biuf")):
        kind = f" ({value.dtype})" if isinstance(value, np.ndarray) else f" ({type(value).__name__})"
        raise FormatError(path, f"not a numeric array{kind} (expected {desc})", field=key)
    _limits.nested_size(path, key, value)
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise FormatError(path, f"not a numeric array (expected {desc})", field=key) from None


def scalar(path, key: str, value: Any, desc: str = "a number") -> float:
    """The one number a field holds (a scalar or a one-element array)."""
    a = numeric(path, key, value, desc)
    if a.size != 1:
        raise FormatError(path, f"expected {desc}, got an array of shape {a.shape}", field=key)
    return float(a.ravel()[0])


def _check_fps(path, fps, field: str) -> float:
    try:
        f = float(fps)
    except (TypeError, ValueError):
        raise FormatError(path, f"frame rate {fps!r} is not a number", field=field) from None
    if not np.isfinite(f) or f <= 0 or f > 1000:
        raise FormatError(path, f"frame rate {f} Hz is zero, negative or absurd (expected 1-1000)", field=field)
    return f


def _ground_shift(motion: Motion, percentile: float = 1.0) -> tuple[Motion, float]:
    low = motion.kinematics.foot_points[..., 1]
    h = float(np.percentile(low.min(axis=1), percentile))
    return motion.translated([0.0, -h, 0.0]), h


def load(path: str | Path, *, fps: float | None = None, up: str | None = None, ground: str | None = None,
         scale: float | None = None, skeleton: Skeleton | None = None) -> Motion:
    """Read an AMASS ``.npz`` or SMPL pickle onto the humanoid.

    Args:
        fps: frame rate if the file has none (AMASS stores ``mocap_framerate``; plain pickles default to 30 Hz,
            recorded as an assumption). Also overrides the file's.
        up: ``"y"`` or ``"z"``: the file's up axis (default: z for AMASS ``.npz``, y for pickles).
        ground: ``"file"`` keeps the file's floor (default for AMASS), ``"lowest"`` shifts the lowest foot point
            to y = 0 (default for pickles).
        scale: position scale (default: humanoid / SMPL leg length).

    Raises:
        FormatError: missing keys, wrong shapes, non-finite values, bad frame rate, unsafe or corrupt pickle.
    """
    path = check_input_file(path)
    amass = path.suffix.lower() == ".npz"
    if amass:
        from .archive import NpzArchive

        with NpzArchive(path) as z:  # members are read (and size-checked) only when used
            return _load(path, z, amass, fps, up, ground, scale, skeleton)
    from .safe_pickle import load as safe_load

    d = safe_load(path)
    if not isinstance(d, Mapping):
        raise FormatError(path, f"expected a dict of SMPL parameters, got {type(d).__name__}")
    return _load(path, d, amass, fps, up, ground, scale, skeleton)


def _load(path: Path, d: Mapping, amass: bool, fps, up, ground, scale, skeleton) -> Motion:
    assumptions: list[str] = []
    pose_key = next((k for k in ("poses", "smpl_poses", "pose") if k in d), None)
    if pose_key is None and "body_pose" in d and "global_orient" in d:
        go = _array(path, d, "global_orient", "(T, 3)", ndim=2, width=(3,))
        bp = _array(path, d, "body_pose", "(T, 69) or (T, 63)", ndim=2, width=(69, 63))
        poses = np.concatenate([go, bp], axis=1)
        pose_key = "global_orient+body_pose"
    elif pose_key is None:
        raise FormatError(path, "missing field: expected 'poses' (AMASS), 'smpl_poses' or 'global_orient' + "
                                "'body_pose'", field="poses")
    else:
        poses = _array(path, d, pose_key, "(T, 72) SMPL, (T, 156) SMPL-H or (T, 165) SMPL-X axis-angle", ndim=2,
                       width=(72, 156, 165, 66, 69))
    n = poses.shape[0]
    _limits.check_magnitude(path, pose_key, poses, "max_angle_rad", "axis-angle component (radians)")
    if poses.shape[1] in (156, 165):  # SMPL-H / SMPL-X: the first 22 joints are SMPL's body joints
        model = "SMPL-H" if poses.shape[1] == 156 else "SMPL-X"
        poses = poses[:, :66]
        assumptions.append(f"{model} pose: body joints used, hand (and face) joints ignored")
    if poses.shape[1] < 72:
        poses = np.concatenate([poses, np.zeros((n, 72 - poses.shape[1]))], axis=1)
    trans_key = next((k for k in ("trans", "smpl_trans", "transl") if k in d), None)
    if trans_key is None:
        trans = np.zeros((n, 3))
        assumptions.append("no root translation in the file: the root stays in place")
    else:
        trans = _array(path, d, trans_key, f"({n}, 3) metres", ndim=2, width=(3,))
        if trans.shape[0] != n:
            raise FormatError(path, f"has {trans.shape[0]} frames but {pose_key} has {n}", field=trans_key)
    if "smpl_scaling" in d:
        s = scalar(path, "smpl_scaling", d["smpl_scaling"], "one positive number")
        if not np.isfinite(s) or s <= 0 or not 1e-6 <= s <= 1e6:
            raise FormatError(path, f"scaling {s} must be positive (1e-6 to 1e6)", field="smpl_scaling")
        trans = trans / s
        assumptions.append(f"translation divided by smpl_scaling {s:g} (AIST++ convention)")
    fps_key = next((k for k in ("mocap_framerate", "mocap_frame_rate", "fps", "framerate") if k in d), None)
    if fps is not None:
        rate = _check_fps(path, fps, "fps option")
    elif fps_key is not None:
        rate = _check_fps(path, scalar(path, fps_key, d[fps_key], "one frame rate (Hz)"), fps_key)
    else:
        rate = 30.0
        assumptions.append("no frame rate in the file: assumed 30 fps (pass fps= to change)")
    _limits.check_magnitude(path, trans_key, trans, "max_position_m", "translation (metres)")
    up = up or ("z" if amass else "y")
    if up not in ("y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    assumptions.append(f"file world is {up}-up" + ("" if amass or up != "y" else " (not stated in the file)"))
    meta = {"source": str(path), "format": "amass" if amass else "smpl", "root": "world",
            "assumptions": assumptions, "warnings": []}
    motion = to_humanoid(poses, trans, rate, world=f"{up}-up", scale=scale, skeleton=skeleton, metadata=meta)
    if scale is None:
        sk = motion.skeleton
        k = humanoid_leg_length(sk) / source_leg_length(source_skeleton(), joint_map())
        motion = motion.with_note("assumptions", f"positions scaled by {k:.3f} (humanoid / neutral SMPL leg length); "
                                                 "body shape (betas) not used")
    ground = ground or ("file" if amass else "lowest")
    h = 0.0
    if ground == "lowest":
        motion, h = _ground_shift(motion)
        motion = motion.with_note("assumptions", f"floor not stated: shifted by {-h:+.3f} m to put the lowest foot "
                                                 "point at y = 0")
    elif ground != "file":
        raise ValueError(f"ground must be 'file' or 'lowest', got {ground!r}")
    return keep_source_parameters(motion, d, poses, trans, up=up, scale=scale, ground_shift=h)


def keep_source_parameters(motion: Motion, d: Mapping[str, Any], poses: np.ndarray, trans: np.ndarray, *, up: str,
                           scale: float | None, ground_shift: float) -> Motion:
    """``motion`` with the SMPL parameters it was retargeted from in ``metadata["smpl"]``, so that the AMASS writer
    (:mod:`data_formats.amass`) gives back what the humanoid does not have (spine split, collars, feet, hands,
    betas, gender) and changes only what was changed on the humanoid.

    Keys: ``poses`` (T, 72) axis-angle, ``trans`` (T, 3) metres in the file's world, ``up`` (``"y"``/``"z"``),
    ``scale`` (the position factor used), ``ground_shift`` (metres the reader moved the humanoid down to its floor),
    ``fps``, ``betas`` (the file's, or absent), ``gender`` (str, or absent)."""
    if scale is None:
        scale = humanoid_leg_length(motion.skeleton) / source_leg_length(source_skeleton(), joint_map())
    kept: dict[str, Any] = {"poses": np.asarray(poses, float)[:, :72], "trans": np.asarray(trans, float),
                            "up": up, "scale": float(scale), "ground_shift": float(ground_shift),
                            "fps": float(motion.fps)}
    if "betas" in d:
        try:
            betas = np.asarray(d["betas"], float)
        except (TypeError, ValueError):
            betas = None
        if betas is not None and betas.size and np.all(np.isfinite(betas)):
            kept["betas"] = betas
    if "gender" in d:
        g = np.asarray(d["gender"]).ravel()
        if g.size == 1:
            v = g[0]
            kept["gender"] = v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v)
    meta = motion.metadata_dict()
    meta["smpl"] = kept
    return motion.replace(metadata=meta)
