"""TRC marker files (OpenSim's format, as Pose2Sim and OpenCap write them) onto the humanoid by inverse kinematics.

File layout (tab-separated): ``PathFileType 4 (X/Y/Z) name``; a line of header keys (``DataRate CameraRate
NumFrames NumMarkers Units OrigDataRate OrigDataStartFrame OrigNumFrames``) and one of their values; ``Frame# Time``
and the marker names (each over its three columns); ``X1 Y1 Z1 X2 ...``; then one row per frame (frame number,
time in seconds, X Y Z per marker; an empty field is a missing marker). Units ``m``, ``cm`` or ``mm`` from the
header; world y up (OpenSim's convention), floor height not guaranteed.

Markers that name body joints (OpenPose-style names, case-insensitive: ``RHip``/``LHip``, ``RKnee``, ``RAnkle``,
``RShoulder``, ``RElbow``, ``RWrist``, ``Neck``, ``Head``, ``RHeel``, ``RBigToe`` ..., see :data:`TO_HUMANOID`) drive
the humanoid; augmented anatomical markers (OpenCap's ``*_study``) are ignored. The root is the hips' midpoint (as
the humanoid's), the neck the ``Neck`` marker (else the shoulders' midpoint). The whole motion is scaled by humanoid
/ subject leg length (so the stride fits the humanoid) and every bone rescaled to the humanoid's; the root
trajectory is kept (``metadata["root"] == "world"``) and the lowest foot point put on y = 0 (``ground="file"``
keeps the file's floor). Frames with a missing joint marker are interpolated with confidence 0.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from motionfix.errors import FormatError
from motionfix.fileio import check_input_file
from motionfix.motion import Motion, Observations
from motionfix.retarget import humanoid_leg_length, leg_length, positions_to_humanoid, rescale_to_humanoid
from motionfix.skeleton import Skeleton

__all__ = ["load", "read_markers", "TO_HUMANOID", "save_markers"]

EXTENSIONS = (".trc",)

#: Marker name (lower case) -> humanoid joint or foot point it gives.
TO_HUMANOID: dict[str, str] = {
    "neck": "neck", "head": "head",
    **{f"{s[0]}{j}": f"{side}_{j}" for s, side in (("r", "right"), ("l", "left"))
       for j in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist", "heel")},
    **{f"{s}bigtoe": f"{side}_toe" for s, side in (("r", "right"), ("l", "left"))},
}
_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_REQUIRED = ("left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_shoulder",
             "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist")


def read_markers(path: str | Path) -> tuple[dict[str, np.ndarray], float, str]:
    """``({marker: (T, 3) metres, NaN where missing}, frame rate Hz, units in the file)``."""
    path = check_input_file(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as e:
        raise FormatError(path, f"unreadable: {e}") from None
    if len(lines) < 6 or not lines[0].startswith("PathFileType"):
        raise FormatError(path, "not a TRC file (first line must start with PathFileType)", field="PathFileType")
    keys = lines[1].split("\t")
    vals = lines[2].split("\t")
    header = {k.strip(): v.strip() for k, v in zip(keys, vals)}
    for k in ("DataRate", "NumMarkers", "Units"):
        if k not in header:
            raise FormatError(path, "missing header field", field=k)
    try:
        rate = float(header["DataRate"])
    except ValueError:
        raise FormatError(path, f"frame rate {header['DataRate']!r} is not a number", field="DataRate") from None
    if not np.isfinite(rate) or rate <= 0 or rate > 10000:
        raise FormatError(path, f"frame rate {rate} Hz is zero, negative or absurd", field="DataRate")
    units = header["Units"]
    if units.lower() not in _UNITS:
        raise FormatError(path, f"unknown units {units!r} (expected m, cm or mm)", field="Units")
    try:
        n_markers = int(float(header["NumMarkers"]))
    except ValueError:
        raise FormatError(path, f"{header['NumMarkers']!r} is not a marker count", field="NumMarkers") from None
    names = [n.strip() for n in lines[3].split("\t")[2:] if n.strip()]
    if len(names) != n_markers:
        raise FormatError(path, f"{len(names)} marker names but NumMarkers is {n_markers}", field="NumMarkers")
    rows = []
    for i, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = line.split("\t")
        vals_ = cells[2:2 + 3 * n_markers]
        if len(cells) < 2:
            raise FormatError(path, "row without frame number and time", field=f"line {i}")
        vals_ += [""] * (3 * n_markers - len(vals_))
        try:
            rows.append([float(v) if v.strip() else np.nan for v in vals_])
        except ValueError:
            bad = next(v for v in vals_ if v.strip() and not _is_float(v))
            raise FormatError(path, f"{bad!r} is not a number", field=f"line {i}") from None
    if not rows:
        raise FormatError(path, "no frames", field="data")
    a = np.asarray(rows, float).reshape(len(rows), n_markers, 3) * _UNITS[units.lower()]
    a[~np.isfinite(a)] = np.nan
    return {n: a[:, k] for k, n in enumerate(names)}, rate, units


def _is_float(v: str) -> bool:
    try:
        float(v)
        return True
    except ValueError:
        return False


def load(path: str | Path, *, fps: float | None = None, ground: str = "lowest", skeleton: Skeleton | None = None
         ) -> Motion:
    """Read a TRC file onto the humanoid (see the module docstring).

    Args:
        fps: override the header's ``DataRate``.
        ground: ``"lowest"`` (default: lowest foot point on y = 0) or ``"file"``.

    Raises:
        FormatError: not a TRC file, bad header (rate, units, marker count), non-numeric values, no frames, joint
            markers missing from the file or from every frame.
    """
    path = check_input_file(path)
    markers, rate, units = read_markers(path)
    if fps is not None:
        rate = float(fps)
        if not np.isfinite(rate) or rate <= 0 or rate > 1000:
            raise ValueError(f"{path}: fps must be in (0, 1000], got {fps}")
    named: dict[str, np.ndarray] = {}
    used = []
    for m, v in markers.items():
        h = TO_HUMANOID.get(m.lower().replace("_", "").replace(" ", ""))
        if h is not None and h not in named:
            named[h] = v
            used.append(m)
    missing = [j for j in _REQUIRED if j not in named]
    if missing:
        raise FormatError(path, f"no marker for {missing}: expected OpenPose-style names (RHip, LKnee, RAnkle, "
                                f"RShoulder, LElbow, RWrist, ...); markers are {sorted(markers)[:12]}",
                          field="markers")
    n = len(next(iter(named.values())))
    need = list(_REQUIRED) + [k for k in ("neck",) if k in named]
    ok = np.all([np.all(np.isfinite(named[k]), axis=1) for k in need], axis=0)
    if not ok.any():
        raise FormatError(path, "no frame has every joint marker", field="markers")
    t = np.arange(n)
    good = np.flatnonzero(ok)
    filled = {}
    for k, v in named.items():
        fin = np.all(np.isfinite(v), axis=1)
        src = np.flatnonzero(fin) if fin.any() else None
        if src is None:
            continue
        filled[k] = np.stack([np.interp(t, src, v[src, d]) for d in range(3)], axis=1)
    named = filled
    named["root"] = 0.5 * (named["left_hip"] + named["right_hip"])
    if "neck" not in named:
        named["neck"] = 0.5 * (named["left_shoulder"] + named["right_shoulder"])
    sk = skeleton or Skeleton.humanoid()
    scale = humanoid_leg_length(sk) / leg_length({k: v[good] for k, v in named.items()})
    named = {k: v * scale for k, v in named.items()}
    fitted = rescale_to_humanoid(named, sk)
    if "head" in named:
        fitted["head"] = fitted["neck"] + (named["head"] - named["neck"])
    for k in ("left_heel", "right_heel", "left_toe", "right_toe"):
        if k in named:
            fitted[k] = named[k]
    conf = ok.astype(float)
    assumptions = [f"{rate:g} fps" + (" (given)" if fps is not None else " (DataRate)"),
                   f"units {units} (header)", "world y up (OpenSim convention)",
                   f"markers used: {', '.join(used)}",
                   f"positions scaled by {scale:.3f} (humanoid / subject leg length); bones rescaled to the humanoid's",
                   "root at the hips' midpoint"]
    warnings = []
    if (conf == 0).any():
        warnings.append(f"{int((conf == 0).sum())} frames with missing joint markers interpolated (confidence 0)")
    meta = {"source": str(path), "format": "trc", "root": "world", "assumptions": assumptions,
            "warnings": warnings}
    motion = positions_to_humanoid(fitted, rate, skeleton=sk, confidence=conf, metadata=meta)
    if ground == "lowest":
        low = motion.kinematics.foot_points[..., 1].min(axis=1)
        h = float(np.percentile(low[ok], 1.0))
        motion = motion.translated([0.0, -h, 0.0]).with_note(
            "assumptions", f"floor put under the lowest foot point (shift {-h:+.3f} m)")
    elif ground == "file":
        h = 0.0
    else:
        raise ValueError(f"ground must be 'lowest' or 'file', got {ground!r}")
    off = np.array([0.0, -h, 0.0])
    pts = {k: np.where(ok[:, None], v + off, np.nan) for k, v in fitted.items() if k != "head"}
    return motion.replace(observations=Observations(pts, {k: conf for k in pts}))


def save_markers(path: str | Path, markers: dict[str, np.ndarray], fps: float, units: str = "m") -> Path:
    """Write ``{name: (T, 3) metres}`` as a TRC file (for tests and fixtures)."""
    path = Path(path)
    names = list(markers)
    n = len(markers[names[0]])
    k = _UNITS[units]
    lines = [f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{fps:g}\t{fps:g}\t{n}\t{len(names)}\t{units}\t{fps:g}\t1\t{n}",
             "Frame#\tTime\t" + "\t".join(f"{m}\t\t" for m in names),
             "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(names))), ""]
    for f in range(n):
        vals = "\t".join("" if not np.isfinite(x) else f"{x / k:.6f}" for m in names for x in markers[m][f])
        lines.append(f"{f + 1}\t{f / fps:.6f}\t{vals}")
    path.write_text("\n".join(lines) + "\n")
    return path
