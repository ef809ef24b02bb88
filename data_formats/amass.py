"""SMPL / AMASS ``.npz`` writer: a humanoid motion as SMPL body-model parameters in AMASS's z-up world.

Arrays written: ``poses`` (T, 72) axis-angle, radians, in SMPL joint order (:data:`data_formats.smpl.JOINTS`),
``trans`` (T, 3) metres (z up, floor at z = 0), ``betas`` (10,) or the input's, ``gender`` (str),
``mocap_framerate`` () Hz.

* A motion read from SMPL parameters (:mod:`data_formats.smpl`, which keeps them in ``metadata["smpl"]``) keeps
  what the humanoid does not have from its input: every SMPL joint the humanoid drives turns by the change the
  motion made to the humanoid since it was read (nothing, for a motion that was not cleaned), every other joint
  (spine1/spine2, neck, collars, feet, wrists, hands) keeps its input rotation relative to its parent, and betas
  and gender are the input's. Without changes the input's joint positions come back exactly (to rounding).
* Any other motion gets a neutral body: zero betas, gender ``"neutral"``, identity rotations on the joints the
  humanoid does not have (:func:`data_formats.smpl.from_humanoid`).

A motion without a root trajectory (``metadata["root"] == "absent"``, as 3D keypoint lifters give) cannot be
written: SMPL's ``trans`` would claim one.
"""
from __future__ import annotations

import io
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from motionfix.errors import FormatError
from motionfix.fileio import atomic_write
from motionfix.motion import Motion
from motionfix.retarget import axis_conversion, retarget_rotations, source_global_rotations

from . import smpl

__all__ = ["save", "to_arrays", "load"]

EXTENSIONS = (".npz",)

#: Number of shape coefficients of a neutral body.
NEUTRAL_BETAS = 10
#: Fixed-point steps (at most) and tolerance (rotation matrix entries) fitting the driven SMPL segments so that the
#: file retargets to the motion written.
_FIT_STEPS, _FIT_TOLERANCE = 8, 1e-9


def load(path, **options) -> Motion:
    """Read an AMASS ``.npz`` (the same reader as :func:`data_formats.smpl.load`)."""
    return smpl.load(path, **options)


def _hip_midpoint(source, positions: np.ndarray) -> np.ndarray:
    return 0.5 * (positions[:, source.index("left_hip")] + positions[:, source.index("right_hip")])


def _kept(motion: Motion) -> Mapping[str, Any] | None:
    """The SMPL input parameters kept by the reader, if they still describe this motion's frames."""
    kept = motion.metadata.get("smpl")
    if not isinstance(kept, Mapping) or "poses" not in kept or "trans" not in kept:
        return None
    poses = np.asarray(kept["poses"])
    if poses.shape != (motion.n_frames, 72) or abs(float(kept.get("fps", motion.fps)) - motion.fps) > 1e-6:
        return None  # resampled or sliced since it was read: the input no longer lines up frame by frame
    return kept


def _from_input(motion: Motion, kept: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """``(poses (T, 72), trans (T, 3))`` in AMASS's z-up world: the input's parameters with the humanoid's changes
    applied to the joints it drives."""
    source = smpl.source_skeleton()
    mapping = smpl.joint_map()
    n = motion.n_frames
    w_in = axis_conversion(f"{kept.get('up', 'z')}-up")  # input world -> y-up
    scale = float(kept["scale"])
    poses_in = np.asarray(kept["poses"], float)
    trans_in = np.asarray(kept["trans"], float)
    local_in = smpl.pose_matrices(poses_in)
    glob_in = source.global_rotations(local_in)
    # the humanoid as the reader made it, and the SMPL rotations each humanoid pose stands for
    # (without the floor shift a reader may have applied: the output stands where the humanoid stands, on AMASS's
    # floor z = 0, so that reading it back gives this motion)
    as_read = smpl.to_humanoid(poses_in, trans_in, motion.fps, world=w_in, scale=scale, skeleton=motion.skeleton)
    now = source_global_rotations(motion, source, mapping, w_in)
    then = source_global_rotations(as_read, source, mapping, w_in)

    def compose(driven: Mapping[str, np.ndarray]) -> np.ndarray:
        """(T, 24, 3, 3) SMPL globals: the driven joints' given, the others' input locals on their parents."""
        glob = np.empty_like(glob_in)
        for i, name in enumerate(smpl.JOINTS):
            pa = smpl.PARENTS[i]
            if name in driven:
                glob[:, i] = driven[name]
            else:
                glob[:, i] = local_in[:, i] if pa < 0 else glob[:, pa] @ local_in[:, i]
        return glob

    def t(m: np.ndarray) -> np.ndarray:
        return np.swapaxes(m, -1, -2)

    # each driven SMPL segment turns by the humanoid's change of it (in the input world), applied to the input
    driven = {n: now[n] @ t(then[n]) @ glob_in[:, smpl.JOINTS.index(n)] for n in now}
    glob = compose(driven)
    # the humanoid retargeting is not linear in the segments (hinge projection, upper-limb twist compensation): a
    # few fixed-point steps make the file retarget to exactly this motion (no step at all for an unchanged one)
    for _ in range(_FIT_STEPS):
        got = source_global_rotations(retarget_rotations(source, mapping, glob, motion.root_position, motion.fps,
                                                         world=w_in, skeleton=motion.skeleton),
                                      source, mapping, w_in)
        worst = max(float(np.abs(got[n] - now[n]).max()) for n in now)
        if worst < _FIT_TOLERANCE:
            break
        driven = {n: now[n] @ t(got[n]) @ driven[n] for n in now}
        glob = compose(driven)
    rest0 = source.rest_positions[0]
    hips_in = _hip_midpoint(source, source.positions(glob_in, trans_in + rest0))
    hips = hips_in + (motion.root_position - as_read.root_position) @ w_in / scale
    # to AMASS's z-up world
    m = axis_conversion("z-up").T @ w_in
    glob = m @ glob
    hips = hips @ m.T
    return _locals_to_params(source, glob, hips, n)


def _locals_to_params(source, glob: np.ndarray, hips: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    from motionfix import rotations as rot

    local = np.empty_like(glob)
    for i, pa in enumerate(smpl.PARENTS):
        local[:, i] = glob[:, i] if pa < 0 else np.swapaxes(glob[:, pa], -1, -2) @ glob[:, i]
    poses = rot.to_rotvec(rot.from_matrix(local)).reshape(n, -1)
    hips0 = _hip_midpoint(source, source.positions(glob, np.zeros((n, 3)) + source.rest_positions[0]))
    return poses, hips - hips0


def to_arrays(motion: Motion, path: str | Path | None = None) -> dict[str, np.ndarray]:
    """The AMASS arrays of ``motion`` (see the module docstring)."""
    if motion.metadata.get("root") == "absent":
        raise FormatError(path, "the motion has no root trajectory (its source gave root-relative joints), so it "
                                "cannot be written as SMPL/AMASS parameters, whose 'trans' is a world trajectory; "
                                "write DeepMimic .txt or BVH instead", field="trans")
    missing = [n for n in ("root", "chest", "neck", "left_hip", "right_hip") if n not in motion.skeleton]
    if missing:
        raise FormatError(path, f"SMPL export writes the DeepMimic humanoid; skeleton {motion.skeleton.name!r} "
                                f"lacks {missing} (retarget it first)")
    kept = _kept(motion)
    if kept is not None:
        poses, trans = _from_input(motion, kept)
        betas = np.asarray(kept.get("betas", np.zeros(NEUTRAL_BETAS)), float)
        gender = str(kept.get("gender", "neutral"))
    else:
        poses, trans = smpl.from_humanoid(motion, world="z-up")
        betas, gender = np.zeros(NEUTRAL_BETAS), "neutral"
    return {"poses": poses, "trans": trans, "betas": betas, "gender": np.array(gender),
            "mocap_framerate": np.array(float(motion.fps))}


def save(motion: Motion, path: str | Path) -> Path:
    """Write an AMASS ``.npz`` atomically (refuses to overwrite the motion's source file)."""
    buf = io.BytesIO()
    np.savez(buf, **to_arrays(motion, path))
    return atomic_write(path, buf.getvalue(), inputs=[motion.metadata.get("source")])
