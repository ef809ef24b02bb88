"""Physical-quality metrics that need no ground truth: jitter, foot skating (labelled and label-free), penetration,
bone lengths, joint limits and angular speeds (definitions: :mod:`motionfix.metrics`, which re-exports every name
here and combines them in :func:`motionfix.metrics.evaluate`).

Positions are the humanoid's keypoints (:func:`keypoints`), metres; velocities and jerks come from
:mod:`motionfix.derivatives`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from . import derivatives
from . import rotations as rot
from .conventions import HORIZONTAL_AXES
from .motion import Motion

__all__ = [
    "Jitter", "FootSkating", "Penetration", "BoneLengths", "JointLimits", "jitter", "foot_skating",
    "foot_skating_label_free", "penetration", "lowest_signed_distances", "bone_length_variation", "point_bone_lengths",
    "joint_limit_violations", "angular_speeds", "angular_velocity_histograms", "keypoints", "SKATING_THRESHOLD_M",
    "PENETRATION_THRESHOLD_M", "LABEL_FREE_SKATING_HEIGHT_M",
]

#: Sliding speed above which a contact frame counts as skating, metres per frame (2.5 mm).
SKATING_THRESHOLD_M: float = 0.0025
#: Depth below which a frame counts as penetrating, metres (1 cm).
PENETRATION_THRESHOLD_M: float = 0.01
#: Height above the ground below which a foot point counts as on the ground for the label-free skating metric, m.
LABEL_FREE_SKATING_HEIGHT_M: float = 0.025


def keypoints(motion: Motion) -> np.ndarray:
    """(T, J + P, 3) the points position metrics compare, metres: every joint (link frame origin) in skeleton order,
    then the heel and toe points of :attr:`Skeleton.foot_points` (so that foot orientation counts too)."""
    fk = motion.kinematics
    return np.concatenate([np.asarray(fk.positions), np.asarray(fk.foot_points)], axis=1)


def _positions(x) -> np.ndarray:
    """(T, K, 3) keypoints of a Motion (:func:`keypoints`), or the array itself."""
    if isinstance(x, Motion):
        return keypoints(x)
    a = np.asarray(x, float)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise ValueError(f"positions must have shape (T, K, 3), got {a.shape}")
    return a


# ---- no-ground-truth metrics --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Jitter:
    """Jerk of joint positions.

    Attributes:
        mean_m_per_s3: mean norm over frames and joints, m/s^3.
        per_joint_m_per_s3: (J,) mean over frames.
    """

    mean_m_per_s3: float
    per_joint_m_per_s3: np.ndarray


def jitter(motion: Motion, method: str = derivatives.DEFAULT_METHOD) -> Jitter:
    """Mean jerk norm of world keypoint positions (:func:`keypoints`), m/s^3 (WHAM reports this divided by 10)."""
    p = _positions(motion)
    if p.shape[0] < 4:
        return Jitter(0.0, np.zeros(p.shape[1]))
    j = np.linalg.norm(derivatives.jerk(p, motion.dt, method), axis=-1)
    return Jitter(float(j.mean()), j.mean(axis=0))


@dataclass(frozen=True, eq=False)
class FootSkating:
    """Horizontal sliding of foot points while in contact.

    Attributes:
        mean_mm_per_frame: mean displacement per frame over contact point-frames, mm/frame (0 without contacts).
        share_above_threshold: share of contact point-frames sliding more than ``threshold_mm`` per frame.
        per_point_mm_per_frame: foot point name -> mean over its contact frames (NaN if never in contact).
        contact_frames: number of contact point-frames.
        threshold_mm: the threshold, mm/frame.
    """

    mean_mm_per_frame: float
    share_above_threshold: float
    per_point_mm_per_frame: Mapping[str, float]
    contact_frames: int
    threshold_mm: float


def foot_skating(motion: Motion, contacts, *, threshold_m: float = SKATING_THRESHOLD_M, ground=None) -> FootSkating:
    """Horizontal displacement of heel/toe points per frame on the frames they are in contact.

    Args:
        motion: the motion.
        contacts: :class:`~motionfix.contacts.ContactSchedule` or (T, P) bool mask over :attr:`Skeleton.foot_points`.
        threshold_m: sliding per frame above which a contact frame counts as skating, metres (2.5 mm).
        ground: optional :class:`~motionfix.ground.Ground`; displacement is measured in its tangent plane (default:
            the horizontal x-z plane).
    """
    names = [fp.name for fp in motion.skeleton.foot_points]
    mask = np.asarray(getattr(contacts, "mask", contacts), dtype=bool)
    pts = np.asarray(motion.kinematics.foot_points)  # (T, P, 3)
    if mask.shape != pts.shape[:2]:
        raise ValueError(f"contact mask must have shape {pts.shape[:2]} (frames, foot points), got {mask.shape}")
    if pts.shape[0] < 2:
        disp = np.zeros(pts.shape)
    else:
        disp = derivatives.velocity(pts, 1.0)  # metres per frame
    if ground is None:
        tangential = disp[..., list(HORIZONTAL_AXES)]
    else:
        n = np.asarray(ground.normal(pts[..., [0, 2]]))
        tangential = disp - np.sum(disp * n, axis=-1, keepdims=True) * n
    slide = np.linalg.norm(tangential, axis=-1)  # (T, P) m/frame
    k = int(mask.sum())
    per_point = {name: float(slide[mask[:, i], i].mean() * 1000.0) if mask[:, i].any() else float("nan")
                 for i, name in enumerate(names)}
    if k == 0:
        return FootSkating(0.0, 0.0, per_point, 0, threshold_m * 1000.0)
    s = slide[mask]
    return FootSkating(float(s.mean() * 1000.0), float(np.mean(s > threshold_m)), per_point, k, threshold_m * 1000.0)


def foot_skating_label_free(motion: Motion, ground=None, *, height_m: float = LABEL_FREE_SKATING_HEIGHT_M,
                            threshold_m: float = SKATING_THRESHOLD_M) -> FootSkating:
    """Skating without contact labels: wherever a heel or toe point is below ``height_m`` (2.5 cm) above ``ground``
    (default level ``y = 0``) in two consecutive frames ``t`` and ``t + 1``, the horizontal (ground-tangent)
    displacement of that point from ``t`` to ``t + 1``; the mean over all such pairs, mm/frame.

    The definition is issue 26's. Of the peers' definitions in ``shared/notes/field-notes.md`` ("Metric definitions
    peers use"), the closest is WHAM's foot sliding, "per-frame displacement of foot points on frames where ground
    truth moves < 1 cm/frame": the same per-frame displacement, but gated by the ground truth's speed, which a real
    estimate does not have; HuMoR thresholds toe height too, but for penetration frequency (0/3/6/9/12/15 cm), not
    sliding. Here the gate is the scored motion's own foot height (below 2.5 cm in both frames), so no contact label
    and no ground truth enters; a swing foot skimming the floor counts as well (the shipped walk's mocap scores
    about 10 mm/frame), so the value compares motions of one clip and is not thresholded in the verdict.

    The displacement between the two frames is the definition of the metric, not an estimate of a velocity, so it
    is the plain difference of the two frames rather than a :mod:`motionfix.derivatives` derivative.

    Returns a :class:`FootSkating` whose ``contact_frames`` counts the point-frame *pairs* scored (0: the feet never
    stay below ``height_m`` for two frames; the mean is then 0) and ``share_above_threshold`` the share of them
    sliding more than ``threshold_m`` per frame.
    """
    names = [fp.name for fp in motion.skeleton.foot_points]
    pts = np.asarray(motion.kinematics.foot_points)  # (T, P, 3)
    if ground is None:
        from .ground import PlaneGround

        ground = PlaneGround.flat(0.0)
    height = np.asarray(ground.signed_distance(pts.reshape(-1, 3))).reshape(pts.shape[:2])
    low = height < height_m
    if pts.shape[0] < 2:
        return FootSkating(0.0, 0.0, {n: float("nan") for n in names}, 0, threshold_m * 1000.0)
    pair = low[1:] & low[:-1]  # (T - 1, P)
    step = pts[1:] - pts[:-1]  # displacement from frame t to t + 1, m
    if getattr(ground, "is_level", False):
        tangential = step[..., list(HORIZONTAL_AXES)]
    else:
        n = np.asarray(ground.normal(pts[:-1, :, [0, 2]]))
        tangential = step - np.sum(step * n, axis=-1, keepdims=True) * n
    slide = np.linalg.norm(tangential, axis=-1)
    per_point = {name: float(slide[pair[:, i], i].mean() * 1000.0) if pair[:, i].any() else float("nan")
                 for i, name in enumerate(names)}
    k = int(pair.sum())
    if k == 0:
        return FootSkating(0.0, 0.0, per_point, 0, threshold_m * 1000.0)
    s = slide[pair]
    return FootSkating(float(s.mean() * 1000.0), float(np.mean(s > threshold_m)), per_point, k, threshold_m * 1000.0)


@dataclass(frozen=True, eq=False)
class Penetration:
    """Depth of the body below the ground.

    Attributes:
        mean_mm: mean over frames of the lowest point's depth (0 when above ground), mm.
        max_mm: largest depth, mm.
        share_deeper: share of frames deeper than ``threshold_mm``.
        per_frame_mm: (T,) depth per frame, mm (>= 0).
        lowest_link: (T,) name of the lowest link per frame.
        threshold_mm: the threshold, mm.
    """

    mean_mm: float
    max_mm: float
    share_deeper: float
    per_frame_mm: np.ndarray
    lowest_link: tuple[str, ...]
    threshold_mm: float


def lowest_signed_distances(motion: Motion, ground=None) -> np.ndarray:
    """(T, J) smallest signed distance to the ground of each link's collision geometry, metres (+inf for links
    without shapes). Exact for planes (the support point of each primitive along the ground normal)."""
    sk = motion.skeleton
    fk = motion.kinematics
    n_frames = motion.n_frames
    if ground is None:
        return np.asarray(fk.lowest_points)
    out = np.full((n_frames, len(sk.joints)), np.inf)
    for j in sk.joints:
        r_link = np.asarray(fk.rotations[:, j.index])
        for s in j.shapes:
            centre = np.asarray(fk.positions[:, j.index]) + r_link @ s.origin  # (T, 3)
            normal = np.asarray(ground.normal(centre[:, [0, 2]]))  # (T, 3)
            r_shape = r_link @ rot.to_matrix(s.rotation)  # (T, 3, 3)
            along = np.einsum("tij,ti->tj", r_shape, normal)  # shape axes projected on the normal, (T, 3)
            if s.kind == "sphere":
                reach = np.full(n_frames, s.radius)
            elif s.kind == "capsule":
                reach = 0.5 * s.length * np.abs(along[:, 2]) + s.radius
            else:
                reach = np.abs(along) @ (0.5 * np.asarray(s.size))
            d = np.asarray(ground.signed_distance(centre)) - reach
            out[:, j.index] = np.minimum(out[:, j.index], d)
    return out


def penetration(motion: Motion, ground=None, *, threshold_m: float = PENETRATION_THRESHOLD_M) -> Penetration:
    """Depth below ``ground`` (default level ``y = 0``) of the lowest point of any link, per frame."""
    low = lowest_signed_distances(motion, ground)
    idx = np.argmin(low, axis=1)
    lowest = low[np.arange(len(low)), idx]
    depth = np.maximum(-lowest, 0.0)
    names = tuple(motion.skeleton.names[i] for i in idx)
    return Penetration(float(depth.mean() * 1000.0), float(depth.max() * 1000.0),
                       float(np.mean(depth > threshold_m)), depth * 1000.0, names, threshold_m * 1000.0)


@dataclass(frozen=True, eq=False)
class BoneLengths:
    """Variation of bone lengths over time.

    Attributes:
        mean_std_mm: mean over bones of the std of the length, mm.
        std_mm: bone ``"parent-child"`` -> std, mm.
        mean_length_m: bone -> mean length, m.
        source: ``"observations"`` (the motion's 3D points) or ``"kinematics"``.
    """

    mean_std_mm: float
    std_mm: Mapping[str, float]
    mean_length_m: Mapping[str, float]
    source: str


def bone_length_variation(motion: Motion) -> BoneLengths:
    """Std over time of parent-child distances: of the motion's observed 3D joint positions where it has them
    (position inputs such as VideoPose3D), else of its forward kinematics (constant for a rotation-driven humanoid)."""
    obs = motion.observations.points3d
    sk = motion.skeleton
    bones = [(sk.joints[j.parent_index].name, j.name) for j in sk.joints[1:]]
    if obs:
        return point_bone_lengths(obs, [(a, b) for a, b in bones if a in obs and b in obs], "observations")
    fk = motion.kinematics
    return point_bone_lengths({n: fk.position(n) for n in sk.names}, bones, "kinematics")


def point_bone_lengths(points: Mapping[str, np.ndarray], bones, source: str = "points") -> BoneLengths:
    """Bone-length variation of named point tracks (any position input, e.g. an estimator's 17 joints).

    Args:
        points: name -> (T, 3) positions, metres (NaN frames are skipped).
        bones: ``(parent_name, child_name)`` pairs.
        source: label stored in the result.
    """
    std, mean = {}, {}
    for a, b in bones:
        if a not in points or b not in points:
            raise KeyError(f"bone {a}-{b}: no point track named {a if a not in points else b!r}")
        length = np.linalg.norm(np.asarray(points[b], float) - np.asarray(points[a], float), axis=-1)
        length = length[np.isfinite(length)]
        if length.size == 0:
            continue
        std[f"{a}-{b}"] = float(length.std() * 1000.0)
        mean[f"{a}-{b}"] = float(length.mean())
    return BoneLengths(float(np.mean(list(std.values()))) if std else 0.0, std, mean, source)


@dataclass(frozen=True, eq=False)
class JointLimits:
    """Revolute joint angles beyond their URDF limits.

    Attributes:
        mean_excess_rad: mean excess over all revolute joint-frames, rad (0 inside the limits).
        share: share of revolute joint-frames outside the limits.
        max_excess_rad: joint name -> largest excess, rad.
    """

    mean_excess_rad: float
    share: float
    max_excess_rad: Mapping[str, float]


def joint_limit_violations(motion: Motion) -> JointLimits:
    """Excess of every limited revolute joint's angle beyond ``Joint.limits``."""
    excess, worst = [], {}
    for j in motion.skeleton.movable:
        if j.limits is None:
            continue
        a = np.asarray(motion.joint_rotations[j.name])
        lo, hi = j.limits
        e = np.maximum(lo - a, 0.0) + np.maximum(a - hi, 0.0)
        excess.append(e)
        worst[j.name] = float(e.max())
    if not excess:
        return JointLimits(0.0, 0.0, {})
    e = np.stack(excess)
    return JointLimits(float(e.mean()), float(np.mean(e > 0)), worst)


def angular_speeds(motion: Motion, method: str = derivatives.DEFAULT_METHOD) -> dict[str, np.ndarray]:
    """Joint name -> (T,) angular speed, rad/s: the root's world angular velocity norm, each spherical joint's local
    (relative to its parent) angular velocity norm, each revolute joint's ``|d angle / dt|``."""
    dt = motion.dt
    out = {motion.skeleton.root.name: np.linalg.norm(
        derivatives.angular_velocity(motion.root_rotation, dt, "world", method), axis=-1)}
    for j in motion.skeleton.movable:
        v = np.asarray(motion.joint_rotations[j.name])
        if v.ndim == 2:
            out[j.name] = np.linalg.norm(derivatives.angular_velocity(v, dt, "body", method), axis=-1)
        else:
            out[j.name] = np.abs(derivatives.velocity(v, dt, method))
    return out


def angular_velocity_histograms(motion: Motion, bins=None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per-joint histograms of angular speed (rad/s), as the seed paper's Fig. 10 compares them.

    Args:
        motion: the motion (at least 2 frames).
        bins: bin edges (rad/s) or a number of bins; default 40 bins over [0, 20] rad/s. Speeds above the last edge
            are counted in the last bin.

    Returns:
        joint name -> ``(counts (B,) int, edges (B + 1,) rad/s)``.
    """
    edges = np.linspace(0.0, 20.0, 41) if bins is None else bins
    out = {}
    speeds = angular_speeds(motion) if motion.n_frames >= 2 else {}
    if isinstance(edges, (int, np.integer)):
        top = max([float(s.max()) for s in speeds.values()] + [1e-9])
        edges = np.linspace(0.0, top, int(edges) + 1)
    edges = np.asarray(edges, float)
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"bins must be increasing edges (at least 2) or a positive count, got {bins!r}")
    for name, s in speeds.items():
        counts, _ = np.histogram(np.clip(s, edges[0], edges[-1]), bins=edges)
        out[name] = (counts, edges)
    return out
