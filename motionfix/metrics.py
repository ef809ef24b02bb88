"""Motion quality metrics: pure functions that return their decomposed terms, and :func:`evaluate`.

Every metric states its unit in its name (``_mm``, ``_mm_per_frame2``, ``_m_per_s3``, ``_share`` = fraction in [0, 1],
``_bw`` = share of body weight). Positions are the humanoid's keypoints (:func:`keypoints`: the 15 joint positions and
the 4 heel/toe points, from forward kinematics), in metres internally and reported in millimetres where the name says
so. All velocities, accelerations and jerks come from :mod:`motionfix.derivatives` (default: second-order finite differences; in the interior of the clip
they equal the plain central differences the literature uses).

With ground truth (same skeleton, frame count and fps):

* ``mpjpe_mm``: mean per-keypoint position error after aligning the roots (pelvis) frame by frame, mm (VIBE/3DPW).
* ``pa_mpjpe_mm``: the same after a per-frame similarity (Procrustes: scale, rotation, translation) alignment, mm.
* ``mpjpe_world_mm``: without any alignment (world positions), mm.
* ``accel_error_mm_per_frame2``: mean norm of the difference of the second differences per frame (no ``dt``) of the
  root-aligned joint positions, interior frames only, mm/frame^2: the definition SmoothNet and VIBE report.
* ``accel_error_m_per_s2``: the same acceleration error in m/s^2 (``x fps^2 / 1000``).
* ``mpjve_mm_per_frame``: mean per-joint velocity error (first differences per frame of root-aligned positions),
  mm/frame (VideoPose3D's MPJVE).

Without ground truth:

* ``jitter_m_per_s3``: mean norm of the third derivative (jerk) of world keypoint positions, m/s^3.
* ``foot_skating_mm_per_frame``: mean horizontal displacement per frame of heel/toe points on their contact frames,
  mm/frame; ``foot_skating_share``: share of contact point-frames sliding more than 2.5 mm/frame.
* ``penetration_mean_mm``: mean over frames of the depth below the ground of the lowest point of any link's collision
  geometry (0 when above), mm; ``penetration_share``: share of frames deeper than 1 cm; ``penetration_max_mm``.
* ``bone_length_std_mm``: mean over bones of the standard deviation of bone length over time, mm, for position inputs
  (the motion's 3D observations where it has them; a rotation-driven humanoid has constant bones, so 0).
* ``joint_limit_violation_rad``: mean excess of revolute joint angles beyond their URDF limits over all revolute
  joint-frames, rad; ``joint_limit_violation_share``: share of revolute joint-frames outside the limits.
* ``angular_velocity_p95_rad_per_s``: 95th percentile of joint angular speeds, rad/s (full per-joint distributions:
  :func:`angular_velocity_histograms`, the comparison drawn in Fig. 10 of the seed paper).
* ``dynamics_residual_bw``: mean over frames of the external force the motion needs beyond what its contacts can
  supply (inverse centroidal dynamics, :func:`motionfix.centroidal.dynamics_residual`), as a share of body weight;
  ``dynamics_residual_force_n`` (N) and ``dynamics_residual_torque_nm`` (N m) per frame on average. The contacts are
  the foot points of the contact schedule, plus any foot point near the ground and not fast (a pivoting or sliding
  foot pushes though it is not locked: :func:`motionfix.contacts.detect_support`), and the links touching the ground
  (:func:`motionfix.contacts.detect_body_contacts`: hands, knees, back), in the labelled motion (below) *and* in the
  scored motion itself: a point that rests on the ground in the motion may push there, whatever the labels say (a
  cleaned dance that keeps a foot down where the ground truth's hovers 4 cm up is consistent; scored on the ground
  truth's flight alone it would need the whole body weight as residual). ``dynamics_residual_labelled_bw``: the
  residual with the labelled motion's contacts alone; ``dynamics_residual_feet_bw``: with the feet alone (both
  motions' foot points; a crawl or a getup is impossible there).
* ``contact_share``: share of frames with at least one foot point in contact (context for the above).
* ``foot_skating_label_free_mm_per_frame``: skating without any contact labels (:func:`foot_skating_label_free`):
  wherever a heel or toe point is below 2.5 cm above the ground in two consecutive frames, the horizontal
  displacement between those two frames, averaged over all such point-frame pairs, mm/frame. It depends on the
  motion and the ground only, so it scores a cleaner without trusting the cleaner's own contact labels.

:func:`evaluate` detects contacts with :func:`motionfix.contacts.detect_contacts` on the ground truth when it is given
(else on the motion) against the ground (level ``y = 0`` unless given). The contact-based metrics (skating, dynamics
residual) apply that one schedule to the scored motion's own foot points, so every cleaner of a clip is judged on the
same frames.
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
    "MetricInfo", "METRICS", "evaluate",
    "PositionError", "AccelerationError", "Jitter", "FootSkating", "Penetration", "BoneLengths", "JointLimits",
    "mpjpe", "pa_mpjpe", "acceleration_error", "velocity_error", "jitter", "foot_skating", "penetration",
    "bone_length_variation", "point_bone_lengths", "joint_limit_violations", "angular_speeds", "angular_velocity_histograms",
    "procrustes_align", "keypoints", "lowest_signed_distances", "SKATING_THRESHOLD_M", "PENETRATION_THRESHOLD_M",
    "foot_skating_label_free", "LABEL_FREE_SKATING_HEIGHT_M", "label_free", "LABEL_FREE",
]

#: Sliding speed above which a contact frame counts as skating, metres per frame (2.5 mm).
SKATING_THRESHOLD_M: float = 0.0025
#: Depth below which a frame counts as penetrating, metres (1 cm).
PENETRATION_THRESHOLD_M: float = 0.01
#: Height above the ground below which a foot point counts as on the ground for the label-free skating metric, m.
LABEL_FREE_SKATING_HEIGHT_M: float = 0.025


@dataclass(frozen=True)
class MetricInfo:
    """Description of a metric in :data:`METRICS`."""

    label: str
    unit: str
    lower_is_better: bool
    description: str
    needs_ground_truth: bool = False


METRICS: dict[str, MetricInfo] = {
    "mpjpe_mm": MetricInfo("MPJPE", "mm", True, "mean per-joint position error, root-aligned", True),
    "pa_mpjpe_mm": MetricInfo("PA-MPJPE", "mm", True, "MPJPE after per-frame Procrustes alignment", True),
    "mpjpe_world_mm": MetricInfo("W-MPJPE", "mm", True, "MPJPE of world positions, no alignment", True),
    "accel_error_mm_per_frame2": MetricInfo("Accel err", "mm/frame^2", True,
                                            "second-difference acceleration error per frame (SmoothNet/VIBE)", True),
    "accel_error_m_per_s2": MetricInfo("Accel err", "m/s^2", True, "acceleration error in SI units", True),
    "mpjve_mm_per_frame": MetricInfo("MPJVE", "mm/frame", True, "mean per-joint velocity error", True),
    "jitter_m_per_s3": MetricInfo("Jitter", "m/s^3", True, "mean jerk norm of keypoint positions"),
    "foot_skating_mm_per_frame": MetricInfo("Skating", "mm/frame", True,
                                            "horizontal foot-point displacement per frame in contact"),
    "foot_skating_share": MetricInfo("Skating >2.5mm", "share", True, "share of contact frames sliding > 2.5 mm"),
    "penetration_mean_mm": MetricInfo("Penetration", "mm", True, "mean depth of the lowest body point below ground"),
    "penetration_max_mm": MetricInfo("Max pen.", "mm", True, "largest depth of the lowest body point below ground"),
    "penetration_share": MetricInfo("Pen. >1cm", "share", True, "share of frames deeper than 1 cm"),
    "bone_length_std_mm": MetricInfo("Bone std", "mm", True, "mean std of bone lengths (position inputs)"),
    "joint_limit_violation_rad": MetricInfo("Limit exc.", "rad", True, "mean excess beyond revolute joint limits"),
    "joint_limit_violation_share": MetricInfo("Limit viol.", "share", True, "share of joint-frames outside limits"),
    "angular_velocity_p95_rad_per_s": MetricInfo("Ang. vel. p95", "rad/s", True,
                                                 "95th percentile of joint angular speeds"),
    "dynamics_residual_bw": MetricInfo("Dyn. residual", "body weight", True,
                                       "external force beyond contact forces, share of body weight"),
    "dynamics_residual_force_n": MetricInfo("Res. force", "N", True, "mean residual external force"),
    "dynamics_residual_torque_nm": MetricInfo("Res. torque", "N m", True, "mean residual external torque"),
    "dynamics_residual_labelled_bw": MetricInfo("Dyn. res. labelled", "body weight", True,
                                                "the residual with the labelled motion's contacts only"),
    "dynamics_residual_feet_bw": MetricInfo("Dyn. res. feet", "body weight", True,
                                            "the residual with contacts at the feet only"),
    "contact_share": MetricInfo("Contact", "share", False, "share of frames with a foot point in contact"),
    "foot_skating_label_free_mm_per_frame": MetricInfo(
        "Skating (label-free)", "mm/frame", True,
        "horizontal foot-point displacement between consecutive frames both below 2.5 cm, no contact labels"),
}


# ---- helpers ------------------------------------------------------------------------------------------------------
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


def _check_pair(pred: np.ndarray, gt: np.ndarray) -> None:
    if pred.shape != gt.shape:
        raise ValueError(f"motion and ground truth differ in shape: {pred.shape} vs {gt.shape} (frames, joints, 3)")


def _check_motions(motion: Motion, ground_truth: Motion) -> None:
    if motion.n_frames != ground_truth.n_frames:
        raise ValueError(f"motion has {motion.n_frames} frames but the ground truth has {ground_truth.n_frames}")
    if abs(motion.fps - ground_truth.fps) > 1e-6 * ground_truth.fps:
        raise ValueError(f"motion is at {motion.fps:g} fps but the ground truth at {ground_truth.fps:g} fps")
    if motion.skeleton != ground_truth.skeleton:
        raise ValueError(f"motion skeleton {motion.skeleton.name!r} differs from the ground truth's "
                         f"{ground_truth.skeleton.name!r}")


def _root_aligned(p: np.ndarray, root_index: int = 0) -> np.ndarray:
    return p - p[:, root_index:root_index + 1]


# ---- position errors ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PositionError:
    """A joint position error.

    Attributes:
        mean_mm: mean over frames and joints, mm.
        per_frame_mm: (T,) mean over joints, mm.
        per_joint_mm: (J,) mean over frames, mm.
        alignment: ``"root"``, ``"procrustes"`` or ``"none"``.
    """

    mean_mm: float
    per_frame_mm: np.ndarray
    per_joint_mm: np.ndarray
    alignment: str


def _position_error(pred: np.ndarray, gt: np.ndarray, alignment: str) -> PositionError:
    err = np.linalg.norm(pred - gt, axis=-1) * 1000.0  # (T, J)
    return PositionError(float(err.mean()), err.mean(axis=1), err.mean(axis=0), alignment)


def mpjpe(pred, ground_truth, *, align: str = "root") -> PositionError:
    """Mean per-joint position error, mm.

    Args:
        pred, ground_truth: :class:`Motion` or (T, K, 3) positions, metres (a Motion gives its :func:`keypoints`).
        align: ``"root"`` (subtract the root joint per frame, the 3DPW protocol), ``"procrustes"`` (PA-MPJPE) or
            ``"none"`` (world positions).
    """
    p, g = _positions(pred), _positions(ground_truth)
    _check_pair(p, g)
    if align == "root":
        return _position_error(_root_aligned(p), _root_aligned(g), "root")
    if align == "procrustes":
        return _position_error(procrustes_align(p, g), g, "procrustes")
    if align == "none":
        return _position_error(p, g, "none")
    raise ValueError(f"align must be 'root', 'procrustes' or 'none', got {align!r}")


def pa_mpjpe(pred, ground_truth) -> PositionError:
    """MPJPE after a per-frame similarity alignment of ``pred`` onto ``ground_truth`` (mm)."""
    return mpjpe(pred, ground_truth, align="procrustes")


def procrustes_align(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``pred`` (T, J, 3) aligned to ``target`` (T, J, 3) frame by frame by the least-squares similarity transform
    (Umeyama: scale, rotation without reflection, translation)."""
    p = np.asarray(pred, float)
    t = np.asarray(target, float)
    mp, mt = p.mean(axis=1, keepdims=True), t.mean(axis=1, keepdims=True)
    x, y = p - mp, t - mt
    cov = np.einsum("tji,tjk->tik", y, x)  # (T, 3, 3) = sum y x^T
    u, s, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    diag = np.ones_like(s)
    diag[:, -1] = d
    r = u @ (diag[..., None] * vt)  # U D V^T
    var = np.sum(x ** 2, axis=(1, 2))
    scale = np.where(var > 1e-12, np.sum(s * diag, axis=1) / np.where(var > 1e-12, var, 1.0), 1.0)
    return scale[:, None, None] * np.einsum("tik,tjk->tji", r, x) + mt


@dataclass(frozen=True, eq=False)
class AccelerationError:
    """Acceleration error of root-aligned joint positions over the interior frames.

    Attributes:
        mm_per_frame2: mean norm of the difference of second differences per frame, mm/frame^2.
        m_per_s2: the same in m/s^2.
        per_frame_mm_per_frame2: (T - 2,) mean over joints, mm/frame^2 (frames 1 .. T-2).
        per_joint_mm_per_frame2: (J,) mean over frames, mm/frame^2.
    """

    mm_per_frame2: float
    m_per_s2: float
    per_frame_mm_per_frame2: np.ndarray
    per_joint_mm_per_frame2: np.ndarray


def acceleration_error(pred, ground_truth, fps: float) -> AccelerationError:
    """Acceleration error (SmoothNet / VIBE definition): second difference per frame of root-aligned positions.

    Args:
        pred, ground_truth: :class:`Motion` or (T, K, 3) positions, metres (a Motion gives its keypoints).
        fps: frame rate, for the m/s^2 value.
    """
    p, g = _positions(pred), _positions(ground_truth)
    _check_pair(p, g)
    if p.shape[0] < 3:
        z = np.zeros(0)
        return AccelerationError(0.0, 0.0, z, np.zeros(p.shape[1]))
    # derivatives with dt = 1 frame: interior values are exactly x[t+1] - 2 x[t] + x[t-1]
    ap = derivatives.acceleration(_root_aligned(p), 1.0)[1:-1]
    ag = derivatives.acceleration(_root_aligned(g), 1.0)[1:-1]
    err = np.linalg.norm(ap - ag, axis=-1) * 1000.0  # (T-2, J) mm/frame^2
    mean = float(err.mean())
    return AccelerationError(mean, mean * fps ** 2 / 1000.0, err.mean(axis=1), err.mean(axis=0))


def velocity_error(pred, ground_truth) -> PositionError:
    """MPJVE: mean per-joint error of first differences per frame of root-aligned positions, mm/frame (the
    ``mean_mm`` field; ``alignment="root"``)."""
    p, g = _positions(pred), _positions(ground_truth)
    _check_pair(p, g)
    if p.shape[0] < 2:
        return PositionError(0.0, np.zeros(p.shape[0]), np.zeros(p.shape[1]), "root")
    vp = derivatives.velocity(_root_aligned(p), 1.0)
    vg = derivatives.velocity(_root_aligned(g), 1.0)
    return _position_error(vp, vg, "root")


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


# ---- evaluate -----------------------------------------------------------------------------------------------------
def evaluate(motion: Motion, ground_truth: Motion | None = None, *, contacts=None, ground=None
             ) -> dict[str, float]:
    """Every metric of :data:`METRICS` that applies, as a flat ``{name: value}`` dict (units in the names).

    Args:
        motion: the motion to score.
        ground_truth: the clean motion (same skeleton, frames, fps) for the ground-truth metrics; ``None`` scores only
            the no-ground-truth metrics.
        contacts: :class:`~motionfix.contacts.ContactSchedule` or (T, P) mask; default: detected on the ground truth
            if given, else on the motion.
        ground: :class:`~motionfix.ground.Ground`; default the level floor ``y = 0``.

    Raises:
        ValueError: ground truth of a different length, fps or skeleton.
    """
    from .centroidal import centroidal, dynamics_residual
    from .contacts import ContactSchedule, detect_body_contacts, detect_contacts, detect_support
    from .ground import PlaneGround

    if ground is None:
        ground = PlaneGround.flat(0.0)
    out: dict[str, float] = {}
    if ground_truth is not None:
        _check_motions(motion, ground_truth)
        p, g = _positions(motion), _positions(ground_truth)
        out["mpjpe_mm"] = mpjpe(p, g).mean_mm
        out["pa_mpjpe_mm"] = pa_mpjpe(p, g).mean_mm
        out["mpjpe_world_mm"] = mpjpe(p, g, align="none").mean_mm
        acc = acceleration_error(p, g, motion.fps)
        out["accel_error_mm_per_frame2"] = acc.mm_per_frame2
        out["accel_error_m_per_s2"] = acc.m_per_s2
        out["mpjve_mm_per_frame"] = velocity_error(p, g).mean_mm
    if contacts is None:
        contacts = detect_contacts(ground_truth if ground_truth is not None else motion, ground)
    mask = np.asarray(getattr(contacts, "mask", contacts), dtype=bool)
    out["jitter_m_per_s3"] = jitter(motion).mean_m_per_s3
    sk = foot_skating(motion, mask, ground=None if getattr(ground, "is_level", False) else ground)
    out["foot_skating_mm_per_frame"] = sk.mean_mm_per_frame
    out["foot_skating_share"] = sk.share_above_threshold
    pen = penetration(motion, ground)
    out["penetration_mean_mm"] = pen.mean_mm
    out["penetration_max_mm"] = pen.max_mm
    out["penetration_share"] = pen.share_deeper
    out["bone_length_std_mm"] = bone_length_variation(motion).mean_std_mm
    lim = joint_limit_violations(motion)
    out["joint_limit_violation_rad"] = lim.mean_excess_rad
    out["joint_limit_violation_share"] = lim.share
    speeds = angular_speeds(motion) if motion.n_frames >= 2 else {}
    out["angular_velocity_p95_rad_per_s"] = (float(np.percentile(np.concatenate(list(speeds.values())), 95))
                                             if speeds else 0.0)
    labelled = ground_truth if ground_truth is not None else motion
    body = detect_body_contacts(labelled, ground)
    support = detect_support(labelled, ground, contacts=mask).mask
    state = centroidal(motion)  # shared by the residuals
    labelled_only = dynamics_residual(motion, support, ground, body_contacts=body, state=state)
    if labelled is not motion:  # the scored motion's own resting points push too
        support = support | detect_support(motion, ground, contacts=np.zeros_like(mask)).mask
        own = detect_body_contacts(motion, ground)
        body = ContactSchedule(body.points, np.asarray(body.mask) | np.asarray(own.mask), source="labelled+own")
        dyn = dynamics_residual(motion, support, ground, body_contacts=body, state=state)
    else:
        dyn = labelled_only
    out["dynamics_residual_bw"] = dyn.mean_force_share
    out["dynamics_residual_force_n"] = dyn.mean_force_n
    out["dynamics_residual_torque_nm"] = dyn.mean_torque_nm
    out["dynamics_residual_labelled_bw"] = labelled_only.mean_force_share
    out["dynamics_residual_feet_bw"] = dynamics_residual(motion, support, ground, state=state).mean_force_share
    out["contact_share"] = float(mask.any(axis=1).mean())
    out["foot_skating_label_free_mm_per_frame"] = foot_skating_label_free(motion, ground).mean_mm_per_frame
    return out


#: The names :func:`label_free` returns (units in the names, as in :data:`METRICS`).
LABEL_FREE: tuple[str, ...] = ("foot_skating_label_free_mm_per_frame", "penetration_mean_mm", "penetration_max_mm",
                               "dynamics_residual_bw", "jitter_m_per_s3")


def label_free(motion: Motion, ground=None) -> dict[str, float]:
    """The metrics that need neither ground truth nor anybody's contact labels, as ``{name: value}``
    (:data:`LABEL_FREE`), so that an estimate, each filter of it and a cleaned motion are scored alike:

    * ``foot_skating_label_free_mm_per_frame``: :func:`foot_skating_label_free` (foot points below 2.5 cm in two
      consecutive frames).
    * ``penetration_mean_mm``, ``penetration_max_mm``: :func:`penetration`.
    * ``dynamics_residual_bw``: :func:`motionfix.centroidal.dynamics_residual` with the contacts the scored motion
      itself shows (:func:`motionfix.contacts.detect_contacts` and :func:`~motionfix.contacts.detect_support` on
      it, plus the body links touching the ground, :func:`~motionfix.contacts.detect_body_contacts`): a foot may push
      where it is on the ground and slow, whatever a cleaner labelled.
    * ``jitter_m_per_s3``: :func:`jitter`.

    ``ground``: the motion's ground (default level ``y = 0``).
    """
    from .centroidal import dynamics_residual
    from .contacts import detect_body_contacts, detect_support
    from .ground import PlaneGround

    if ground is None:
        ground = PlaneGround.flat(0.0)
    pen = penetration(motion, ground)
    support = detect_support(motion, ground)
    body = detect_body_contacts(motion, ground)
    dyn = dynamics_residual(motion, support, ground, body_contacts=body)
    return {"foot_skating_label_free_mm_per_frame": foot_skating_label_free(motion, ground).mean_mm_per_frame,
            "penetration_mean_mm": pen.mean_mm, "penetration_max_mm": pen.max_mm,
            "dynamics_residual_bw": dyn.mean_force_share, "jitter_m_per_s3": jitter(motion).mean_m_per_s3}
