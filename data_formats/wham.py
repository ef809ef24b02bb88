"""WHAM output (``wham_output.pkl``, a joblib dump written by ``demo.py --save_pkl``) onto the humanoid.

Layout (yohanshin/WHAM ``demo.py`` of the 2024 release, ``results[track_id]``): ``pose`` (T, 72) SMPL axis-angle in
the camera frame, ``trans`` (T, 3) camera-frame translation (metres), ``pose_world`` (T, 72) and ``trans_world``
(T, 3) the world-grounded motion (gravity-aligned, y up: the demo runs the network with ``return_y_up=True``; the
reader checks it from the pelvis and turns a y-down file upright), ``betas`` (T, 10), ``verts`` (T, 6890, 3) and
``frame_ids`` (T,), in this key order. WHAM stores no frame rate (30 fps assumed, ``fps=``).

By default the world-frame motion is read (``metadata["root"] == "world"``); ``frame="camera"`` reads the
camera-frame one (camera axes x right, y down, z forward turned to y-up; ``root == "camera"``). The longest track
is read unless ``track=`` names one. ``verts`` are skipped in the stream, never materialised. The floor goes under
the lowest foot point (WHAM's world origin is not on the floor). Betas are recorded in ``metadata["betas"]``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from motionfix.errors import FormatError, UnsafePickleError
from motionfix.fileio import check_input_file
from motionfix.motion import Motion
from motionfix.skeleton import Skeleton

from . import smpl_family as sf

__all__ = ["load", "sniff", "read_tracks", "track_ids", "synthesize"]

EXTENSIONS = (".pkl",)
_SKIP_TAIL = (6890, 3)  # SMPL vertices: the bulk of the file, never used
_LZMA_ALONE = sf.LZMA_ALONE


def sniff(path: Path) -> bool:
    """True if the (decompressed) pickle names WHAM's world-frame fields within its first 32 MB (the key follows
    the camera-frame ``pose`` and ``trans`` arrays, so it is searched for chunk by chunk; nothing is unpickled)."""
    return sf.stream_contains(path, (b"pose_world", b"trans_world"), stop=(b"orig_cam", b"pred_cam"))


def read_tracks(path: str | Path) -> dict[Any, dict[str, Any]]:
    """``{track_id: {field: array}}`` through the restricted unpickler, with vertex arrays skipped (``None``)."""
    import lzma
    import pickle
    import zlib

    from . import safe_pickle as sp

    def skip(state) -> bool:
        if not isinstance(state, dict):
            return False
        dtype = state.get("dtype")
        try:
            shape = tuple(int(v) for v in state.get("shape", ()))
        except (TypeError, ValueError):
            return False
        return isinstance(dtype, np.dtype) and not dtype.hasobject and shape[-2:] == _SKIP_TAIL

    class _Unpickler(sp._SafeUnpickler):
        def load_build(self):
            # a joblib vertex array: drop its bytes from the stream instead of building it
            if len(self.stack) >= 2 and isinstance(self.stack[-2], sp._ArrayWrapper) and skip(self.stack[-1]):
                st = self.stack.pop()
                fh = self.raw_file
                if st.get("numpy_array_alignment_bytes") is not None:
                    pad = fh.read(1)
                    if len(pad) != 1 or (pad[0] and len(fh.read(pad[0])) != pad[0]):
                        raise EOFError("truncated array padding")
                left = int(np.prod(st["shape"])) * st["dtype"].itemsize
                while left:
                    chunk = fh.read(min(left, 1 << 20))
                    if not chunk:
                        raise EOFError("truncated vertex array")
                    left -= len(chunk)
                self.stack[-1] = None
                return
            super().load_build()

        dispatch = dict(sp._SafeUnpickler.dispatch)
        dispatch[pickle.BUILD[0]] = load_build

    p = check_input_file(path)
    with open(p, "rb") as fh:
        magic = fh.read(6)
        fh.seek(0)
        try:
            if magic.startswith(_LZMA_ALONE):
                stream = lzma.LZMAFile(fh, format=lzma.FORMAT_ALONE)
            else:
                stream = sp._decompressed(magic, fh)
            d = _Unpickler(stream, str(p)).load()
        except (UnsafePickleError, FormatError):
            raise
        except (pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError, KeyError, AttributeError,
                OSError, MemoryError, LookupError, zlib.error, lzma.LZMAError) as e:
            raise FormatError(p, f"not a readable pickle (truncated or corrupt): {type(e).__name__}: {e}") from None
    if not isinstance(d, Mapping):
        raise FormatError(p, f"expected a dict of tracks, got {type(d).__name__}")
    if not d:
        raise FormatError(p, "no tracks in the file (WHAM found nobody)")
    for k, v in d.items():
        if not isinstance(v, Mapping):
            raise FormatError(p, f"track {k!r} is a {type(v).__name__}, expected a dict of arrays", field=f"{k}")
    return dict(d)


def track_ids(path: str | Path) -> list:
    """The file's track ids, the longest track first (what ``load(track=...)`` takes)."""
    tracks = read_tracks(path)
    return sorted(tracks, key=lambda k: -len(np.atleast_1d(tracks[k].get("frame_ids", ()))))


def load(path: str | Path, *, track: Any = None, frame: str = "world", fps: float = 30.0, ground: str = "lowest",
         skeleton: Skeleton | None = None, body_model: str | Path | None = None) -> Motion:
    """Read one WHAM track onto the humanoid.

    Args:
        track: track id (default: the longest).
        frame: ``"world"`` (``pose_world``/``trans_world``, default) or ``"camera"`` (``pose``/``trans``).
        fps: the video's frame rate (WHAM stores none), Hz.
        ground: ``"lowest"`` (default: lowest foot point on y = 0) or ``"file"``.
        body_model: an SMPL body-model ``.npz`` (see :func:`data_formats.smpl_family.shaped_source`): the
            rest skeleton then follows the file's betas (default: the neutral template).

    Raises:
        UnsafePickleError, FormatError: unsafe or corrupt pickle, no tracks, unknown track, missing fields, wrong
            shapes, non-finite values, bad frame ids.
    """
    path = check_input_file(path)
    fps = sf.check_fps(path, fps)
    if frame not in ("world", "camera"):
        raise ValueError(f"{path}: frame must be 'world' or 'camera', got {frame!r}")
    tracks = read_tracks(path)
    tid = sf.choose_track(path, tracks, track, lambda t: len(np.atleast_1d(t.get("frame_ids", ()))))
    tr = tracks[tid]
    pk, tk = ("pose_world", "trans_world") if frame == "world" else ("pose", "trans")
    pose = sf.field(path, tr, pk, (None, 72), "(T, 72) SMPL axis-angle", name=f"{tid}.{pk}")
    n = len(pose)
    if n == 0:
        raise FormatError(path, "track has no frames", field=f"{tid}.{pk}")
    trans = sf.field(path, tr, tk, (n, 3), f"({n}, 3) metres", name=f"{tid}.{tk}")
    ids = sf.frame_ids(path, tr["frame_ids"], n, f"{tid}.frame_ids") if tr.get("frame_ids") is not None \
        else np.arange(n)
    betas = sf.field(path, tr, "betas", (n, None), f"({n}, 10) shape coefficients", name=f"{tid}.betas",
                     optional=True)
    assumptions = [f"{fps:g} fps (WHAM stores no frame rate)"]
    if frame == "world":
        world = sf.upright_world(pose)
        assumptions.append("world frame y up (WHAM's gravity-aligned frame)" if world[1, 1] > 0 else
                           "world frame read as y down (the pelvis points down in +y): turned 180 degrees about x")
        root = "world"
    else:
        world = "camera"
        assumptions.append("camera axes (x right, y down, z forward) turned 180 degrees about x to y-up; camera "
                           "assumed level")
        root = "camera"
    warnings = []
    if len(tracks) > 1:
        warnings.append(f"{len(tracks)} tracks in the file; read track {tid} (pass track= to choose)")
    return sf.build(path, pose, trans, fps, fmt="wham", root=root, world=world, assumptions=assumptions,
                    warnings=warnings, ids=ids, betas=betas, ground=ground, skeleton=skeleton, body_model=body_model,
                    extra={"track": str(tid), "frame": frame})


def synthesize(motion: Motion, *, camera_height: float = 1.2, camera_distance: float = 4.0,
               verts: bool = True) -> dict[str, np.ndarray]:
    """The track a perfect WHAM would write for a humanoid ``motion`` (tests, benchmarks): world-frame SMPL from the
    inverse retarget map (:func:`data_formats.smpl.from_humanoid`), the camera-frame copy seen by a level camera at
    ``(0, camera_height, camera_distance)`` looking along -z, zero betas and (small) vertex arrays."""
    from motionfix.retarget import axis_conversion

    from . import smpl

    n = motion.n_frames
    pw, tw = smpl.from_humanoid(motion)
    w = axis_conversion("camera")  # camera axes <-> y-up (its own inverse)
    centre = np.array([0.0, camera_height, camera_distance])
    from motionfix.retarget import humanoid_leg_length, source_leg_length

    scale = humanoid_leg_length(motion.skeleton) / source_leg_length(smpl.source_skeleton(), smpl.joint_map())
    pc, tc = sf.to_frame(pw, tw, w, -w @ centre / scale)
    out = dict(pose=pc, trans=tc, pose_world=pw, trans_world=tw, betas=np.zeros((n, 10)),
               frame_ids=np.arange(n))
    if verts:
        out["verts"] = np.zeros((n, 6890, 3), np.float32)
    return out
