"""4D-Humans / PHALP tracking output (``outputs/results/demo_<video>.pkl``, a joblib dump) onto the humanoid.

Layout (shubham-goel/4D-Humans ``track.py`` through brjathu/PHALP ``PHALP.track``, 2023 releases): a dict keyed by
frame name (``"000001.jpg"`` ...), each value a dict of per-detection lists aligned with ``tid`` (track ids of the
tracks drawn in that frame): ``smpl`` (``{"global_orient" (1, 3, 3), "body_pose" (23, 3, 3) rotation matrices,
"betas" (10,)}``), ``camera`` ((3,) the body's camera-frame translation, metres, from HMR2's weak-perspective camera
at PHALP's focal length), ``3d_joints``, ``2d_joints``, ``bbox``, ``conf``; ``tracked_ids`` lists the tracks actually
detected in the frame (others are predictions); ``time`` is the frame number. Files written by older PHALP may
have only ``tracked_ids`` (then aligned with ``smpl``).

One track is read (the one detected in most frames, or ``track=``); frames where it is not detected are
interpolated with confidence 0. Camera axes (x right, y down, z forward) are turned to y-up; the root trajectory
is camera-relative (``metadata["root"] == "camera"``) and the floor goes under the lowest foot point. No frame rate
is stored (30 fps assumed, ``fps=``). Read with the restricted unpickler (:mod:`data_formats.safe_pickle`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from motionfix.errors import FormatError
from motionfix.fileio import check_input_file
from motionfix.motion import Motion
from motionfix.skeleton import Skeleton

from . import smpl_family as sf

__all__ = ["load", "sniff", "track_ids", "synthesize"]

EXTENSIONS = (".pkl",)


def sniff(path: Path) -> bool:
    return sf.stream_contains(path, (b"tracked_ids",), limit=4 << 20, stop=(b"orig_cam", b"pred_cam", b"pose_world"))


def _frames(path: Path, d: Any) -> list[tuple[int, Mapping]]:
    if not isinstance(d, Mapping):
        raise FormatError(path, f"expected a dict of frames, got {type(d).__name__}")
    if not d:
        raise FormatError(path, "no frames in the file")
    out = []
    for k, v in d.items():
        if not isinstance(v, Mapping):
            raise FormatError(path, f"frame {k!r} is a {type(v).__name__}, expected a dict", field=str(k))
        out.append((k, v))
    if all("time" in v for _, v in out):
        try:
            out.sort(key=lambda kv: int(kv[1]["time"]))
            return [(int(v["time"]), v) for _, v in out]
        except (TypeError, ValueError):
            raise FormatError(path, "frame times are not integers", field="time") from None
    out.sort(key=lambda kv: str(kv[0]))
    return [(i, v) for i, (_, v) in enumerate(out)]


def _track_counts(path: Path, frames: list[tuple[int, Mapping]]) -> dict[Any, int]:
    """Track id -> number of frames it is detected in."""
    counts: dict[Any, int] = {}
    for t, fr in frames:
        ids = fr.get("tracked_ids")
        if ids is None:
            raise FormatError(path, "missing field (expected a list of track ids)", field=f"{t}.tracked_ids")
        for i in np.atleast_1d(np.asarray(ids, dtype=object)).tolist():
            if not isinstance(i, (int, float, str)) or isinstance(i, bool):
                raise FormatError(path, f"track id {i!r:.40} is not a number or a name", field=f"{t}.tracked_ids")
            counts[i] = counts.get(i, 0) + 1
    if not counts:
        raise FormatError(path, "nobody tracked in any frame (tracked_ids all empty)", field="tracked_ids")
    return counts


def track_ids(path: str | Path) -> list:
    """The file's track ids, the most often detected first (what ``load(track=...)`` takes)."""
    from .safe_pickle import load as safe_load

    path = check_input_file(path)
    counts = _track_counts(path, _frames(path, safe_load(path)))
    return sorted(counts, key=lambda k: -counts[k])


def load(path: str | Path, *, track: Any = None, fps: float = 30.0, ground: str = "lowest",
         skeleton: Skeleton | None = None, body_model: str | Path | None = None) -> Motion:
    """Read one 4D-Humans / PHALP track onto the humanoid.

    Args:
        track: track id (default: the track detected in most frames).
        fps: the video's frame rate (not stored), Hz.
        body_model: an SMPL body-model ``.npz`` (see :func:`data_formats.smpl_family.shaped_source`): the
            rest skeleton then follows the file's betas (default: the neutral template).

    Raises:
        UnsafePickleError, FormatError: unsafe or corrupt pickle, no frames, nobody tracked, unknown track, missing
            or misshapen ``smpl`` / ``camera`` entries.
    """
    from .safe_pickle import load as safe_load

    path = check_input_file(path)
    fps = sf.check_fps(path, fps)
    frames = _frames(path, safe_load(path))
    counts = _track_counts(path, frames)
    tid = sf.choose_track(path, counts, track, lambda c: c)
    mats, trans, betas, times = [], [], [], []
    for t, fr in frames:
        detected = list(np.atleast_1d(np.asarray(fr["tracked_ids"], dtype=object)).tolist())
        if tid not in detected:
            continue
        order = fr.get("tid", fr["tracked_ids"])
        order = list(np.atleast_1d(np.asarray(order, dtype=object)).tolist())
        if tid not in order:
            raise FormatError(path, f"track {tid} is in tracked_ids but not in tid", field=f"{t}.tid")
        i = order.index(tid)
        for key in ("smpl", "camera"):
            if not isinstance(fr.get(key), (list, tuple)) or len(fr[key]) <= i:
                raise FormatError(path, f"expected a list with an entry per track ({len(order)})",
                                  field=f"{t}.{key}")
        s = fr["smpl"][i]
        go = sf.field(path, s, "global_orient", (None, 3, 3), "(1, 3, 3) rotation matrix",
                      name=f"{t}.smpl.global_orient")
        bp = sf.field(path, s, "body_pose", (23, 3, 3), "(23, 3, 3) rotation matrices", name=f"{t}.smpl.body_pose")
        cam = sf.field(path, {"camera": fr["camera"][i]}, "camera", (None,), "(3,) metres", name=f"{t}.camera")
        if go.shape[0] != 1 or cam.shape != (3,):
            raise FormatError(path, f"wrong shape {go.shape if go.shape[0] != 1 else cam.shape}",
                              field=f"{t}.smpl.global_orient" if go.shape[0] != 1 else f"{t}.camera")
        b = sf.field(path, s, "betas", (None,), "(10,) betas", name=f"{t}.smpl.betas", optional=True)
        mats.append(np.concatenate([go, bp]))
        trans.append(cam)
        if b is not None:
            betas.append(b)
        times.append(t)
    ids = sf.frame_ids(path, times, len(times), "time")
    poses = sf.matrices_to_poses(path, np.stack(mats), "smpl")
    # 4D-Humans renders the SMPL mesh at pred_cam_t without adding the pelvis' rest offset: trans is SMPL transl
    assumptions = [f"{fps:g} fps (the file stores none)",
                   "camera axes (x right, y down, z forward) turned 180 degrees about x to y-up; camera assumed level",
                   "root depth from HMR2's weak-perspective camera at PHALP's focal length"]
    warnings = []
    if len(counts) > 1:
        warnings.append(f"{len(counts)} tracks in the file; read track {tid} (pass track= to choose)")
    return sf.build(path, poses, np.stack(trans), fps, fmt="phalp", root="camera", world="camera",
                    assumptions=assumptions, warnings=warnings, ids=ids,
                    betas=np.stack(betas) if betas and len(set(len(b) for b in betas)) == 1 else None,
                    ground=ground, skeleton=skeleton, body_model=body_model, extra={"track": str(tid)})


def synthesize(motion: Motion, *, track_id: int = 1, camera_height: float = 1.2, camera_distance: float = 4.0,
               missing: tuple[int, ...] = ()) -> dict:
    """The per-frame dict a perfect 4D-Humans / PHALP run would save for a humanoid ``motion`` (tests): one track,
    not detected in the frames ``missing`` (listed in ``tid`` as a prediction there, not in ``tracked_ids``)."""
    from . import smpl
    from .wham import synthesize as wham_synthesize

    t = wham_synthesize(motion, camera_height=camera_height, camera_distance=camera_distance, verts=False)
    local = smpl.pose_matrices(t["pose"])
    out = {}
    for k in range(motion.n_frames):
        det = k not in missing
        out[f"{k + 1:06d}.jpg"] = {
            "time": k, "shot": 0, "tid": [track_id], "tracked_ids": [track_id] if det else [],
            "smpl": [{"global_orient": local[k, :1], "body_pose": local[k, 1:24], "betas": np.zeros(10)}],
            "camera": [t["trans"][k]], "conf": [0.9], "bbox": [np.array([100.0, 50.0, 200.0, 400.0])],
            "3d_joints": [np.zeros((45, 3))], "2d_joints": [np.zeros(90)]}
    return out
