"""Camera calibration files -> :class:`motionfix.motion.Camera` (pinhole intrinsics, world-to-camera extrinsics).

Formats, told apart by extension and content:

* **TOML** (Pose2Sim / Anipose / aniposelib ``Calib.toml``): one table per camera, ``name``, ``size = [w, h]``,
  ``matrix`` (3, 3), ``distortions``, ``rotation`` (Rodrigues vector, 3) or a (3, 3) matrix, ``translation`` (3,)
  in metres; OpenCV's world-to-camera convention ``x_cam = R x_world + t``; a ``[metadata]`` table is skipped.
* **JSON** (OpenCV style): one camera ``{"K"|"intrinsics"|"camera_matrix"|"matrix": 3x3, "R"|"rotation"|"rvec":
  3x3 or 3, "t"|"T"|"translation"|"tvec": 3, "width"/"height" or "size"/"image_size": [w, h], "dist"...}`` or a
  dict / list of such cameras (named by key or ``name``). Units of ``t``: metres, or ``units: "mm"``.
* **Qualisys** ``.qca.txt`` (XML): per ``<camera serial=...>`` a ``<transform>`` (the camera's pose in the world:
  rotation ``r11``..``r33`` with the camera axes as columns, position ``x y z`` in mm), an ``<intrinsic>`` in
  sub-pixels (``focalLengthU/V``, ``centerPointU/V`` divided by 64) and ``<fov_video>`` (the image window).
  The matrix ``[[r11, r12, r13], [r21, ...]]`` turns world into Qualisys camera axes (x right, y up, z backward),
  which are turned 180 degrees about x to OpenCV's, as Pose2Sim's ``calib_qca_fun`` does. Checked on the Pose2Sim
  demo: its triangulated TRC markers reproject onto camera 1's OpenPose keypoints within 12-21 px (median).

Distortion coefficients are read but not applied (``Camera`` is a pinhole); they are returned by
:func:`load_cameras` ``(..., details=True)``. The world frame is the file's (``world="z-up"`` turns a z-up world,
as Qualisys and Pose2Sim calibrations use, into motionfix's y-up one; ``world="pose2sim"`` into the y-up frame of
Pose2Sim's TRC output, whose axes (x, y, z) are the calibration's (y, z, x)).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from motionfix import rotations as rot
from motionfix.errors import FormatError
from motionfix.fileio import check_input_file
from motionfix.motion import Camera
from motionfix.retarget import axis_conversion

__all__ = ["load_camera", "load_cameras", "WORLDS"]

_CV_FROM_QUALISYS = np.diag([1.0, -1.0, -1.0])
#: Named world conversions: rotation from the file's world frame to the wanted one (``x_new = A x_file``).
WORLDS: dict[str, np.ndarray] = {
    "file": np.eye(3),
    "z-up": axis_conversion("z-up"),
    "pose2sim": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),  # TRC (x, y, z) = calib (y, z, x)
}


def _mat(path, v, shape, name) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise FormatError(path, f"not numeric (expected {shape})", field=name) from None
    if a.shape != shape:
        raise FormatError(path, f"wrong shape {a.shape}, expected {shape}", field=name)
    if not np.all(np.isfinite(a)):
        raise FormatError(path, "non-finite value", field=name)
    return a


def _rotation(path, v, name) -> np.ndarray:
    a = np.asarray(v, dtype=float) if v is not None else None
    if a is None:
        raise FormatError(path, "missing field (expected a (3, 3) rotation or a Rodrigues vector)", field=name)
    if a.size == 3:
        r = rot.to_matrix(rot.from_rotvec(_mat(path, a.reshape(3), (3,), name)))
    else:
        r = _mat(path, a, (3, 3), name)
    if abs(np.linalg.det(r) - 1.0) > 1e-3 or np.abs(r @ r.T - np.eye(3)).max() > 1e-3:
        raise FormatError(path, "not a rotation matrix", field=name)
    return r


def _camera(path, k, r, t, size, name) -> Camera:
    k = _mat(path, k, (3, 3), f"{name}.matrix")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise FormatError(path, f"focal lengths {k[0, 0]:g}, {k[1, 1]:g} must be positive", field=f"{name}.matrix")
    w, h = (0, 0) if size is None else (int(round(float(size[0]))), int(round(float(size[1]))))
    return Camera(k, rotation=r, translation=_mat(path, t, (3,), f"{name}.translation"), width=w, height=h)


def _first(d: Mapping, *keys):
    for k in keys:
        if k in d:
            return d[k]
    return None


def _from_mapping(path, d: Mapping, name: str, units_scale: float = 1.0) -> tuple[Camera, dict]:
    try:
        return _from_mapping_checked(path, d, name, units_scale)
    except (TypeError, ValueError) as e:
        if isinstance(e, FormatError):
            raise
        raise FormatError(path, f"non-numeric or misshapen camera values ({e})", field=name) from None


def _from_mapping_checked(path, d: Mapping, name: str, units_scale: float) -> tuple[Camera, dict]:
    k = _first(d, "K", "intrinsics", "camera_matrix", "matrix", "intrinsic")
    if k is None:
        raise FormatError(path, "missing intrinsics (K, intrinsics, camera_matrix or matrix)", field=name)
    r = _rotation(path, _first(d, "R", "rotation", "rvec"), f"{name}.rotation")
    t = _first(d, "t", "T", "translation", "tvec")
    if t is None:
        raise FormatError(path, "missing field (expected a (3,) translation)", field=f"{name}.translation")
    t = np.asarray(t, float).reshape(-1) * units_scale
    size = _first(d, "size", "image_size", "resolution")
    if size is None and "width" in d and "height" in d:
        size = (d["width"], d["height"])
    if size is not None and np.size(size) != 2:
        raise FormatError(path, f"image size {size!r} is not [width, height]", field=f"{name}.size")
    dist = _first(d, "distortions", "dist", "distortion", "dist_coeffs")
    return _camera(path, k, r, t, size, name), {"distortion": None if dist is None else
                                                np.asarray(dist, float).ravel().tolist()}


def _toml(path: Path) -> dict[str, tuple[Camera, dict]]:
    import tomllib

    try:
        d = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise FormatError(path, f"not valid TOML: {e}") from None
    out = {}
    for key, v in d.items():
        if key == "metadata" or not isinstance(v, Mapping):
            continue
        name = str(v.get("name", key))
        out[name] = _from_mapping(path, v, name)
    return out


def _json(path: Path) -> dict[str, tuple[Camera, dict]]:
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FormatError(path, f"not valid JSON: {e}") from None
    scale = 1.0
    if isinstance(d, Mapping) and str(d.get("units", "m")).lower() in ("mm", "millimetres", "millimeters"):
        scale = 0.001
    if isinstance(d, Mapping) and _first(d, "K", "intrinsics", "camera_matrix", "matrix") is not None:
        return {str(d.get("name", "camera")): _from_mapping(path, d, str(d.get("name", "camera")), scale)}
    items = d.get("cameras", d) if isinstance(d, Mapping) else d
    if isinstance(items, Mapping):
        items = [dict(v, name=v.get("name", k)) for k, v in items.items() if isinstance(v, Mapping)]
    if not isinstance(items, list) or not items:
        raise FormatError(path, "expected a camera object, a list of cameras or a dict of named cameras")
    out = {}
    for i, v in enumerate(items):
        if not isinstance(v, Mapping):
            raise FormatError(path, f"camera {i} is a {type(v).__name__}, expected an object", field=f"cameras[{i}]")
        name = str(v.get("name", f"camera{i}"))
        out[name] = _from_mapping(path, v, name, scale)
    return out


def _qca(path: Path) -> dict[str, tuple[Camera, dict]]:
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(path.read_bytes())
    except ET.ParseError as e:
        raise FormatError(path, f"not valid Qualisys XML: {e}") from None
    out = {}
    cams = root.findall("cameras/camera")
    if not cams:
        raise FormatError(path, "no <cameras><camera> elements", field="cameras")
    for i, c in enumerate(cams):
        name = c.get("serial") or f"camera{i}"
        tr, intr, fov = c.find("transform"), c.find("intrinsic"), c.find("fov_video")
        for tag, el in (("transform", tr), ("intrinsic", intr), ("fov_video", fov)):
            if el is None:
                raise FormatError(path, "missing element", field=f"{name}.{tag}")

        def num(el, key, tag):
            try:
                v = float(el.get(key))
            except (TypeError, ValueError):
                raise FormatError(path, f"missing or non-numeric attribute {key!r}", field=f"{name}.{tag}") from None
            if not np.isfinite(v):
                raise FormatError(path, f"non-finite attribute {key!r}", field=f"{name}.{tag}")
            return v

        m = np.array([[num(tr, f"r{a}{b}", "transform") for b in (1, 2, 3)] for a in (1, 2, 3)])
        centre = np.array([num(tr, k, "transform") for k in "xyz"]) / 1000.0
        left, top = num(fov, "left", "fov_video"), num(fov, "top", "fov_video")
        w = num(fov, "right", "fov_video") - left + 1
        h = num(fov, "bottom", "fov_video") - top + 1
        fu, fv = num(intr, "focalLengthU", "intrinsic") / 64, num(intr, "focalLengthV", "intrinsic") / 64
        cu = num(intr, "centerPointU", "intrinsic") / 64 - left
        cv = num(intr, "centerPointV", "intrinsic") / 64 - top
        k = np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
        r_wc = _CV_FROM_QUALISYS @ _rotation(path, m, f"{name}.transform")
        dist = [intr.get(a) for a in ("radialDistortion1", "radialDistortion2", "tangentalDistortion1",
                                      "tangentalDistortion2", "radialDistortion3")]
        out[name] = (_camera(path, k, r_wc, -r_wc @ centre, (w, h), name),
                     {"distortion": [float(v) if v is not None else 0.0 for v in dist]})
    return out


def load_cameras(path: str | Path, *, world: str | np.ndarray = "file", details: bool = False) -> dict[str, Any]:
    """All cameras of a calibration file, by name (see the module docstring).

    Args:
        world: ``"file"`` (the file's world frame), ``"z-up"`` (a z-up world turned into motionfix's y-up),
            ``"pose2sim"`` (the frame of Pose2Sim's TRC files) or a (3, 3) rotation from the file's world.
        details: return ``{name: (Camera, {"distortion": [...]})}`` instead of ``{name: Camera}``.
    """
    path = check_input_file(path)
    name = path.name.lower()
    if name.endswith(".qca.txt") or name.endswith(".qca"):
        cams = _qca(path)
    elif name.endswith(".toml"):
        cams = _toml(path)
    elif name.endswith(".json"):
        cams = _json(path)
    else:
        head = path.read_bytes()[:200].lstrip()
        cams = _qca(path) if head.startswith(b"<") else _json(path) if head[:1] in (b"{", b"[") else _toml(path)
    if not cams:
        raise FormatError(path, "no camera in the file")
    if isinstance(world, str):
        if world not in WORLDS:
            raise ValueError(f"world must be one of {', '.join(WORLDS)} or a (3, 3) rotation, got {world!r}")
        a = WORLDS[world]
    else:
        a = np.asarray(world, float)
        if a.shape != (3, 3) or np.abs(a @ a.T - np.eye(3)).max() > 1e-6:
            raise ValueError("world must be a (3, 3) rotation from the file's world frame to the wanted one")
    if not np.array_equal(a, np.eye(3)):  # x_new = a x_file, so x_cam = R a.T x_new + t
        cams = {n: (Camera(c.intrinsics, c.rotation @ a.T, c.translation, c.width, c.height), x)
                for n, (c, x) in cams.items()}
    return cams if details else {n: c for n, (c, _) in cams.items()}


def load_camera(path: str | Path, name: str | None = None, *, world: str | np.ndarray = "file") -> Camera:
    """One camera of a calibration file: ``name`` (required when the file holds several).

    Raises:
        FileNotFoundError, FormatError: unreadable file, missing or misshapen fields, unknown camera name.
    """
    cams = load_cameras(path, world=world)
    if name is None:
        if len(cams) > 1:
            raise FormatError(path, f"{len(cams)} cameras in the file; pass name= (one of {', '.join(cams)})",
                              field="name")
        return next(iter(cams.values()))
    if name not in cams:
        raise FormatError(path, f"no camera {name!r}; cameras are {', '.join(cams)}", field="name")
    return cams[name]
