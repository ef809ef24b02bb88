"""AlphaPose ``alphapose-results.json``: 2D keypoints of one tracked person, to attach to a motion as observations
(like OpenPose folders: :func:`load` returns :class:`~data_formats.openpose.Keypoints2D`; attach it with
:func:`data_formats.openpose.attach_keypoints`). ``motionfix.load`` of such a file explains this.

Layout (MVIG-SJTU/AlphaPose ``scripts/demo_inference.py`` ``--format`` default, 2022-2023): a JSON list of
detections ``{"image_id": "12.jpg", "category_id": 1, "keypoints": [x0, y0, c0, ...], "score", "box", "idx"}``
with COCO-17 (51 values), Halpe-26 (78 values: COCO-17 then head, neck, hip, big toes, small toes, heels) or
Halpe-136 / COCO-WholeBody-133 (the first 26 / 17 body keypoints are used) keypoints in pixels; ``idx`` is the
track id with ``--pose_track`` (an int), else a placeholder (a list such as ``[0.0]`` or ``[[0.0], [0.0]]``).

The person read: ``track=`` (an ``idx``), else the track of most frames when the ids are real (unique within each
frame), else the main person tracked across frames by :func:`data_formats.openpose.track_people`. Frames are
numbered by ``image_id`` (its number, or the order of first appearance); frames without the person have NaN and
confidence 0. No frame rate is stored (30 fps assumed, ``fps=``).
"""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from motionfix.errors import FormatError
from motionfix.fileio import check_input_file

from .openpose import BODY_25B, Keypoints2D, track_people, track_score

__all__ = ["load", "sniff", "HALPE_26", "COCO_17"]

MOTION_READER = False
EXTENSIONS = (".json",)

#: COCO-17 keypoint names (named as in :data:`data_formats.openpose.BODY_25B`).
COCO_17: tuple[str, ...] = BODY_25B[:17]
#: Halpe-26: COCO-17, then head top, neck, hip centre and the feet (names as OpenPose's, so that
#: :data:`data_formats.openpose.TO_HUMANOID` maps them).
HALPE_26: tuple[str, ...] = COCO_17 + (
    "head_top", "neck", "mid_hip", "left_big_toe", "right_big_toe", "left_small_toe", "right_small_toe",
    "left_heel", "right_heel")
_MODELS = {51: ("COCO", COCO_17), 78: ("HALPE_26", HALPE_26), 136 * 3: ("HALPE_26", HALPE_26),
           133 * 3: ("COCO", COCO_17)}


def sniff(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            start = f.read(4096)
    except OSError:
        return False
    return start.lstrip().startswith(b"[") and b'"image_id"' in start and b'"keypoints"' in start


def _frame_number(image_id: Any, order: dict[str, int]) -> int:
    s = str(image_id)
    m = re.fullmatch(r"\D*?(\d+)(\.\w+)?", Path(s).name)
    if m:
        return int(m.group(1))
    return order.setdefault(s, len(order))


def _track_id(idx: Any) -> float | None:
    v = idx
    while isinstance(v, (list, tuple)):
        if not v:
            return None
        v = v[0]
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if np.isfinite(f) else None


def load(path: str | Path, *, fps: float = 30.0, track: Any = None, image_size: tuple[int, int] = (0, 0)
         ) -> Keypoints2D:
    """Read the main (or ``track``) person's keypoints from ``alphapose-results.json``.

    Raises:
        FormatError: not JSON, not a list of detections, missing or misshapen ``keypoints``, no detection,
            unknown track.
    """
    path = check_input_file(path)
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0 or fps > 1000:
        raise ValueError(f"{path}: fps must be in (0, 1000], got {fps}")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FormatError(path, f"not valid JSON: {e}") from None
    if not isinstance(data, list):
        raise FormatError(path, f"expected a list of detections, got {type(data).__name__}")
    if not data:
        raise FormatError(path, "no detections in the file (AlphaPose found nobody)")
    order: dict[str, int] = {}
    dets = []  # (frame, track id, (K, 3) array)
    width = None
    for i, d in enumerate(data):
        if not isinstance(d, dict):
            raise FormatError(path, f"detection {i} is a {type(d).__name__}, expected an object",
                              field=f"[{i}]")
        if "image_id" not in d:
            raise FormatError(path, "missing field", field=f"[{i}].image_id")
        kp = d.get("keypoints")
        try:
            a = np.asarray(kp, dtype=float).ravel()
        except (TypeError, ValueError):
            raise FormatError(path, "not a list of numbers", field=f"[{i}].keypoints") from None
        if width is None:
            if a.size not in _MODELS:
                raise FormatError(path, f"{a.size} values, expected 51 (COCO-17), 78 (Halpe-26), 408 (Halpe-136) "
                                        "or 399 (COCO-WholeBody)", field=f"[{i}].keypoints")
            width = a.size
        if a.size != width:
            raise FormatError(path, f"{a.size} values, but the first detection has {width}",
                              field=f"[{i}].keypoints")
        if not np.all(np.isfinite(a)):
            raise FormatError(path, "non-finite value", field=f"[{i}].keypoints")
        model, names = _MODELS[width]
        a = a.reshape(-1, 3)[:len(names)]
        dets.append((_frame_number(d["image_id"], order), _track_id(d.get("idx")), a))
    model, names = _MODELS[width]
    first = min(f for f, _, _ in dets)
    n = max(f for f, _, _ in dets) - first + 1
    ids = [t for _, t, _ in dets]
    per_frame: dict[tuple[int, float | None], int] = {}
    for f, t, _ in dets:
        per_frame[(f, t)] = per_frame.get((f, t), 0) + 1
    real_ids = all(t is not None for t in ids) and max(per_frame.values()) == 1
    assumptions = [f"{fps:g} fps (AlphaPose stores no frame rate)", f"{model} keypoints ({width} values)"]
    pts = np.full((n, len(names), 2), np.nan)
    conf = np.zeros((n, len(names)))

    def put(f, a):
        seen = a[:, 2] > 0
        pts[f - first, seen] = a[seen, :2]
        conf[f - first, seen] = np.clip(a[seen, 2], 0.0, 1.0)

    if track is not None or real_ids:
        counts: dict[float, int] = {}
        for t in ids:
            if t is not None:
                counts[t] = counts.get(t, 0) + 1
        if track is None:
            chosen = max(counts, key=lambda k: counts[k])
        else:
            try:
                chosen = float(track)
            except (TypeError, ValueError):
                raise ValueError(f"{path}: track must be a number, got {track!r}") from None
            if chosen not in counts:
                raise FormatError(path, f"no track {track!r}; tracks are {sorted(int(k) for k in counts)}",
                                  field="idx")
        best: dict[int, tuple[float, np.ndarray]] = {}
        for f, t, a in dets:
            if t == chosen:
                s = float(a[:, 2].mean())
                if f not in best or s > best[f][0]:
                    best[f] = (s, a)
        for f, (_, a) in best.items():
            put(f, a)
        assumptions.append(f"track idx {chosen:g} (" + ("given" if track is not None else "most frames") + ")")
        n_tracks = len(counts)
    else:
        frames: list[list[np.ndarray]] = [[] for _ in range(n)]
        for f, _, a in dets:
            frames[f - first].append(a)
        tracks = track_people(frames)
        main = max(tracks, key=lambda tr: track_score(frames, tr))
        for t, i in main.items():
            put(t + first, frames[t][i])
        assumptions.append("no usable track ids (idx repeats within frames): the main person tracked across frames")
        n_tracks = len(tracks)
    missing = int((conf.sum(axis=1) == 0).sum())
    meta = {"source": str(path), "format": "alphapose", "assumptions": assumptions,
            "warnings": [f"person missing in {missing} of {n} frames"] if missing else [], "tracks": n_tracks,
            "first_frame": first}
    return Keypoints2D(names, pts, conf, fps, model, tuple(str(first + k) for k in range(n)), tuple(image_size),
                       meta)
