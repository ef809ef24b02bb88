"""Side-by-side before / after skeleton video with OpenCV, and 2D keypoints reprojected onto a source video.

OpenCV's wheel writes VP8 / VP9 ``.webm`` (browsers play it, so the report can embed it) and ``mp4v`` ``.mp4``
(browsers do not play it); it has no H.264 encoder. :func:`write_video` picks the codec from the extension.

Layout of each output frame, left to right: the source video frame with the observed 2D keypoints (rings) and the
cleaned motion's joints projected through the motion's camera (lines), when ``source_video`` is given; then the
"before" and the "after" skeletons drawn by one shared perspective camera that follows the root, over a ground grid.
"""
from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .motion import Motion

__all__ = ["write_video", "VideoConfig", "CODECS", "render_panel", "OrbitCamera", "figure_points"]

#: extension -> OpenCV fourcc.
CODECS: dict[str, str] = {".webm": "VP80", ".mp4": "mp4v", ".avi": "MJPG"}

# BGR colours (OpenCV order) matching the report's CSS
_BEFORE = (46, 87, 228)
_AFTER = (209, 111, 31)
_OBSERVED = (0, 200, 255)
_GRID = (200, 196, 190)


@dataclass(frozen=True)
class VideoConfig:
    """Rendering settings.

    Attributes:
        panel_size: (width, height) of each panel, pixels.
        fps: output frame rate; ``None`` uses the motion's.
        yaw, pitch: camera azimuth about +y and elevation, radians.
        distance: camera distance from the followed root, metres.
        focal: focal length as a multiple of the panel height.
    """

    panel_size: tuple[int, int] = (480, 480)
    fps: float | None = None
    yaw: float = 0.9
    pitch: float = 0.28
    distance: float = 4.2
    focal: float = 1.3

    def __post_init__(self):
        w, h = self.panel_size
        if w < 32 or h < 32 or w % 2 or h % 2:
            raise ValueError(f"panel_size must be even and at least 32 x 32 pixels, got {self.panel_size}")
        if self.fps is not None and not self.fps > 0:
            raise ValueError(f"fps must be positive, got {self.fps}")
        if not self.distance > 0:
            raise ValueError(f"distance must be positive, got {self.distance}")


class OrbitCamera:
    """Perspective camera looking at ``target`` (3,) from azimuth ``yaw`` / elevation ``pitch`` at ``distance``."""

    def __init__(self, target: np.ndarray, yaw: float, pitch: float, distance: float, focal_px: float,
                 size: tuple[int, int]):
        cp, sp = math.cos(pitch), math.sin(pitch)
        self.target = np.asarray(target, float)
        self.fwd = np.array([-cp * math.sin(yaw), -sp, -cp * math.cos(yaw)])
        self.eye = np.asarray(target, float) - self.fwd * distance
        right = np.array([-self.fwd[2], 0.0, self.fwd[0]])
        self.right = right / (np.linalg.norm(right) or 1.0)
        self.up = np.cross(self.right, self.fwd)
        self.focal = focal_px
        self.size = size

    def depth(self, points: np.ndarray) -> np.ndarray:
        """Distance (...,) of world points (..., 3) along the viewing direction, metres."""
        return (np.asarray(points, float) - self.eye) @ self.fwd

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (..., 2) of world points (..., 3) and a (...,) mask of points in front of the camera."""
        v = np.asarray(points, float) - self.eye
        z = v @ self.fwd
        x, y = v @ self.right, v @ self.up
        w, h = self.size
        zs = np.where(z > 0.05, z, np.nan)
        uv = np.stack([w / 2 + self.focal * x / zs, h / 2 - self.focal * y / zs], axis=-1)
        return uv, z > 0.05


def _figure_layout(skeleton) -> tuple[list[str], list[int], list[tuple[str, np.ndarray]]]:
    names = list(skeleton.names)
    parents = [j.parent_index for j in skeleton.joints]
    has_child = {j.parent for j in skeleton.joints if j.parent is not None}
    feet = set(skeleton.feet.values())
    extra: list[tuple[str, np.ndarray]] = []
    for j in skeleton.joints:
        if j.name not in has_child and j.name not in feet and j.shapes:
            names.append(f"{j.name}_tip")
            parents.append(j.index)
            extra.append((j.name, np.asarray(j.shapes[0].origin, float)))
    for fp in skeleton.foot_points:
        names.append(fp.name)
        parents.append(skeleton.index(fp.joint))
        extra.append((fp.joint, np.asarray(fp.offset, float)))
    return names, parents, extra


def figure_points(motion: Motion) -> tuple[list[str], list[int], np.ndarray]:
    """The points a stick figure of ``motion`` is drawn with.

    Every joint, then the centre of each leaf link's first collision shape (``neck_tip`` is the head, ``*_wrist_tip``
    the hands), then the heel and toe points of :attr:`Skeleton.foot_points`.

    Returns:
        ``(names (P,), parents (P,) with -1 for the root, positions (T, P, 3) world metres)``.
    """
    names, parents, extra = _figure_layout(motion.skeleton)
    fk = motion.kinematics
    pos = np.concatenate([fk.positions] + [fk.transform_points(joint, off[None]) for joint, off in extra], axis=1)
    return names, parents, pos


def _bones(parents) -> list[tuple[int, int]]:
    return [(i, p) for i, p in enumerate(parents) if p >= 0]


def render_panel(image: np.ndarray, positions: np.ndarray, bones, camera: OrbitCamera, color, ground_height: float,
                 label: str, head: tuple[int, ...] = ()) -> np.ndarray:
    """Draw one stick-figure pose ``positions`` (P, 3) on ``image`` (H, W, 3) uint8 (modified and returned).

    ``bones`` are (child, parent) index pairs; points in ``head`` are drawn as a head-sized disc."""
    import cv2

    h, w = image.shape[:2]
    # ground grid around the followed point
    cx, cz = camera.target[0], camera.target[2]
    step, half = 0.5, 4.0
    gx, gz = round(cx / step) * step, round(cz / step) * step
    ticks = np.arange(-half, half + 1e-9, step)
    for tk in ticks:
        for a, b in (((gx + tk, gz - half), (gx + tk, gz + half)), ((gx - half, gz + tk), (gx + half, gz + tk))):
            seg = np.array([[a[0], ground_height, a[1]], [b[0], ground_height, b[1]]])
            _line(image, camera, seg, _GRID, 1)
    uv, ok = camera.project(positions)
    for i, p in bones:
        if ok[i] and ok[p]:
            cv2.line(image, _pt(uv[i]), _pt(uv[p]), color, 3, cv2.LINE_AA)
    for i in range(len(positions)):
        if ok[i]:
            r = 4 if i not in head else max(4, int(round(0.09 * camera.focal / max(float(camera.depth(positions[i])),
                                                                                     0.1))))
            cv2.circle(image, _pt(uv[i]), r, color, -1, cv2.LINE_AA)
    cv2.putText(image, label, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.65, (40, 40, 40), 1, cv2.LINE_AA)
    return image


def _pt(uv) -> tuple[int, int]:
    return int(round(float(np.clip(uv[0], -1e4, 1e4)))), int(round(float(np.clip(uv[1], -1e4, 1e4))))


def _line(image, camera: OrbitCamera, seg: np.ndarray, color, thickness: int) -> None:
    import cv2

    uv, ok = camera.project(seg)
    if ok.all():
        cv2.line(image, _pt(uv[0]), _pt(uv[1]), color, thickness, cv2.LINE_AA)


def _source_panel(frame: np.ndarray | None, size: tuple[int, int], observed: np.ndarray | None,
                  projected: np.ndarray | None, bones) -> np.ndarray:
    """The source frame scaled into ``size`` with observed keypoints (rings) and projected joints (lines)."""
    import cv2

    w, h = size
    panel = np.full((h, w, 3), 32, np.uint8)
    if frame is None:
        cv2.putText(panel, "no source frame", (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (220, 220, 220), 1)
        return panel
    fh, fw = frame.shape[:2]
    s = min(w / fw, h / fh)
    nw, nh = max(1, int(round(fw * s))), max(1, int(round(fh * s)))
    ox, oy = (w - nw) // 2, (h - nh) // 2
    panel[oy:oy + nh, ox:ox + nw] = cv2.resize(frame, (nw, nh), interpolation=cv2.INTER_AREA)

    def to_panel(uv):
        return uv * s + np.array([ox, oy])

    if projected is not None:
        p = to_panel(projected)
        for i, j in bones:
            if np.all(np.isfinite(p[[i, j]])):
                cv2.line(panel, _pt(p[i]), _pt(p[j]), _AFTER, 2, cv2.LINE_AA)
    if observed is not None:
        for q in to_panel(observed):
            if np.all(np.isfinite(q)):
                cv2.circle(panel, _pt(q), 5, _OBSERVED, 2, cv2.LINE_AA)
    cv2.putText(panel, "source + keypoints", (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (240, 240, 240), 1,
                cv2.LINE_AA)
    return panel


def _open_source(source_video: str | Path | None, before: Motion, after: Motion | None):
    """``(capture, observed keypoints (T, K, 2) or None, camera, source fps)`` of the source video, all ``None``
    without one. Raises ``FileNotFoundError`` for a missing or unreadable video, ``ValueError`` without a camera."""
    import cv2

    if source_video is None:
        return None, None, None, None
    src = Path(source_video)
    if not src.is_file():
        raise FileNotFoundError(f"{src}: no such video file")
    cap = cv2.VideoCapture(str(src))
    if not cap.isOpened():
        raise FileNotFoundError(f"{src}: OpenCV cannot read this video")
    src_fps = cap.get(cv2.CAP_PROP_FPS) or before.fps
    ref = after if after is not None else before
    camera = ref.observations.camera or before.observations.camera
    if camera is None:
        cap.release()
        raise ValueError(f"{src}: the motion has no camera (observations.camera), so its joints cannot be "
                         "reprojected onto the source video")
    observed = None
    kp = ref.observations.keypoints2d or before.observations.keypoints2d
    if kp:
        observed = np.full((before.n_frames, len(kp), 2), np.nan)
        for k, arr in enumerate(kp.values()):
            observed[:, k] = np.asarray(arr)[: before.n_frames]
    return cap, observed, camera, src_fps


def write_video(before: Motion, after: Motion | None, path: str | Path, *, source_video: str | Path | None = None,
                config: VideoConfig = VideoConfig(), show_progress: bool = True,
                labels: tuple[str, str] = ("before", "after")) -> Path:
    """Render the before / after skeletons side by side (and the source video with keypoints) to ``path``.

    Args:
        before, after: motions with the same frames (``after`` may be ``None``: only "before" is drawn).
        path: output ``.webm`` (VP8, plays in browsers), ``.mp4`` (mp4v) or ``.avi`` (MJPG); written atomically.
        source_video: the video the motion was estimated from; needs ``after.observations.camera`` (or the
            input's) to reproject the joints, and draws ``observations.keypoints2d`` where present.
        config: :class:`VideoConfig`.
        show_progress: a progress bar on a terminal.
        labels: the captions of the before and after panels.

    Raises ``ValueError`` for an unknown extension, mismatched motions or a source video without a camera, and
    ``FileNotFoundError`` when the source video is missing or unreadable.
    """
    import cv2

    from .fileio import check_output_path
    from .progress import Progress

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in CODECS:
        raise ValueError(f"{path}: unsupported video extension {ext!r}; use one of {', '.join(CODECS)}")
    if after is not None and (after.n_frames != before.n_frames or after.skeleton != before.skeleton):
        raise ValueError(f"before has {before.n_frames} frames, after {after.n_frames}: they must match")
    inputs = [m.metadata.get("source") for m in (before, after) if m is not None] + [source_video]
    check_output_path(path, inputs)

    cap, observed, camera, src_fps = _open_source(source_video, before, after)
    pw, ph = config.panel_size
    n_panels = 2 + (cap is not None) - (after is None)
    fps = config.fps or before.fps
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=ext, dir=path.parent)
    os.close(fd)
    writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*CODECS[ext]), fps, (pw * n_panels, ph))
    if not writer.isOpened():
        os.unlink(tmp)
        raise RuntimeError(f"{path}: OpenCV could not open a {CODECS[ext]} writer")
    names, parents, pos_b = figure_points(before)
    bones = _bones(parents)
    head = tuple(i for i, n in enumerate(names) if n == "neck_tip")
    pos_a = figure_points(after)[2] if after is not None else None
    follow = (pos_a if pos_a is not None else pos_b)[:, 0]
    ground = float(np.min(before.kinematics.foot_points[..., 1])) if after is None else \
        float(np.quantile(after.kinematics.foot_points[..., 1], 0.02))
    projected = camera.project(np.asarray(pos_a if pos_a is not None else pos_b)) if camera is not None else None
    try:
        with Progress(before.n_frames, "rendering video", force=False) as bar:
            last_src, src_index = None, -1
            for t in range(before.n_frames):
                target = np.array([follow[t, 0], ground + 0.8, follow[t, 2]])
                cam = OrbitCamera(target, config.yaw, config.pitch, config.distance, config.focal * ph, (pw, ph))
                panels = []
                if cap is not None:
                    want = int(round(t / before.fps * src_fps))
                    while src_index < want:
                        ok, fr = cap.read()
                        if not ok:
                            break
                        last_src, src_index = fr, src_index + 1
                    panels.append(_source_panel(last_src, (pw, ph), None if observed is None else observed[t],
                                                projected[t], bones))
                panels.append(render_panel(np.full((ph, pw, 3), 250, np.uint8), pos_b[t], bones, cam, _BEFORE,
                                           ground, labels[0], head))
                if pos_a is not None:
                    panels.append(render_panel(np.full((ph, pw, 3), 250, np.uint8), pos_a[t], bones, cam, _AFTER,
                                               ground, labels[1], head))
                writer.write(np.ascontiguousarray(np.concatenate(panels, axis=1)))
                if show_progress:
                    bar.advance(1)
        writer.release()
        if cap is not None:
            cap.release()
        if os.path.getsize(tmp) == 0:
            raise RuntimeError(f"{path}: OpenCV wrote an empty video")
        os.replace(tmp, path)
    except BaseException:
        writer.release()
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
