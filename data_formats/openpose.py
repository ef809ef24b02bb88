"""OpenPose keypoint folders: ``*_keypoints.json`` (or ``*.json``) per frame, BODY_25 or BODY_25B.

A folder of 2D keypoints is not a motion: :func:`load` returns :class:`Keypoints2D` (the main person, tracked across
frames), and :func:`attach_keypoints` adds them to a motion from another reader as
:class:`motionfix.Observations` for the optimizer's reprojection term. ``motionfix.load(folder)`` explains this
instead of guessing a motion.

JSON schema (OpenPose >= 1.2): ``{"version": 1.3, "people": [{"person_id": [...], "pose_keypoints_2d": [x0, y0, c0,
x1, ...]}, ...]}``, pixels, confidences in [0, 1]; an undetected keypoint is ``0, 0, 0``.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from motionfix.errors import FormatError
from motionfix.motion import Camera, Motion, Observations

__all__ = ["load", "Keypoints2D", "attach_keypoints", "track_people", "track_score", "BODY_25", "BODY_25B",
           "TO_HUMANOID", "detect_model"]

MOTION_READER = False  # a folder holds 2D keypoints, not a motion: motionfix.load points to load/attach_keypoints
EXTENSIONS = ("/",)

#: BODY_25 keypoint names in file order.
BODY_25: tuple[str, ...] = (
    "nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow", "left_wrist",
    "mid_hip", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle", "right_eye",
    "left_eye", "right_ear", "left_ear", "left_big_toe", "left_small_toe", "left_heel", "right_big_toe",
    "right_small_toe", "right_heel")
#: BODY_25B keypoint names in file order (COCO's 17, then neck/head top and feet).
BODY_25B: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder", "left_elbow",
    "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
    "right_ankle", "upper_neck", "head_top", "left_big_toe", "left_small_toe", "left_heel", "right_big_toe",
    "right_small_toe", "right_heel")
MODELS: dict[str, tuple[str, ...]] = {"BODY_25": BODY_25, "BODY_25B": BODY_25B}

#: Keypoint name -> humanoid joint or foot point name it observes (keypoints not listed are kept, unmapped).
TO_HUMANOID: dict[str, str] = {
    "mid_hip": "root", "neck": "neck",
    **{f"{s}_{j}": f"{s}_{j}" for s in ("left", "right")
       for j in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist", "heel")},
    "left_big_toe": "left_toe", "right_big_toe": "right_toe",
}


@dataclass(frozen=True, eq=False)
class Keypoints2D:
    """2D keypoints of one person over time.

    Attributes:
        names: (K,) keypoint names (see :data:`BODY_25`, :data:`BODY_25B`).
        points: (T, K, 2) pixel coordinates (x right, y down), NaN where not detected.
        confidence: (T, K) detector confidences in [0, 1] (0 where not detected or the person was lost).
        fps: frame rate, Hz.
        model: ``"BODY_25"``, ``"BODY_25B"`` or ``"COCO"``.
        frames: (T,) source file names (or frame labels).
        image_size: (width, height) in pixels, or (0, 0) if unknown.
        metadata: ``source``, ``assumptions``, ``warnings``, tracking details.
    """

    names: tuple[str, ...]
    points: np.ndarray
    confidence: np.ndarray
    fps: float
    model: str
    frames: tuple[str, ...] = ()
    image_size: tuple[int, int] = (0, 0)
    metadata: Mapping = field(default_factory=dict)

    def __post_init__(self):
        p = np.array(self.points, float)
        c = np.array(self.confidence, float)
        if p.ndim != 3 or p.shape[1:] != (len(self.names), 2) or c.shape != p.shape[:2]:
            raise ValueError(f"points {p.shape} / confidence {c.shape} do not match {len(self.names)} keypoints")
        for a in (p, c):
            a.setflags(write=False)
        object.__setattr__(self, "points", p)
        object.__setattr__(self, "confidence", c)

    @property
    def n_frames(self) -> int:
        return self.points.shape[0]

    def __len__(self) -> int:
        return self.n_frames

    def point(self, name: str) -> np.ndarray:
        """(T, 2) pixel track of one keypoint."""
        return self.points[:, self.names.index(name)]

    def humanoid(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """(points, confidences) keyed by humanoid joint / foot point names (:data:`TO_HUMANOID`)."""
        pts, conf = {}, {}
        for i, n in enumerate(self.names):
            if n in TO_HUMANOID:
                pts[TO_HUMANOID[n]] = self.points[:, i]
                conf[TO_HUMANOID[n]] = self.confidence[:, i]
        if "root" not in pts and "left_hip" in pts and "right_hip" in pts:
            both = (conf["left_hip"] > 0) & (conf["right_hip"] > 0)
            pts["root"] = np.where(both[:, None], 0.5 * (pts["left_hip"] + pts["right_hip"]), np.nan)
            conf["root"] = np.where(both, np.minimum(conf["left_hip"], conf["right_hip"]), 0.0)
        return pts, conf


def _frame_files(folder: Path) -> list[Path]:
    files = sorted(folder.glob("*_keypoints.json")) or sorted(folder.glob("*.json"))

    def key(p: Path):
        nums = re.findall(r"\d+", p.stem)
        return (int(nums[-1]) if nums else -1, p.name)

    return sorted(files, key=key)


def _read_people(path: Path) -> list[np.ndarray]:
    from motionfix.fileio import read_json

    doc = read_json(path)
    if not isinstance(doc, dict) or "people" not in doc or not isinstance(doc["people"], list):
        raise FormatError(path, "expected an OpenPose object with a 'people' list", field="people")
    out = []
    for i, person in enumerate(doc["people"]):
        kp = person.get("pose_keypoints_2d") if isinstance(person, dict) else None
        if kp is None:
            raise FormatError(path, f"person {i} has no keypoints", field="pose_keypoints_2d")
        if not isinstance(kp, list):
            raise FormatError(path, f"person {i}: keypoints are a {type(kp).__name__}, expected a list of numbers",
                              field="pose_keypoints_2d")
        try:
            a = np.asarray(kp, float)
        except (TypeError, ValueError, OverflowError):
            raise FormatError(path, f"person {i}: keypoints are not numbers", field="pose_keypoints_2d") from None
        if a.size == 0:
            continue
        if a.size % 3 or a.size // 3 != 25:
            raise FormatError(path, f"person {i}: {a.size} values, expected 75 (25 keypoints x, y, confidence)",
                              field="pose_keypoints_2d")
        a = a.reshape(25, 3)
        if not np.all(np.isfinite(a)):
            raise FormatError(path, f"person {i}: non-finite keypoint value", field="pose_keypoints_2d")
        out.append(a)
    return out


def detect_model(people: Sequence[np.ndarray]) -> str:
    """``"BODY_25"`` or ``"BODY_25B"``: read as BODY_25, the mid hip lies midway between the hips and the neck
    midway between the shoulders; BODY_25B has elbows, wrists and eyes in those slots, which do not."""
    score = {"BODY_25": 0.0, "BODY_25B": 0.0}
    k = {n: BODY_25.index(n) for n in ("neck", "right_shoulder", "left_shoulder", "mid_hip", "right_hip",
                                       "left_hip")}
    for a in people:
        ok = a[:, 2] > 0.1
        if not ok[list(k.values())].all():
            continue
        size = np.linalg.norm(np.ptp(a[ok, :2], axis=0)) + 1e-9
        d1 = np.linalg.norm(a[k["mid_hip"], :2] - 0.5 * (a[k["right_hip"], :2] + a[k["left_hip"], :2])) / size
        d2 = np.linalg.norm(a[k["neck"], :2] - 0.5 * (a[k["right_shoulder"], :2] + a[k["left_shoulder"], :2])) / size
        score["BODY_25" if max(d1, d2) < 0.06 else "BODY_25B"] += 1
    return max(score, key=score.get)


def _cost(a: np.ndarray, b: np.ndarray) -> float:
    """Distance between two detections: mean distance of keypoints both saw, over the person's size."""
    both = (a[:, 2] > 0.05) & (b[:, 2] > 0.05)
    if both.sum() < 3:
        return np.inf
    size = max(np.linalg.norm(np.ptp(a[a[:, 2] > 0.05, :2], axis=0)), 1.0)
    return float(np.mean(np.linalg.norm(a[both, :2] - b[both, :2], axis=1)) / size)


def track_score(frames: Sequence[Sequence[np.ndarray]], track: dict[int, int]) -> float:
    """How much a track is the main person: over its frames, the mean confidence of the detection's confident
    keypoints times the size of their bounding box (a large, well-seen person scores high)."""
    s = 0.0
    for t, i in track.items():
        a = frames[t][i]
        ok = a[:, 2] > 0.05
        if ok.sum() >= 2:
            s += float(a[ok, 2].mean() * np.linalg.norm(np.ptp(a[ok, :2], axis=0)))
    return s


def track_people(frames: Sequence[Sequence[np.ndarray]], gate: float = 0.35, max_gap: int = 10
                 ) -> list[dict[int, int]]:
    """Greedy multi-person tracking: each track is ``{frame: detection index}``.

    Detections are matched frame to frame by the Hungarian method on :func:`_cost` (keypoint distance over body
    size) against each track's last detection; a match costs at most ``gate``; a track not seen for ``max_gap``
    frames ends.
    """
    from scipy.optimize import linear_sum_assignment

    tracks: list[dict[int, int]] = []
    last: list[tuple[int, np.ndarray]] = []
    for t, people in enumerate(frames):
        live = [k for k, (ft, _) in enumerate(last) if t - ft <= max_gap]
        matched = set()
        if live and people:
            c = np.array([[_cost(last[k][1], p) for p in people] for k in live])
            # "no match" columns at the gate cost, so that a cheap pair is never traded for two gated ones
            big = 1e6
            cc = np.hstack([np.where(c <= gate, c, big), np.full((len(live), len(live)), big)])
            cc[:, len(people):][np.diag_indices(len(live))] = gate
            rows, cols = linear_sum_assignment(cc)
            for r, col in zip(rows, cols):
                if col < len(people) and c[r, col] <= gate:
                    k = live[r]
                    tracks[k][t] = col
                    last[k] = (t, people[col])
                    matched.add(col)
        for i, p in enumerate(people):
            if i not in matched:
                tracks.append({t: i})
                last.append((t, p))
    return tracks


def load(path: str | Path, *, fps: float = 30.0, model: str = "auto", person: int | None = None,
         image_size: tuple[int, int] = (0, 0)) -> Keypoints2D:
    """Read a folder of OpenPose JSON frames: the main person's 2D keypoints.

    Args:
        fps: frame rate of the frames (not stored by OpenPose; recorded as an assumption).
        model: ``"BODY_25"``, ``"BODY_25B"`` or ``"auto"`` (from the keypoint geometry, :func:`detect_model`).
        person: index of the track to return (tracks ordered by score); default the main person: the track with the
            largest sum over frames of mean confidence times body size.

    Raises:
        FileNotFoundError: no such folder. FormatError: no JSON frames, malformed JSON, nobody detected.
    """
    folder = Path(path)
    if not folder.exists():
        raise FileNotFoundError(f"{folder}: no such folder")
    if not folder.is_dir():
        raise FormatError(folder, "expected a folder of OpenPose *_keypoints.json files")
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0 or fps > 1000:
        raise ValueError(f"{folder}: fps must be in (0, 1000], got {fps}")
    files = _frame_files(folder)
    if not files:
        raise FormatError(folder, "no *_keypoints.json or *.json frames in the folder")
    from motionfix.limits import check_count

    check_count(folder, None, len(files), "max_frames", "JSON frame files")
    frames = [_read_people(f) for f in files]
    flat = [p for ps in frames for p in ps]
    if not flat:
        raise FormatError(folder, "no person detected in any frame", field="people")
    if model == "auto":
        model = detect_model(flat)
        model_note = f"keypoint layout detected as {model} from its geometry"
    elif model in MODELS:
        model_note = f"keypoint layout {model} (given)"
    else:
        raise ValueError(f"model must be 'auto', 'BODY_25' or 'BODY_25B', got {model!r}")
    tracks = track_people(frames)
    order = sorted(range(len(tracks)), key=lambda k: -track_score(frames, tracks[k]))
    if person is not None and not 0 <= person < len(order):
        raise ValueError(f"{folder}: person {person} out of range (found {len(order)} tracks)")
    chosen = tracks[order[0 if person is None else person]]
    n = len(files)
    names = MODELS[model]
    pts = np.full((n, len(names), 2), np.nan)
    conf = np.zeros((n, len(names)))
    for t, i in chosen.items():
        a = frames[t][i]
        seen = a[:, 2] > 0
        pts[t, seen] = a[seen, :2]
        conf[t, seen] = np.clip(a[seen, 2], 0.0, 1.0)
    multi = sum(1 for ps in frames if len(ps) > 1)
    meta = {"source": str(folder), "format": "openpose",
            "assumptions": [model_note, f"{fps:g} fps (OpenPose stores no frame rate)"],
            "warnings": [] if len(chosen) == n else [f"main person missing in {n - len(chosen)} of {n} frames"],
            "tracks": len(tracks), "frames_with_several_people": multi}
    return Keypoints2D(names, pts, conf, fps, model, tuple(f.name for f in files), tuple(image_size), meta)


def attach_keypoints(motion: Motion, keypoints: Keypoints2D, camera: Camera, *, offset: int = 0) -> Motion:
    """``motion`` with ``keypoints`` (frames ``offset .. offset + T - 1``) and ``camera`` as its 2D observations.

    The 3D observations the motion already carries are kept. The keypoints' frame rate must equal the motion's and
    the frame ranges must overlap the whole motion.
    """
    if abs(keypoints.fps - motion.fps) > 1e-6 * motion.fps:
        raise ValueError(f"keypoints are at {keypoints.fps:g} fps but the motion at {motion.fps:g} fps; resample the "
                         "motion first (motionfix.resample.resample)")
    if offset < 0 or offset + motion.n_frames > keypoints.n_frames:
        raise ValueError(f"keypoint frames {offset}..{offset + motion.n_frames - 1} are outside the "
                         f"{keypoints.n_frames} frames read from {keypoints.metadata.get('source')}")
    if not isinstance(camera, Camera):
        raise TypeError("camera must be a motionfix.Camera")
    pts, conf = keypoints.humanoid()
    sl = slice(offset, offset + motion.n_frames)
    obs = motion.observations
    new = Observations(dict(obs.points3d), dict(obs.points3d_confidence), {k: v[sl] for k, v in pts.items()},
                       {k: v[sl] for k, v in conf.items()}, camera)
    meta = motion.metadata_dict()
    meta.setdefault("assumptions", []).extend(keypoints.metadata.get("assumptions", ()))
    meta["keypoints2d_source"] = keypoints.metadata.get("source")
    return motion.replace(observations=new, metadata=meta)
