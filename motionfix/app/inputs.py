"""Reading a command's input motion: the reader options every command takes, one place.

``info``, ``convert``, ``clean``, ``batch``, ``report``, ``track``, ``imitate`` and ``bench --estimates`` take the same
options (:func:`add_reader_arguments`):

* ``--format NAME``: the reader (default: by extension and content);
* ``--track N|longest|all``: which person of a multi-person file (VIBE, WHAM, 4D-Humans/PHALP); ``all`` reads every
  track, and commands that write a motion write one output per track, named by track id (``OUT.track3.txt``);
* ``--fps HZ``: the source's frame rate where the file stores none (3D-keypoint lifters, VIBE, WHAM, ...);
* ``--focal-length PX``: the camera's focal length (VIBE's root depth; the default camera of ``--keypoints``);
* ``--keypoints PATH``: 2D keypoints of the same video (an OpenPose JSON folder, an AlphaPose
  ``alphapose-results.json`` or VideoPose3D / Detectron2 2D ``.npz``), attached to the motion as observations that
  the optimizer fits through a camera:
* ``--camera FILE``: that camera's calibration (OpenCV-style TOML/JSON intrinsics + extrinsics, or a Qualisys
  ``.qca.txt``; ``FILE#NAME`` picks one camera of several). Without one, :func:`default_camera` states its guess.
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from motionfix.motion import Camera, Motion

__all__ = ["add_reader_arguments", "applied_limits", "reader_options", "read_inputs", "read_input", "Input", "attach_keypoints",
           "default_camera", "output_for_track"]


def add_reader_arguments(p) -> None:
    """Add the reader options of the module docstring to a subcommand parser."""
    g = p.add_argument_group("reading the input")
    g.add_argument("--format", default=None, help="input format [default: by extension and content]")
    g.add_argument("--track", default=None, metavar="N|longest|all",
                   help="multi-person files (VIBE, WHAM, 4D-Humans): the track id to read, 'longest' [default] or "
                        "'all' (one output per track, named by track id)")
    g.add_argument("--fps", type=float, default=None,
                   help="the source's frame rate, Hz, for files that store none (3D-keypoint lifters, VIBE, WHAM, "
                        "...) [default: 30, said in the motion's warnings]")
    g.add_argument("--focal-length", type=float, default=None, dest="focal_length",
                   help="camera focal length, px (VIBE's root depth; the default camera of --keypoints)")
    g.add_argument("--keypoints", default=None, metavar="PATH",
                   help="2D keypoints of the same video to fit: an OpenPose JSON folder, AlphaPose results JSON or "
                        "VideoPose3D/Detectron2 2D .npz")
    g.add_argument("--camera", default=None, metavar="FILE[#NAME]",
                   help="calibration of the --keypoints camera (OpenCV TOML/JSON or Qualisys .qca.txt; #NAME picks "
                        "one camera) [default: a stated guess: image size, focal length = image diagonal, pose "
                        "fitted to the keypoints]")
    from motionfix import limits

    limits.add_argument(g)


@contextlib.contextmanager
def applied_limits(args):
    """Within the block, the ``--limit NAME=VALUE`` values are in force for this process and the worker processes
    it starts (through ``MOTIONFIX_LIMITS``, which :mod:`motionfix.limits` reads; restored afterwards); ValueError
    naming a bad value."""
    import os

    from motionfix import limits

    values = getattr(args, "limit", None) or []
    if not values:
        yield
        return
    limits.from_arguments(values)  # checks every value first
    before = os.environ.get(limits.ENV_VAR)
    os.environ[limits.ENV_VAR] = ",".join(filter(None, [(before or "").strip(), *values]))
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(limits.ENV_VAR, None)
        else:
            os.environ[limits.ENV_VAR] = before


def reader_options(args) -> dict:
    """The keyword options of :func:`motionfix.load` the user gave (only those; ``--track all`` excluded)."""
    out: dict[str, Any] = {}
    t = getattr(args, "track", None)
    if t is not None and t not in ("longest", "all"):
        out["track"] = int(t) if str(t).lstrip("-").isdigit() else t
    for name in ("fps", "focal_length"):
        v = getattr(args, name, None)
        if v is not None:
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"--{name.replace('_', '-')} must be a positive number, got {v}")
            out[name] = v
    return out


@dataclass(frozen=True)
class Input:
    """One motion read from a command's input: ``track`` is its track id with ``--track all``, else ``None``."""

    motion: Motion
    track: Any = None


def read_inputs(path: str | Path, args) -> list[Input]:
    """Every motion the input and the reader options give: one, or one per track with ``--track all``; each with the
    ``--keypoints`` observations attached."""
    import motionfix as mf
    from data_formats import reader_for

    fmt = getattr(args, "format", None)
    options = reader_options(args)
    if getattr(args, "track", None) == "all":
        module = reader_for(mf.io.resolve(path), format=fmt)
        ids = getattr(module, "track_ids", None)
        if ids is None:
            raise ValueError(f"{path}: --track all: {module.__name__.rsplit('.', 1)[-1]} files hold one person")
        inputs = [Input(mf.load(path, format=fmt, track=i, **options), i) for i in ids(mf.io.resolve(path))]
    else:
        inputs = [Input(mf.load(path, format=fmt, **options))]
    keypoints = getattr(args, "keypoints", None)
    if keypoints is not None:
        inputs = [Input(attach_keypoints(i.motion, keypoints, getattr(args, "camera", None),
                                         getattr(args, "focal_length", None)), i.track) for i in inputs]
    elif getattr(args, "camera", None) is not None:
        raise ValueError("--camera is the camera of --keypoints: give the keypoints too")
    return inputs


def read_input(path: str | Path, args, command: str) -> Motion:
    """The one motion of a command that handles one (``--track all`` is refused, naming the command)."""
    if getattr(args, "track", None) == "all":
        raise ValueError(f"--track all is not supported by {command}: name one track (--track N)")
    return read_inputs(path, args)[0].motion


def output_for_track(out: Path, track) -> Path:
    """``OUT`` for one track of ``--track all``: ``walk.txt`` -> ``walk.track3.txt``."""
    if track is None:
        return out
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in str(track))
    return out.with_name(f"{out.stem}.track{safe}{out.suffix}")


def _load_keypoints(path: str | Path, fps: float):
    from data_formats import find_format
    from data_formats import alphapose, openpose, videopose3d

    p = Path(path)
    name = find_format(p)
    loaders = {"openpose": openpose.load, "alphapose": alphapose.load, "videopose3d": videopose3d.load_2d}
    if name not in loaders:
        raise ValueError(f"{p}: --keypoints takes OpenPose JSON folders, AlphaPose results or VideoPose3D 2D .npz, "
                         f"not {name} files")
    return loaders[name](p, fps=fps)


def attach_keypoints(motion: Motion, keypoints: str | Path, camera: str | Path | None = None,
                     focal_length: float | None = None) -> Motion:
    """``motion`` with the 2D keypoints of ``keypoints`` (read at the motion's frame rate) and a camera as its
    observations: ``camera`` (``FILE`` or ``FILE#NAME``) or :func:`default_camera`."""
    from data_formats.openpose import attach_keypoints as attach

    kp = _load_keypoints(keypoints, motion.fps)
    if camera is not None:
        from data_formats.camera import load_camera

        file, _, name = str(camera).partition("#")
        cam = load_camera(file, name or None)
        note = f"keypoint camera from {file}" + (f" ({name})" if name else "")
    else:
        cam, note = default_camera(motion, kp, focal_length)
    return attach(motion, kp, cam).with_note("assumptions", note)


def default_camera(motion: Motion, keypoints, focal_length: float | None = None) -> tuple[Camera, str]:
    """A camera for 2D keypoints without a calibration, and the sentence stating the guess.

    Intrinsics: the image size the keypoints record (else their extent), the principal point at its centre and the
    focal length ``focal_length`` or the image diagonal (CLIFF's and 4D-Humans' full-image default, about 53 degrees
    across the diagonal). Extrinsics: the pose that best projects the motion's joints onto the keypoints
    (``cv2.solvePnP`` over every frame's confident keypoints), a fixed camera.

    Raises ``ValueError`` if fewer than 6 confident keypoint-joint pairs exist.
    """
    import cv2

    pts, conf = keypoints.humanoid()
    fk = motion.kinematics
    n = min(motion.n_frames, keypoints.points.shape[0])
    obj, img = [], []
    for name, p2 in pts.items():
        if name not in motion.skeleton:
            continue
        p3 = np.asarray(fk.position(name))[:n]
        ok = (np.asarray(conf[name])[:n] > 0.3) & np.all(np.isfinite(p2[:n]), axis=1)
        obj.append(p3[ok])
        img.append(np.asarray(p2)[:n][ok])
    obj_a = np.concatenate(obj) if obj else np.zeros((0, 3))
    img_a = np.concatenate(img) if img else np.zeros((0, 2))
    if len(obj_a) < 6:
        raise ValueError(f"{keypoints.metadata.get('source')}: fewer than 6 confident keypoints to place a camera")
    w, h = keypoints.image_size
    size_note = f"image {w}x{h} px"
    if not (w > 0 and h > 0):
        lo, hi = np.nanmin(img_a, axis=0), np.nanmax(img_a, axis=0)
        w, h = int(math.ceil(hi[0] + lo[0])), int(math.ceil(hi[1] + lo[1]))  # keypoints centred in the image
        size_note = f"image size unknown, taken as {w}x{h} px (keypoints centred)"
    f = float(focal_length) if focal_length else math.hypot(w, h)
    k = np.array([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])
    ok, rvec, tvec = cv2.solvePnP(obj_a.astype(np.float64), img_a.astype(np.float64), k, None,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise ValueError(f"{keypoints.metadata.get('source')}: no camera pose projects the motion onto the keypoints")
    r, _ = cv2.Rodrigues(rvec)
    cam = Camera(k, r, tvec.reshape(3), int(w), int(h))
    err = float(np.median(np.linalg.norm(cam.project(obj_a) - img_a, axis=1)))
    note = (f"keypoint camera guessed: {size_note}, focal length {f:.0f} px"
            + (" (given)" if focal_length else " (the image diagonal)")
            + f", fixed pose fitted to the keypoints (median reprojection {err:.0f} px)")
    return cam, note
