"""What the SMPL-based estimator readers (WHAM, GVHMR, TRAM, 4D-Humans/PHALP, HybrIK) share: field checks that
name the file and field, rotation-matrix and quaternion poses to SMPL axis-angle, moving SMPL parameters into
another frame, track choice, gap filling and the floor. The retargeting itself is :func:`data_formats.smpl.to_humanoid`
(the neutral SMPL rest skeleton; betas are recorded in the metadata, not used for joint positions).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from motionfix import rotations as rot
from motionfix.errors import FormatError
from motionfix.motion import Motion
from motionfix.retarget import humanoid_leg_length, source_leg_length
from motionfix.skeleton import Skeleton

from . import smpl

__all__ = ["field", "check_fps", "stream_contains", "matrices_to_poses", "quaternions_wxyz_to_poses", "to_frame",
           "choose_track", "build"]

#: joblib's ``compress="lzma"`` container (raw .lzma, not .xz) starts with these bytes.
LZMA_ALONE = b"]\x00\x00"
#: Root trajectory trust levels recorded as ``metadata["root"]``.
ROOT_TRUST = ("world", "camera", "absent")


def field(path, d: Mapping, key: str, shape: Sequence[int | None], desc: str, *, name: str | None = None,
          optional: bool = False) -> np.ndarray | None:
    """``d[key]`` as a finite float array of ``shape`` (``None``: any size), else a FormatError naming ``name``."""
    name = name or key
    if not isinstance(d, Mapping) or key not in d or d[key] is None:
        if optional:
            return None
        raise FormatError(path, f"missing field (expected {desc})", field=name)
    try:
        a = np.asarray(d[key], dtype=float)
    except (TypeError, ValueError):
        raise FormatError(path, f"not a numeric array (expected {desc})", field=name) from None
    if a.ndim != len(shape) or any(s is not None and s != a.shape[i] for i, s in enumerate(shape)):
        raise FormatError(path, f"wrong shape {a.shape}, expected {desc}", field=name)
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        raise FormatError(path, "non-finite value", field=name, frame=int(bad[0][0]) if a.ndim else None)
    return a


def check_fps(path, fps) -> float:
    try:
        f = float(fps)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: fps must be a number, got {fps!r}") from None
    if not np.isfinite(f) or f <= 0 or f > 1000:
        raise ValueError(f"{path}: fps must be in (0, 1000], got {f}")
    return f


def matrices_to_poses(path, m: np.ndarray, name: str) -> np.ndarray:
    """(T, J, 3, 3) local rotation matrices (J <= 24, SMPL order) -> (T, 72) axis-angle (missing joints identity).
    Matrices that are not rotations (determinant far from 1) are refused; small drift is projected away."""
    m = np.asarray(m, float)
    det = np.linalg.det(m)
    bad = np.argwhere(np.abs(det - 1.0) > 0.1)
    if len(bad):
        raise FormatError(path, f"not a rotation matrix (determinant {det[tuple(bad[0])]:.3g})", field=name,
                          frame=int(bad[0][0]))
    u, _, vt = np.linalg.svd(m)
    m = u @ vt
    aa = rot.to_rotvec(rot.from_matrix(m))
    return _pad(aa.reshape(len(m), -1))


def quaternions_wxyz_to_poses(path, q: np.ndarray, name: str) -> np.ndarray:
    """(T, J, 4) w-first quaternions -> (T, 72) axis-angle."""
    q = np.asarray(q, float)
    norm = np.linalg.norm(q, axis=-1)
    bad = np.argwhere(norm < 1e-6)
    if len(bad):
        raise FormatError(path, "zero quaternion", field=name, frame=int(bad[0][0]))
    q = q / norm[..., None]
    xyzw = np.concatenate([q[..., 1:], q[..., :1]], axis=-1)
    return _pad(rot.to_rotvec(xyzw).reshape(len(q), -1))


def _pad(poses: np.ndarray) -> np.ndarray:
    n, w = poses.shape
    if w > 72:
        return poses[:, :72]
    return np.concatenate([poses, np.zeros((n, 72 - w))], axis=1) if w < 72 else poses


def to_frame(poses: np.ndarray, trans: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
             pelvis_rest: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """SMPL parameters moved into another frame ``x' = R x + t`` (``rotation`` (3, 3) or (T, 3, 3),
    ``translation`` (3,) or (T, 3)): the global orientation turns, the pelvis (rest pelvis + trans) moves.
    ``pelvis_rest``: the body's rest pelvis (default the neutral template's)."""
    r = np.broadcast_to(np.asarray(rotation, float), (len(poses), 3, 3))
    t = np.broadcast_to(np.asarray(translation, float), (len(poses), 3))
    go = rot.to_matrix(rot.from_rotvec(poses[:, :3]))
    out = np.array(poses, float)
    out[:, :3] = rot.to_rotvec(rot.from_matrix(r @ go))
    j0 = smpl.REST_POSITIONS[0] if pelvis_rest is None else np.asarray(pelvis_rest, float)
    pelvis = np.einsum("tij,tj->ti", r, trans + j0) + t
    return out, pelvis - j0


def shaped_source(model_path: str | Path | None, betas: np.ndarray | None):
    """``(SourceSkeleton, note)``: the SMPL rest skeleton of the body ``betas`` (mean over frames) describes, from a
    body-model ``.npz`` (``v_template`` (V, 3), ``shapedirs`` (V, 3, B), dense ``J_regressor`` (J >= 22, V), as
    SMPL / SMPL-X model files converted to numpy hold them), or the neutral template without one.

    Only the first 22 joints (SMPL's body, shared with SMPL-X) are regressed; the hand joints keep the template's
    offsets from the wrists (they drive nothing on the humanoid).
    """
    from motionfix.retarget import SourceSkeleton

    if model_path is None:
        return smpl.source_skeleton(), "neutral SMPL rest skeleton: body shape (betas) recorded in the metadata, " \
                                       "not used for joint positions (pass body_model= to use them)"
    path = Path(model_path)
    from motionfix.fileio import check_input_file

    path = check_input_file(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("v_template", "shapedirs", "J_regressor") if k not in z.files]
            if missing:
                raise FormatError(path, f"missing body-model array(s) {missing} (members are {sorted(z.files)})",
                                  field=missing[0])
            vt = np.asarray(z["v_template"], float)
            sd = np.asarray(z["shapedirs"], float)
            jr = np.asarray(z["J_regressor"], float)
    except FormatError:
        raise
    except ValueError as e:
        raise FormatError(path, f"unreadable body model (object or sparse arrays are refused; store J_regressor "
                                f"dense): {e}") from None
    except (OSError, EOFError) as e:
        raise FormatError(path, f"not a readable .npz body model: {e}") from None
    if vt.ndim != 2 or vt.shape[1] != 3:
        raise FormatError(path, f"wrong shape {vt.shape}, expected (V, 3)", field="v_template")
    nv = vt.shape[0]
    if sd.ndim != 3 or sd.shape[:2] != (nv, 3):
        raise FormatError(path, f"wrong shape {sd.shape}, expected ({nv}, 3, B)", field="shapedirs")
    if jr.ndim != 2 or jr.shape[1] != nv or jr.shape[0] < 22:
        raise FormatError(path, f"wrong shape {jr.shape}, expected (J >= 22, {nv})", field="J_regressor")
    for name, a in (("v_template", vt), ("shapedirs", sd), ("J_regressor", jr)):
        if not np.all(np.isfinite(a)):
            raise FormatError(path, "non-finite value", field=name)
    b = np.zeros(sd.shape[2]) if betas is None else np.asarray(betas, float).reshape(-1, np.shape(betas)[-1]).mean(0)
    k = min(len(b), sd.shape[2])
    verts = vt + sd[..., :k] @ b[:k]
    joints = jr[:22] @ verts
    rest = np.array(smpl.REST_POSITIONS)
    rest[:22] = joints
    for hand, wrist in ((22, 20), (23, 21)):
        rest[hand] = joints[wrist] + (smpl.REST_POSITIONS[hand] - smpl.REST_POSITIONS[wrist])
    src = SourceSkeleton("smpl", smpl.JOINTS, smpl.PARENTS, rest)
    return src, f"rest skeleton of the body's betas from {path.name} (mean over frames, {k} coefficients)"


def choose_track(path, tracks: Mapping[Any, Any], track, length) -> Any:
    """The key of ``track`` in ``tracks`` (also given as a string), or the longest by ``length(value)``."""
    if not tracks:
        raise FormatError(path, "no tracks in the file (the estimator found nobody)")
    if track is None:
        return max(tracks, key=lambda k: length(tracks[k]))
    if track in tracks:
        return track
    alt = {str(k): k for k in tracks}
    if str(track) not in alt:
        raise FormatError(path, f"no track {track!r}; tracks are {sorted(map(str, tracks))}", field="track")
    return alt[str(track)]


def frame_ids(path, ids, n: int, name: str) -> np.ndarray:
    """(n,) strictly increasing integer frame numbers."""
    a = np.asarray(ids).ravel()
    if len(a) != n:
        raise FormatError(path, f"has {len(a)} frame ids for {n} frames", field=name)
    if not np.issubdtype(a.dtype, np.number) or np.any(~np.isfinite(a.astype(float))) or np.any(a != np.round(a)):
        raise FormatError(path, "frame ids must be integers", field=name)
    a = a.astype(int)
    if np.any(np.diff(a) <= 0):
        i = int(np.flatnonzero(np.diff(a) <= 0)[0]) + 1
        raise FormatError(path, "frame ids must be strictly increasing", field=name, frame=i)
    return a


def betas_summary(betas: np.ndarray | None) -> list[float] | None:
    """The mean shape coefficients over frames (metadata), or None."""
    if betas is None:
        return None
    b = np.asarray(betas, float).reshape(-1, np.asarray(betas).shape[-1])
    return [round(float(v), 6) for v in b.mean(axis=0)]


def build(path: Path, poses: np.ndarray, trans: np.ndarray, fps: float, *, fmt: str, root: str, world: str | np.ndarray,
          assumptions: list[str], warnings: list[str] | None = None, ids: np.ndarray | None = None,
          betas: np.ndarray | None = None, ground: str = "lowest", skeleton: Skeleton | None = None,
          extra: Mapping[str, Any] | None = None, body_model: str | Path | None = None,
          source=None) -> Motion:
    """Retarget SMPL ``poses`` (T, 72) / ``trans`` (T, 3) in ``world`` axes onto the humanoid and finish the motion:
    gaps in ``ids`` interpolated with confidence 0, the floor (``ground="lowest"``: lowest foot point on y = 0;
    ``"file"``: as the file has it), and the metadata (``format``, ``root`` trust, assumptions, betas).
    ``source``: :func:`shaped_source`'s ``(skeleton, note)`` if the caller needed it already."""
    if root not in ROOT_TRUST:
        raise ValueError(f"root must be one of {ROOT_TRUST}, got {root!r}")
    sk = skeleton or Skeleton.humanoid()
    warnings = list(warnings or [])
    source, note = shaped_source(body_model, betas) if source is None else source
    scale = humanoid_leg_length(sk) / source_leg_length(source, smpl.joint_map())
    assumptions = list(assumptions) + [
        f"positions scaled by {scale:.3f} (humanoid / " + ("neutral SMPL" if body_model is None else "the body's")
        + " leg length)", note]
    meta: dict[str, Any] = {"source": str(path), "format": fmt, "root": root, "assumptions": assumptions,
                            "warnings": warnings}
    b = betas_summary(betas)
    if b is not None:
        meta["betas"] = b
    meta.update(extra or {})
    motion = _retarget(source, poses, trans, fps, world, scale, sk, meta)
    if ids is not None:
        full = np.arange(ids[0], ids[-1] + 1)
        observed = np.isin(full, ids)
        if not observed.all():
            from motionfix.resample import interpolate_frames

            motion = interpolate_frames(motion, ids / fps, full / fps, fps, confidence=observed.astype(float))
            motion = motion.with_note("warnings", f"{int((~observed).sum())} frames missing from the track "
                                                  "interpolated (confidence 0)")
        conf = observed
    else:
        conf = np.ones(motion.n_frames, bool)
    if ground == "lowest":
        low = motion.kinematics.foot_points[..., 1].min(axis=1)
        h = float(np.percentile(low[conf], 1.0))
        motion = motion.translated([0.0, -h, 0.0]).with_note(
            "assumptions", f"floor put under the lowest foot point (shift {-h:+.3f} m)")
    elif ground != "file":
        raise ValueError(f"ground must be 'lowest' or 'file', got {ground!r}")
    return motion


def _retarget(source, poses, trans, fps, world, scale, skeleton, meta) -> Motion:
    """:func:`data_formats.smpl.to_humanoid` with a given (possibly shaped) SMPL rest skeleton."""
    from motionfix.retarget import axis_conversion, retarget_rotations

    mapping = smpl.joint_map()
    g = source.global_rotations(smpl.pose_matrices(poses))
    pos = source.positions(g, np.asarray(trans, float) + source.rest_positions[0])
    w = axis_conversion(world) if isinstance(world, str) else np.asarray(world, float)
    hips = 0.5 * (pos[:, source.index("left_hip")] + pos[:, source.index("right_hip")])
    return retarget_rotations(source, mapping, g, scale * (hips @ w.T), fps, world=w, skeleton=skeleton,
                              metadata=meta)


def upright_world(poses: np.ndarray) -> np.ndarray:
    """(3, 3) rotation to y-up for a world frame whose up axis is +y or -y, judged by the pelvis: a person mostly
    stands with the SMPL pelvis' +y (its spine) up. Identity or 180 degrees about x."""
    go = rot.to_matrix(rot.from_rotvec(poses[:, :3]))
    up = np.median(go[:, 1, 1])
    return np.eye(3) if up >= 0 else np.diag([1.0, -1.0, -1.0])


def stream_contains(path: Path, needles: tuple[bytes, ...], limit: int = 32 << 20,
                    stop: tuple[bytes, ...] = ()) -> bool:
    """True if the (decompressed: zlib, gzip, bz2, xz or raw lzma, as joblib writes them) stream of ``path``
    contains one of ``needles`` within its first ``limit`` bytes, searched chunk by chunk, and before any of ``stop``
    (another format's own field names, which end the search); nothing is unpickled."""
    import bz2
    import gzip
    import lzma
    import zlib

    try:
        with open(path, "rb") as fh:
            magic = fh.read(6)
            fh.seek(0)
            if magic[:1] == b"x" and len(magic) > 1 and (magic[0] * 256 + magic[1]) % 31 == 0:
                z = zlib.decompressobj()

                def chunks():  # at most 1 MB out per call: a zlib bomb inflates chunk by chunk, not at once
                    while True:
                        raw = z.unconsumed_tail or fh.read(1 << 16)
                        if not raw:
                            return
                        yield z.decompress(raw, 1 << 20)
            else:
                stream = (gzip.GzipFile(fileobj=fh) if magic.startswith(b"\x1f\x8b") else
                          bz2.BZ2File(fh) if magic.startswith(b"BZh") else
                          lzma.LZMAFile(fh) if magic.startswith(b"\xfd7zXZ") else
                          lzma.LZMAFile(fh, format=lzma.FORMAT_ALONE) if magic.startswith(LZMA_ALONE) else fh)

                def chunks():
                    while True:
                        b = stream.read(1 << 20)
                        if not b:
                            return
                        yield b
            tail, seen = b"", 0
            for b in chunks():
                buf = tail + b
                hit = min((buf.find(n) for n in needles if n in buf), default=-1)
                end = min((buf.find(n) for n in stop if n in buf), default=-1)
                if hit >= 0 and (end < 0 or hit < end):
                    return True
                if end >= 0:
                    return False
                seen += len(b)
                if seen >= limit:
                    return False
                tail = buf[-32:]
    except (OSError, EOFError, zlib.error, lzma.LZMAError):
        return False
    return False
