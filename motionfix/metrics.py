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

import numpy as np

from . import derivatives
from .motion import Motion
from .physical_metrics import (LABEL_FREE_SKATING_HEIGHT_M, PENETRATION_THRESHOLD_M, SKATING_THRESHOLD_M, BoneLengths,
                               FootSkating, JointLimits, Jitter, Penetration, _positions, angular_speeds,
                               angular_velocity_histograms, bone_length_variation, foot_skating,
                               foot_skating_label_free, jitter, joint_limit_violations, keypoints,
                               lowest_signed_distances, penetration, point_bone_lengths)

__all__ = [
    "MetricInfo", "METRICS", "evaluate",
    "PositionError", "AccelerationError", "Jitter", "FootSkating", "Penetration", "BoneLengths", "JointLimits",
    "mpjpe", "pa_mpjpe", "acceleration_error", "velocity_error", "jitter", "foot_skating", "penetration",
    "bone_length_variation", "point_bone_lengths", "joint_limit_violations", "angular_speeds", "angular_velocity_histograms",
    "procrustes_align", "keypoints", "lowest_signed_distances", "SKATING_THRESHOLD_M", "PENETRATION_THRESHOLD_M",
    "foot_skating_label_free", "LABEL_FREE_SKATING_HEIGHT_M", "label_free", "LABEL_FREE",
]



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
