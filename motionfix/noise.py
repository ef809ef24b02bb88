"""A seeded corruption of clean mocap shaped like monocular 3D pose estimates (VIBE, WHAM, VideoPose3D output).

:func:`corrupt` adds, in this order (every amplitude is multiplied by ``level``, every event rate too):

1. **Joint-rotation noise** on every movable joint, in the joint's tangent space (``q * exp(delta)``; revolute joints
   get ``angle + delta``): a *correlated* part (Gaussian-smoothed white noise with time scale
   ``rotation_correlation_s``, std ``rotation_correlated_rad``) and a *white* part (std ``rotation_white_rad`` per
   frame). The root orientation gets the same two kinds with its own amplitudes.
2. **Flipped or wildly wrong limbs**: events at ``limb_event_rate_hz`` (Poisson), each lasting
   ``limb_event_frames`` frames: half of them swap a left/right leg or arm chain (the classic monocular left/right
   confusion), the other half rotate one limb joint by a random angle in ``wild_angle_rad`` about a random axis.
3. **Root translation without a reliable world frame**: white root jitter (``root_jitter_m`` per axis per frame), a
   slow drift along a random horizontal camera depth axis (``depth_drift_m``, time scale ``depth_drift_s``), a global
   scale error of the trajectory (``translation_scale_error``), a slow horizontal wobble that makes planted feet
   skate (``foot_skate_m``, time scale ``foot_skate_s``), and the whole body sunk or floating by a constant height
   drawn uniformly in ``[-sink_m, sink_m]``.
4. **Dropped frames**: runs of ``dropped_frames`` frames at ``drop_rate_hz``, whose poses are re-interpolated from
   the neighbouring kept frames (slerp) and whose confidence is set to 0, as a reader marks interpolated gaps.

Calibration (``level=1``): the defaults were tuned so that, over the 15 clips shipped with PyBullet resampled to
30 fps and seeds 0-2, the corrupted clips score **MPJPE about 90 mm** (root-aligned) and **acceleration error about
27 mm/frame^2**, the errors VIBE reports on 3DPW (93.6 mm, 28.0 mm/frame^2 in its paper's "no 3DPW training" row
and about 90/27 in later reproductions). The bench prints the achieved values as its ``identity`` row. Time scales
are in seconds and the white-noise amplitudes are per frame, so the per-frame acceleration error (mm/frame^2) stays
calibrated at any frame rate; the bench resamples every clip to 30 fps before corrupting it, which is the rate the
published numbers refer to.

The result is deterministic for a given ``(motion, seed, level, config)``; what was done is recorded in
``metadata["noise"]`` (seed, level, events, dropped frames).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from . import rotations as rot
from .motion import Motion

__all__ = ["NoiseConfig", "corrupt", "LIMB_CHAINS", "CALIBRATION"]

#: Left/right joint chains that monocular estimators confuse (names, matched by side).
LIMB_CHAINS: tuple[tuple[str, ...], ...] = (("hip", "knee", "ankle"), ("shoulder", "elbow"))

#: What the defaults were calibrated to (``level=1``, clips at 30 fps): metric name -> target value.
CALIBRATION: dict[str, float] = {"mpjpe_mm": 90.0, "accel_error_mm_per_frame2": 27.0}


@dataclass(frozen=True)
class NoiseConfig:
    """Amplitudes of :func:`corrupt` at ``level=1`` (radians, metres, seconds, Hz; see the module docstring)."""

    rotation_correlated_rad: float = 0.115
    rotation_correlation_s: float = 0.3
    rotation_white_rad: float = 0.0158
    root_rotation_correlated_rad: float = 0.05
    root_rotation_white_rad: float = 0.006
    root_jitter_m: float = 0.008
    depth_drift_m: float = 0.25
    depth_drift_s: float = 1.5
    translation_scale_error: float = 0.1
    foot_skate_m: float = 0.03
    foot_skate_s: float = 0.5
    sink_m: float = 0.04
    limb_event_rate_hz: float = 0.15
    limb_event_frames: tuple[int, int] = (3, 12)
    wild_angle_rad: tuple[float, float] = (0.8, 2.0)
    drop_rate_hz: float = 0.15
    dropped_frames: tuple[int, int] = (2, 8)

    def __post_init__(self):
        for k, v in asdict(self).items():
            vals = v if isinstance(v, tuple) else (v,)
            if any(not np.isfinite(x) or x < 0 for x in vals):
                raise ValueError(f"NoiseConfig.{k} must be finite and non-negative, got {v}")
        for k in ("limb_event_frames", "dropped_frames", "wild_angle_rad"):
            lo, hi = getattr(self, k)
            if lo > hi:
                raise ValueError(f"NoiseConfig.{k}: lower bound {lo} above upper bound {hi}")


def _correlated(rng: np.random.Generator, n: int, dims: tuple[int, ...], scale_frames: float) -> np.ndarray:
    """(n, *dims) zero-mean noise of unit std per sample, smoothed by a Gaussian kernel of ``scale_frames`` frames."""
    white = rng.standard_normal((n,) + dims)
    if scale_frames < 0.5:
        return white
    from scipy.ndimage import gaussian_filter1d

    radius = int(np.ceil(4 * scale_frames))
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / scale_frames) ** 2)
    kernel /= kernel.sum()
    smooth = gaussian_filter1d(white, scale_frames, axis=0, mode="reflect", truncate=4.0)
    return smooth / np.sqrt(np.sum(kernel ** 2))


def _events(rng: np.random.Generator, n: int, fps: float, rate_hz: float, length: tuple[int, int]
            ) -> list[tuple[int, int]]:
    """Poisson-many (start, stop) frame runs of random length, within the clip."""
    k = rng.poisson(rate_hz * n / fps) if rate_hz > 0 else 0
    out = []
    for _ in range(int(k)):
        ln = int(rng.integers(length[0], length[1] + 1))
        if ln <= 0 or n < 3:
            continue
        ln = min(ln, max(1, n // 4))
        start = int(rng.integers(0, max(1, n - ln)))
        out.append((start, start + ln))
    return out


def corrupt(motion: Motion, seed: int = 0, level: float = 1.0, config: NoiseConfig = NoiseConfig()) -> Motion:
    """``motion`` corrupted like a monocular estimate (see the module docstring for the model and its calibration).

    Args:
        motion: clean motion (any fps; calibrated at 30 fps).
        seed: random seed (the result is a pure function of the inputs).
        level: multiplies every amplitude and event rate (0 returns the motion's poses unchanged).
        config: amplitudes at ``level=1``.

    Returns:
        A new :class:`Motion` with ``confidence`` 0 on dropped frames and ``metadata["noise"]`` describing what was
        done.
    """
    level = float(level)
    if not np.isfinite(level) or level < 0:
        raise ValueError(f"noise level must be finite and >= 0, got {level}")
    rng = np.random.default_rng(seed)
    n, fps = motion.n_frames, motion.fps
    sk = motion.skeleton
    corr_frames = config.rotation_correlation_s * fps

    # 1. joint rotation noise in the tangent space
    joints = {}
    for j in sk.movable:
        v = np.asarray(motion.joint_rotations[j.name])
        dims = (3,) if v.ndim == 2 else ()
        delta = level * (config.rotation_correlated_rad * _correlated(rng, n, dims, corr_frames)
                         + config.rotation_white_rad * rng.standard_normal((n,) + dims))
        joints[j.name] = rot.multiply(v, rot.from_rotvec(delta)) if v.ndim == 2 else v + delta
    delta = level * (config.root_rotation_correlated_rad * _correlated(rng, n, (3,), corr_frames)
                     + config.root_rotation_white_rad * rng.standard_normal((n, 3)))
    root_rot = rot.multiply(motion.root_rotation, rot.from_rotvec(delta))

    # 2. flipped / wild limbs
    events = []
    for start, stop in _events(rng, n, fps, config.limb_event_rate_hz * level, config.limb_event_frames):
        if rng.random() < 0.5:
            chain = LIMB_CHAINS[int(rng.integers(len(LIMB_CHAINS)))]
            names = [(f"left_{p}", f"right_{p}") for p in chain]
            names = [(a, b) for a, b in names if a in joints and b in joints]
            for a, b in names:
                ja, jb = joints[a].copy(), joints[b].copy()
                ja[start:stop], jb[start:stop] = joints[b][start:stop], joints[a][start:stop]
                joints[a], joints[b] = ja, jb
            events.append({"kind": "swap", "joints": [x for pair in names for x in pair], "frames": [start, stop]})
        else:
            limb = [j.name for j in sk.movable if any(j.name.endswith(p) for c in LIMB_CHAINS for p in c)]
            if not limb:
                continue
            name = limb[int(rng.integers(len(limb)))]
            angle = float(rng.uniform(*config.wild_angle_rad))
            v = joints[name].copy()
            if v.ndim == 2:
                axis = rng.standard_normal(3)
                axis /= np.linalg.norm(axis)
                v[start:stop] = rot.multiply(v[start:stop], rot.from_rotvec(angle * axis))
            else:
                v[start:stop] = v[start:stop] + angle * rng.choice([-1.0, 1.0])
            joints[name] = v
            events.append({"kind": "wild", "joints": [name], "angle_rad": angle, "frames": [start, stop]})

    # 3. root translation: jitter, depth drift, scale error, skating wobble, sink / float
    rp = np.asarray(motion.root_position, float)
    yaw = rng.uniform(0, 2 * np.pi)
    depth_axis = np.array([np.cos(yaw), 0.0, np.sin(yaw)])
    scale = 1.0 + level * config.translation_scale_error * rng.uniform(-1, 1)
    horizontal = rp.copy()
    horizontal[:, 1] = rp[0, 1]
    new_rp = rp + (scale - 1.0) * (horizontal - horizontal[0])
    new_rp = new_rp + level * config.depth_drift_m * _correlated(rng, n, (), config.depth_drift_s * fps)[:, None] \
        * depth_axis
    wobble = level * config.foot_skate_m * _correlated(rng, n, (2,), config.foot_skate_s * fps)
    new_rp[:, 0] += wobble[:, 0]
    new_rp[:, 2] += wobble[:, 1]
    new_rp = new_rp + level * config.root_jitter_m * rng.standard_normal((n, 3))
    sink = level * config.sink_m * rng.uniform(-1, 1)
    new_rp[:, 1] += sink

    conf = np.asarray(motion.confidence, float).copy()
    meta = motion.metadata_dict()
    noisy = motion.replace(root_position=new_rp, root_rotation=root_rot, joint_rotations=joints)

    # 4. dropped frames, re-interpolated from their neighbours
    dropped = np.zeros(n, bool)
    for start, stop in _events(rng, n, fps, config.drop_rate_hz * level, config.dropped_frames):
        dropped[start:stop] = True
    if dropped.all():
        dropped[0] = False
    if dropped.any():
        from .resample import interpolate_frames

        keep = np.flatnonzero(~dropped)
        kept = noisy.replace(root_position=noisy.root_position[keep], root_rotation=noisy.root_rotation[keep],
                             joint_rotations={k: v[keep] for k, v in noisy.joint_rotations.items()},
                             confidence=noisy.confidence[keep], observations=None)
        if len(keep) == 1:
            idx = np.zeros(n, int)
            noisy = kept.replace(root_position=kept.root_position[idx], root_rotation=kept.root_rotation[idx],
                                 joint_rotations={k: v[idx] for k, v in kept.joint_rotations.items()},
                                 confidence=kept.confidence[idx])
        else:
            noisy = interpolate_frames(kept, keep / fps, np.arange(n) / fps, fps)
        conf[dropped] = 0.0

    meta["noise"] = {"model": "motionfix.noise.corrupt", "seed": int(seed), "level": level,
                     "config": asdict(config), "limb_events": events, "sink_m": float(sink),
                     "translation_scale": float(scale), "depth_axis": depth_axis.tolist(),
                     "dropped_frames": np.flatnonzero(dropped).tolist()}
    meta.setdefault("warnings", []).append(f"synthetic noise (seed {seed}, level {level:g}) added to clean motion")
    return noisy.replace(confidence=conf, loop="none", metadata=meta)
