"""Resampling motions in time: linear interpolation of positions and angles, slerp of quaternions."""
from __future__ import annotations

import numpy as np

from . import rotations as rot
from .conventions import HORIZONTAL_AXES
from .motion import Motion

__all__ = ["resample", "interpolate_frames", "tile"]


def _interp_quat(q: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    q = rot.continuous(q)
    i = np.clip(np.searchsorted(src, dst, side="right") - 1, 0, len(src) - 2) if len(src) > 1 else np.zeros(len(dst), int)
    if len(src) == 1:
        return np.repeat(q, len(dst), axis=0)
    t = np.clip((dst - src[i]) / (src[i + 1] - src[i]), 0.0, 1.0)
    return rot.slerp(q[i], q[i + 1], t)


def interpolate_frames(motion: Motion, source_times: np.ndarray, target_times: np.ndarray, fps: float,
                       confidence: np.ndarray | None = None) -> Motion:
    """Sample ``motion`` (whose frame ``k`` lies at ``source_times[k]``, seconds, increasing) at ``target_times``.

    Positions and hinge angles are interpolated linearly, quaternions by slerp; times outside the source span are
    clamped to the ends. ``confidence`` (len(target_times),) replaces the per-frame confidence if given; otherwise it
    is interpolated. Observations are dropped (they belong to the original frames).
    """
    src = np.asarray(source_times, float)
    dst = np.asarray(target_times, float)
    where = f"{motion.metadata.get('source')}: " if motion.metadata.get("source") else ""
    if src.ndim != 1 or len(src) != motion.n_frames:
        raise ValueError(f"{where}source_times must have shape ({motion.n_frames},), got {src.shape}")
    if not np.all(np.isfinite(src)) or np.any(np.diff(src) <= 0):
        i = int(np.flatnonzero(~(np.diff(src) > 0))[0]) + 1 if len(src) > 1 else 0
        raise ValueError(f"{where}source_times must be finite and strictly increasing (frame {i}: "
                         f"{src[i - 1] if i else src[0]!r} then {src[i]!r} s)")
    if dst.ndim != 1 or not np.all(np.isfinite(dst)):
        raise ValueError(f"{where}target_times must be a finite 1-D array")

    def lin(a):
        return np.stack([np.interp(dst, src, a[:, k]) for k in range(a.shape[1])], axis=1)

    joints = {}
    for name, v in motion.joint_rotations.items():
        joints[name] = _interp_quat(v, src, dst) if v.ndim == 2 else np.interp(dst, src, v)
    conf = np.interp(dst, src, motion.confidence) if confidence is None else confidence
    return Motion(motion.skeleton, fps, lin(motion.root_position), _interp_quat(motion.root_rotation, src, dst),
                  joints, loop=motion.loop, confidence=conf, metadata=motion.metadata_dict())


def resample(motion: Motion, fps: float) -> Motion:
    """The motion resampled to ``fps`` frames per second over the same duration (slerp for rotations)."""
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0 or fps > 10000:
        raise ValueError(f"target fps must be in (0, 10000], got {fps}")
    from .limits import check_count

    n = max(1, int(round(motion.duration * fps)) + 1)
    source = motion.metadata.get("source")
    # a rate the caller chose: only the clip's frame limit applies (max_created_frames bounds what a file alone asks)
    check_count(source, "fps", n, "max_frames", f"resampling {motion.n_frames} frames to {fps:g} fps makes {{n}}")
    out = interpolate_frames(motion, motion.times, np.arange(n) / fps, fps)
    return out.with_note("assumptions", f"resampled from {motion.fps:g} to {fps:g} fps")


def tile(motion: Motion, n_frames: int) -> Motion:
    """A looping clip repeated to ``n_frames`` frames, the root carried forward cycle after cycle.

    Frame ``k`` of the result is clip frame ``k mod (T - 1)`` (a looping clip's last frame is the next cycle's first),
    its root shifted horizontally by the clip's root displacement once per completed cycle. Observations are dropped
    and the loop mode becomes ``"none"``.
    """
    if motion.n_frames < 2:
        raise ValueError("tiling needs a clip of at least 2 frames")
    if n_frames < 1:
        raise ValueError(f"n_frames must be positive, got {n_frames}")
    cycle = motion.n_frames - 1
    idx = np.arange(int(n_frames))
    src, reps = idx % cycle, idx // cycle
    hz = list(HORIZONTAL_AXES)
    shift = np.zeros(3)
    shift[hz] = motion.root_position[-1, hz] - motion.root_position[0, hz]
    return motion.replace(root_position=motion.root_position[src] + reps[:, None] * shift,
                          root_rotation=motion.root_rotation[src],
                          joint_rotations={name: v[src] for name, v in motion.joint_rotations.items()},
                          confidence=motion.confidence[src], observations=None, loop="none")
