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

A second, independent model, :func:`corrupt_independent` (:class:`IndependentNoiseConfig`), has a different
structure, so that a cleaner tuned against one is also scored on the other (the bench reports both):

1. **Rotation noise split into swing and twist** about each spherical joint's bone axis (the direction to its child
   joint in the joint's frame; the foot's toe for the ankles, up for the neck): per frame white noise plus a
   *strongly correlated* process (white noise through two Ornstein-Uhlenbeck low-passes in cascade, time constant
   ``ou_time_s``, 0.8 s: slowly wandering wrong poses, where the calibrated model smooths with a 0.3 s Gaussian),
   twist with its own, larger amplitude (estimators recover twist worst).
   Hinges and the root orientation get white plus OU noise too.
2. **Root drift**: a Brownian random walk of the root (horizontal and, smaller, vertical: unbounded, growing with
   the square root of time, where the calibrated model's drift is a bounded smoothed wobble), plus white jitter.
3. **Outlier frames**: isolated frames (``outlier_share`` of them, Bernoulli per frame) on which every limb joint
   is rotated by a random rotation and the root displaced: a detector's single-frame failures, *not* marked by the
   confidence (the calibrated model's dropped frames are interpolated and marked).
4. **Sunk root**: the whole body sunk by a constant depth drawn in ``sink_m`` (always down: feet in the floor).

Its amplitudes were chosen, without running any cleaner or filter on it, so that its errors land on the same
published scale as the calibrated model's (VIBE on 3DPW): on the walk, run, jump, kick and dance_a clips at 30 fps,
seeds 0-2, ``level=1`` gives root-aligned MPJPE 91.8 mm, acceleration error 28.7 mm/frame^2, foot skating 25.7
mm/frame on the ground truth's contacts, label-free skating 38.2 mm/frame and penetration 45.4 mm (the calibrated
model on the same clips and seeds: 96.1, 26.6, 23.5, 41.5 and 16.9). No cleaner default was tuned on it; report a
cleaner on both models.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from . import rotations as rot
from .motion import Motion

__all__ = ["NoiseConfig", "corrupt", "LIMB_CHAINS", "CALIBRATION", "IndependentNoiseConfig", "corrupt_independent",
           "NOISE_MODELS", "get_noise_model", "bone_axes"]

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


def _limb_events(rng: np.random.Generator, joints: dict, sk, n: int, fps: float, config: "NoiseConfig",
                 level: float) -> list[dict]:
    """Swap left/right limb chains or turn one limb joint wildly for short events, in ``joints`` (replaced arrays,
    never written in place); the events as records."""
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
    return events


def _drop_frames(rng: np.random.Generator, noisy: Motion, n: int, fps: float, config: "NoiseConfig",
                 level: float) -> tuple[Motion, np.ndarray]:
    """``(motion, dropped (n,) bool)``: short runs of frames dropped and re-interpolated from their neighbours."""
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
    return noisy, dropped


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
    events = _limb_events(rng, joints, sk, n, fps, config, level)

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
    noisy, dropped = _drop_frames(rng, noisy, n, fps, config, level)
    conf[dropped] = 0.0

    meta["noise"] = {"model": "motionfix.noise.corrupt", "seed": int(seed), "level": level,
                     "config": asdict(config), "limb_events": events, "sink_m": float(sink),
                     "translation_scale": float(scale), "depth_axis": depth_axis.tolist(),
                     "dropped_frames": np.flatnonzero(dropped).tolist()}
    meta.setdefault("warnings", []).append(f"synthetic noise (seed {seed}, level {level:g}) added to clean motion")
    return noisy.replace(confidence=conf, loop="none", metadata=meta)


# ---- the second, independent noise model ----------------------------------------------------------------------------
@dataclass(frozen=True)
class IndependentNoiseConfig:
    """Amplitudes of :func:`corrupt_independent` at ``level=1`` (radians, metres, seconds; see the module docstring).

    Attributes:
        swing_white_rad, twist_white_rad: per-frame white noise std of swing (about the two axes across the bone)
            and twist (about the bone axis), rad.
        swing_ou_rad, twist_ou_rad: stationary std of the correlated (Ornstein-Uhlenbeck) swing and twist, rad.
        hinge_white_rad, hinge_ou_rad: the same for knees and elbows, rad.
        root_rotation_white_rad, root_rotation_ou_rad: the same for the root orientation, rad.
        ou_time_s: time constant of every OU process, s.
        root_drift_m: std of the root's Brownian drift after one second (horizontal, per axis), m.
        root_vertical_drift_m: the same vertically, m.
        root_white_m: per-frame white root jitter per axis, m.
        outlier_share: expected share of outlier frames.
        outlier_rad: std per axis of the random rotation of each limb joint on an outlier frame, rad.
        outlier_root_m: std per axis of the root displacement on an outlier frame, m.
        sink_m: (min, max) of the constant sinking depth, m.
    """

    swing_white_rad: float = 0.01
    twist_white_rad: float = 0.015
    swing_ou_rad: float = 0.12
    twist_ou_rad: float = 0.25
    hinge_white_rad: float = 0.01
    hinge_ou_rad: float = 0.10
    root_rotation_white_rad: float = 0.005
    root_rotation_ou_rad: float = 0.04
    ou_time_s: float = 0.8
    root_drift_m: float = 0.06
    root_vertical_drift_m: float = 0.015
    root_white_m: float = 0.006
    outlier_share: float = 0.02
    outlier_rad: float = 0.3
    outlier_root_m: float = 0.04
    sink_m: tuple[float, float] = (0.02, 0.07)

    def __post_init__(self):
        for k, v in asdict(self).items():
            vals = v if isinstance(v, tuple) else (v,)
            if any(not np.isfinite(x) or x < 0 for x in vals):
                raise ValueError(f"IndependentNoiseConfig.{k} must be finite and non-negative, got {v}")
        if self.outlier_share > 1:
            raise ValueError(f"IndependentNoiseConfig.outlier_share must be at most 1, got {self.outlier_share}")
        if self.sink_m[0] > self.sink_m[1]:
            raise ValueError(f"IndependentNoiseConfig.sink_m: lower bound {self.sink_m[0]} above upper bound "
                             f"{self.sink_m[1]}")


def _ou(rng: np.random.Generator, n: int, dims: tuple[int, ...], dt: float, tau: float) -> np.ndarray:
    """(n, *dims) stationary zero-mean noise of unit std: white noise through two first-order (Ornstein-Uhlenbeck)
    low-passes of time constant ``tau`` (s) in cascade, ``y[t] = a y[t-1] + sqrt(1 - a^2) x[t]``, ``a = exp(-dt /
    tau)``, sampled every ``dt`` s. One stage alone is as rough as a random walk from frame to frame (its increments
    grow with sqrt(dt)); the second makes it a slowly wandering, smooth error. The first ``5 tau`` of the process are
    run and dropped (stationary start), and the result is scaled by the cascade's std, sqrt((1 + a^2) / (1 - a^2))."""
    from scipy.signal import lfilter

    if tau <= 0:
        return rng.standard_normal((n,) + dims)
    a = float(np.exp(-dt / tau))
    burn = int(np.ceil(5.0 * tau / dt))
    e = rng.standard_normal((n + burn,) + dims)
    b = [np.sqrt(1.0 - a * a)]
    y = lfilter(b, [1.0, -a], lfilter(b, [1.0, -a], e, axis=0), axis=0)[burn:]
    return y / np.sqrt((1.0 + a * a) / (1.0 - a * a))


def bone_axes(skeleton) -> dict[str, np.ndarray]:
    """Spherical joint name -> (3,) unit bone axis in the joint's frame: towards its first child joint, the ankle's
    towards its toe point, up (+y) where the joint has neither (the neck)."""
    out = {}
    for j in skeleton.movable:
        if j.kind != "spherical":
            continue
        child = next((c for c in skeleton.joints if c.parent_index == j.index), None)
        if child is not None and np.linalg.norm(child.offset) > 1e-9:
            v = np.asarray(child.offset, float)
        else:
            toe = [fp for fp in skeleton.foot_points if fp.joint == j.name and fp.name.endswith("toe")]
            v = np.asarray(toe[0].offset, float) if toe else np.array([0.0, 1.0, 0.0])
        out[j.name] = v / np.linalg.norm(v)
    return out


def _swing_twist_delta(rng, n, axis, dt, tau, level, c: IndependentNoiseConfig) -> np.ndarray:
    """(n, 3) rotation vectors: swing across ``axis`` and twist about it, each white + OU."""
    a = np.asarray(axis, float)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    w = np.cross(a, u)
    swing = level * (c.swing_ou_rad * _ou(rng, n, (2,), dt, tau) + c.swing_white_rad * rng.standard_normal((n, 2)))
    twist = level * (c.twist_ou_rad * _ou(rng, n, (), dt, tau) + c.twist_white_rad * rng.standard_normal(n))
    return swing[:, :1] * u + swing[:, 1:] * w + twist[:, None] * a


def corrupt_independent(motion: Motion, seed: int = 0, level: float = 1.0,
                        config: IndependentNoiseConfig = IndependentNoiseConfig()) -> Motion:
    """``motion`` corrupted by the second, independent noise model (module docstring): swing and twist noise about
    the bone axes (white plus strongly correlated), Brownian root drift, unmarked outlier frames, a sunk root.

    Args:
        motion: clean motion (any fps; time scales in seconds).
        seed: random seed (the result is a pure function of the inputs).
        level: multiplies every amplitude and the outlier share (0 returns the motion's poses unchanged).
        config: amplitudes at ``level=1``.

    Returns:
        A new :class:`Motion` (confidence unchanged: the outliers are not marked) with ``metadata["noise"]``
        describing what was done (model, seed, level, config, outlier frames, sink).
    """
    level = float(level)
    if not np.isfinite(level) or level < 0:
        raise ValueError(f"noise level must be finite and >= 0, got {level}")
    rng = np.random.default_rng(seed)
    n, dt = motion.n_frames, motion.dt
    sk = motion.skeleton
    tau = config.ou_time_s
    axes = bone_axes(sk)

    # 1. swing / twist noise about the bone axes, hinges and root orientation: white + OU
    joints = {}
    for j in sk.movable:
        v = np.asarray(motion.joint_rotations[j.name])
        if v.ndim == 2:
            delta = _swing_twist_delta(rng, n, axes[j.name], dt, tau, level, config)
            joints[j.name] = rot.multiply(v, rot.from_rotvec(delta))
        else:
            joints[j.name] = v + level * (config.hinge_ou_rad * _ou(rng, n, (), dt, tau)
                                          + config.hinge_white_rad * rng.standard_normal(n))
    delta = level * (config.root_rotation_ou_rad * _ou(rng, n, (3,), dt, tau)
                     + config.root_rotation_white_rad * rng.standard_normal((n, 3)))
    root_rot = rot.multiply(motion.root_rotation, rot.from_rotvec(delta))

    # 2. Brownian root drift + white jitter; 4. sunk root
    steps = rng.standard_normal((n, 3)) * np.sqrt(dt) * np.array(
        [config.root_drift_m, config.root_vertical_drift_m, config.root_drift_m])
    drift = np.cumsum(steps, axis=0)
    drift -= drift[0]
    rp = np.asarray(motion.root_position, float) + level * drift \
        + level * config.root_white_m * rng.standard_normal((n, 3))
    lo, hi = config.sink_m
    sink = level * float(rng.uniform(lo, hi))
    rp[:, 1] -= sink

    # 3. outlier frames: every limb joint rotated at random, the root displaced; not marked
    share = min(1.0, level * config.outlier_share)
    outliers = np.flatnonzero(rng.random(n) < share)
    limb = [j.name for j in sk.movable if any(j.name.endswith(p) for c in LIMB_CHAINS for p in c)]
    for t in outliers:
        for name in limb:
            v = joints[name]
            if v.ndim == 2:
                v = v.copy()
                v[t] = rot.multiply(v[t], rot.from_rotvec(level * config.outlier_rad * rng.standard_normal(3)))
            else:
                v = v.copy()
                v[t] = v[t] + level * config.outlier_rad * rng.standard_normal()
            joints[name] = v
        rp[t] += level * config.outlier_root_m * rng.standard_normal(3)

    meta = motion.metadata_dict()
    meta["noise"] = {"model": "motionfix.noise.corrupt_independent", "seed": int(seed), "level": level,
                     "config": asdict(config), "outlier_frames": outliers.tolist(), "sink_m": sink}
    meta.setdefault("warnings", []).append(
        f"synthetic noise (independent model, seed {seed}, level {level:g}) added to clean motion")
    return motion.replace(root_position=rp, root_rotation=root_rot, joint_rotations=joints, loop="none",
                          metadata=meta)


#: Noise model name -> corrupting function ``(motion, seed, level) -> Motion``: the bench corrupts with both.
NOISE_MODELS = {"calibrated": corrupt, "independent": corrupt_independent}


def get_noise_model(name: str):
    """The noise function of :data:`NOISE_MODELS` called ``name``."""
    try:
        return NOISE_MODELS[name]
    except KeyError:
        raise ValueError(f"unknown noise model {name!r}; choose one of {', '.join(NOISE_MODELS)}") from None
