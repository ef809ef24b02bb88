"""DeepMimic motion files (``.txt``): JSON ``{"Loop": "wrap"|"none", "Frames": [[44 floats], ...]}``.

Columns of a frame: ``[0]`` duration of the frame in seconds (time to the next frame; the last frame's is 0),
``[1:4]`` root position, ``[4:8]`` root quaternion, then the humanoid joints in :data:`COLUMN_JOINTS` order: a
quaternion for each spherical joint, an angle for each revolute joint. Quaternions are stored **(w, x, y, z)**;
this module converts them to motionfix's (x, y, z, w) and back and is the only place that does.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from motionfix import limits as _limits
from motionfix.errors import FormatError
from motionfix.fileio import atomic_write, check_input_file, read_json
from motionfix.motion import Motion
from motionfix.conventions import QUATERNION_NORM_TOLERANCE
from motionfix.skeleton import Skeleton

__all__ = ["load", "save", "COLUMN_JOINTS", "columns", "dumps"]

EXTENSIONS = (".txt",)

#: Joints in the order of the file's columns after the root.
COLUMN_JOINTS = ("chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder", "right_elbow",
                 "left_hip", "left_knee", "left_ankle", "left_shoulder", "left_elbow")


def columns(skeleton: Skeleton) -> dict[str, slice]:
    """Column slices of a DeepMimic frame: ``duration``, ``root_position``, ``root_rotation``, then each joint."""
    out = {"duration": slice(0, 1), "root_position": slice(1, 4), "root_rotation": slice(4, 8)}
    c = 8
    for name in COLUMN_JOINTS:
        n = 4 if skeleton.joint(name).kind == "spherical" else 1
        out[name] = slice(c, c + n)
        c += n
    return out


def _wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def _xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def sniff(path: Path) -> bool:
    """True if the file looks like a DeepMimic motion (JSON object with ``Frames``)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096).lstrip()
    except OSError:
        return False
    return head.startswith(b"{") and b"Frames" in head


def load(path: str | Path, skeleton: Skeleton | None = None) -> Motion:
    """Read a DeepMimic motion file onto the humanoid.

    Frame durations must be positive (the last may be 0). Irregular durations (more than 1% apart) are resampled to
    the median rate and reported in ``metadata["warnings"]``; so are normalised non-unit quaternions.

    Raises:
        FileNotFoundError: no such file.
        FormatError: empty file, invalid JSON, missing fields, wrong column count, NaN/inf, non-positive duration,
            zero-norm quaternion; the message names the file, frame and column.
    """
    path = check_input_file(path)
    skeleton = skeleton or Skeleton.humanoid()
    cols = columns(skeleton)
    width = max(s.stop for s in cols.values())
    doc = read_json(path)
    if not isinstance(doc, dict):
        raise FormatError(path, "expected a JSON object with 'Loop' and 'Frames'")
    if "Frames" not in doc:
        raise FormatError(path, "missing field", field="Frames")
    frames = doc["Frames"]
    if not isinstance(frames, list) or not frames:
        raise FormatError(path, "must be a non-empty list of frames", field="Frames")
    _limits.check_count(path, "Frames", len(frames), "max_frames", "frames")
    warnings: list[str] = []
    if "Loop" not in doc:
        warnings.append("no 'Loop' field: read as 'none'")
    loop = doc.get("Loop", "none")
    if not isinstance(loop, str) or loop not in ("wrap", "none", "clamp"):
        raise FormatError(path, f"unknown loop mode {loop!r} (expected 'wrap' or 'none')", field="Loop")
    for i, fr in enumerate(frames):
        if not isinstance(fr, list) or len(fr) != width:
            n = len(fr) if isinstance(fr, list) else type(fr).__name__
            raise FormatError(path, f"expected {width} columns, got {n}", field="Frames", frame=i)
        for c, v in enumerate(fr):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not _finite(v):
                shown = f"an integer of {len(str(abs(v)))} digits" if isinstance(v, int) else repr(v)
                raise FormatError(path, f"value {shown} is not a finite number", field="Frames", frame=i,
                                  column=c)
    a = np.array(frames, dtype=float)
    durations = a[:, 0]
    body = durations[:-1] if len(a) > 1 else durations
    bad = np.flatnonzero(body <= 0)
    if len(bad):
        raise FormatError(path, f"frame duration must be positive, got {body[bad[0]]}", field="Frames",
                          frame=int(bad[0]), column=0)
    if len(a) > 1 and durations[-1] < 0:
        raise FormatError(path, f"frame duration must not be negative, got {durations[-1]}", field="Frames",
                          frame=len(a) - 1, column=0)
    lim = _limits.current()
    for name, test, limit in (("longer", body > lim.max_frame_duration_s, "max_frame_duration_s"),
                              ("shorter", body < lim.min_frame_duration_s, "min_frame_duration_s")):
        if test.any():
            i = int(np.flatnonzero(test)[0])
            raise _limits.LimitError(path, f"frame duration {body[i]:g} s ({name} than a frame can be)",
                                     limit=limit, field="Frames", frame=i)
    _limits.check_magnitude(path, "Frames (root position)", a[:, cols["root_position"]], "max_position_m",
                            "root position (metres)")
    revolute = [cols[n].start for n in COLUMN_JOINTS if skeleton.joint(n).kind != "spherical"]
    if revolute:
        _limits.check_magnitude(path, "Frames (joint angles)", a[:, revolute], "max_angle_rad",
                                "joint angle (radians)")
    dt = float(np.median(body))
    irregular = len(a) > 1 and np.max(np.abs(body - dt)) > 0.01 * dt
    quats = {}
    for name in ("root_rotation",) + tuple(n for n in COLUMN_JOINTS if skeleton.joint(n).kind == "spherical"):
        sl = cols[name]
        q = a[:, sl]
        norms = np.linalg.norm(q, axis=1)
        z = np.flatnonzero(~(norms >= 1e-9) | ~np.isfinite(norms) | (norms > 1e6))
        if len(z):
            kind = "zero-norm" if norms[z[0]] < 1e-9 else f"absurd (norm {norms[z[0]]:g})"
            raise FormatError(path, f"{kind} quaternion for {name}", field="Frames", frame=int(z[0]),
                              column=sl.start)
        off = np.flatnonzero(np.abs(norms - 1) > QUATERNION_NORM_TOLERANCE)
        if len(off):
            warnings.append(f"normalised {len(off)} non-unit {name} quaternions (first at frame {off[0]}, "
                            f"norm {norms[off[0]]:.4f})")
        quats[name] = _wxyz_to_xyzw(q / norms[:, None])
    joints = {n: (quats[n] if n in quats else a[:, cols[n]][:, 0]) for n in COLUMN_JOINTS}
    meta = {"source": str(path), "format": "deepmimic", "root": "world", "assumptions": [], "warnings": warnings}
    if loop == "clamp":
        meta["warnings"].append("loop mode 'clamp' read as 'none'")
    motion = Motion(skeleton, 1.0 / dt, a[:, cols["root_position"]], quats["root_rotation"], joints,
                    loop="wrap" if loop == "wrap" else "none", metadata=meta)
    if irregular:
        from motionfix.resample import interpolate_frames

        times = np.concatenate([[0.0], np.cumsum(body)])
        n = int(round(times[-1] / dt)) + 1
        _limits.check_count(path, "Frames", n - len(a), "max_created_frames",
                            f"resampling the irregular durations ({body.min():g}-{body.max():g} s) to the median "
                            f"{dt:g} s adds {{n}} frames")
        _limits.check_count(path, "Frames", n, "max_frames", "{n} frames after resampling")
        if n > 2 * len(a):
            motion = motion.with_note("warnings", f"resampling the irregular durations to the median {dt:g} s "
                                                  f"makes {n} frames of {len(a)}")
        motion = interpolate_frames(motion, times, np.arange(n) * dt, 1.0 / dt)
        motion = motion.with_note("warnings", f"irregular frame durations ({body.min():.4f}-{body.max():.4f} s) "
                                              f"resampled to a uniform {dt:.6f} s")
    return motion


def _finite(v: int | float) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer beyond any float
        return False


def to_frames(motion: Motion) -> list[list[float]]:
    """The motion as DeepMimic frames (lists of 44 floats, quaternions w-first)."""
    sk = motion.skeleton
    missing = [n for n in COLUMN_JOINTS if n not in sk]
    if missing:
        raise ValueError(f"a DeepMimic file needs the humanoid's joints; the motion's skeleton {sk.name!r} lacks "
                         f"{missing} (retarget it first)")
    cols = columns(sk)
    width = max(s.stop for s in cols.values())
    a = np.empty((motion.n_frames, width))
    a[:, 0] = motion.dt
    a[-1, 0] = 0.0
    a[:, cols["root_position"]] = motion.root_position
    a[:, cols["root_rotation"]] = _xyzw_to_wxyz(motion.root_rotation)
    for n in COLUMN_JOINTS:
        v = motion.joint_rotations[n]
        a[:, cols[n]] = _xyzw_to_wxyz(v) if v.ndim == 2 else v[:, None]
    return a.tolist()


def dumps(motion: Motion) -> str:
    """The DeepMimic JSON text of a motion (full float precision, one frame per line)."""
    frames = to_frames(motion)
    lines = ",\n".join("[" + ", ".join(repr(float(v)) for v in fr) + "]" for fr in frames)
    return '{\n"Loop": "%s",\n"Frames":\n[\n%s\n]\n}\n' % (motion.loop, lines)


def save(motion: Motion, path: str | Path) -> Path:
    """Write a DeepMimic motion file atomically. Refuses to overwrite the motion's own source file."""
    return atomic_write(path, dumps(motion), inputs=[motion.metadata.get("source")])
