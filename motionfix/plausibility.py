"""Plausibility checks of a cleaned motion that do not depend on the cleaner's own contact labels.

A cleaner can satisfy every one of its own constraints and still produce something no person did: keep the pelvis up
through a squat and make each squat bottom a tuck jump (feet 30 cm off the floor, the dynamics fitted to ballistic
parabolas; within every threshold of the metrics, because those are computed on the cleaner's own flight labels).
These checks compare the output with what the *input* supports, from geometry alone (body heights above each motion's
own ground, speeds, pose differences):

* ``flight``: share of frames in which no part of the body (the lowest point of any link's collision geometry) is
  within :data:`FLIGHT_CLEARANCE_M` (5 cm) of the ground. Fails where the output is in flight on more than
  :data:`FLIGHT_SHARE_SLACK` (5 %) of the frames beyond the input's share (and on at least 0.1 s more): a motion
  whose input never leaves the ground does not get flights.
* ``apex``: the largest clearance of the body over the ground. Fails where it exceeds the input's by more than
  :data:`APEX_SLACK_M` (10 cm) or :data:`APEX_SLACK_SHARE` (20 %) of the input's apex, whichever is larger (an
  estimate's error in a high jump's apex grows with the jump: the calibrated noise lowers the spinkick's 65 cm apex
  to 59 cm, and a clean that restores 70 cm is no invention).
* ``hovering``: frames in which the whole body is more than :data:`HOVER_CLEARANCE_M` (3 cm) above the ground while
  its lowest foot point stands still (slower than :data:`HOVER_SPEED_M_PER_S`, 0.3 m/s): a foot in stance that does
  not touch the floor. Fails above :data:`HOVER_SHARE` (5 %) of the frames and above the input's share by as much.
* ``root_speed``: the 99th percentile of the pelvis' horizontal and vertical speed. Fails above
  :data:`ROOT_SPEED_LIMITS_M_PER_S` (12 m/s horizontal, a sprinter's top speed; 6 m/s vertical).
* ``root_height``: the pelvis' height above the ground, frame by frame, against the input's above its ground. Fails
  where the 95th percentile of the difference exceeds :data:`ROOT_HEIGHT_CHANGE_M` (15 cm), or where the pelvis
  leaves [0, :data:`ROOT_HEIGHT_MAX_M`]. Where the input's root is no evidence (a 3D-keypoint lifter's constant
  height, a camera-relative or a never-moving root: :func:`motionfix.root.root_needs_recovery`), the root the output
  has was inferred, and a large change is still a reason to look (a cyclist's recovered root "walks" on the pedals;
  a dancer's recovered crouch is right): the reason says so.
* ``pose_change``: root-aligned keypoint displacement from the input (:func:`motionfix.metrics.keypoints`). Fails
  where its mean exceeds :data:`POSE_CHANGE_MEAN_MM` (60 mm) or more than :data:`POSE_CHANGE_FRAME_SHARE` (10 %) of
  the frames move by more than :data:`POSE_CHANGE_FRAME_MM` (150 mm) on average.

Heights are signed distances to each motion's own ground (the input's estimated ground, the output's ground as the
cleaner placed it), so a cleaner that moved the input onto the floor ``y = 0`` is compared in like terms. Speeds go
through :mod:`motionfix.derivatives` (``"smoothed"``, for noisy estimates). With no input (``before=None``) only the
absolute checks run (hovering, root speed, root height range). A failed check is a *reason in words* for the
verdict CHECK (:func:`motionfix.report.verdict.judge`); the checks never raise on odd input.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import derivatives
from .motion import Motion

__all__ = ["Check", "Plausibility", "check", "clearance", "FLIGHT_CLEARANCE_M", "FLIGHT_SHARE_SLACK",
           "APEX_SLACK_M", "APEX_SLACK_SHARE", "HOVER_CLEARANCE_M", "HOVER_SPEED_M_PER_S", "HOVER_SHARE",
           "ROOT_SPEED_LIMITS_M_PER_S", "ROOT_HEIGHT_CHANGE_M", "ROOT_HEIGHT_MAX_M", "POSE_CHANGE_MEAN_MM",
           "POSE_CHANGE_FRAME_MM", "POSE_CHANGE_FRAME_SHARE"]

#: A frame is in flight where no body point is within this distance of the ground, m.
FLIGHT_CLEARANCE_M: float = 0.05
#: The output may be in flight on this much larger a share of frames than the input.
FLIGHT_SHARE_SLACK: float = 0.05
#: ... and on at least this many seconds' frames more before the check fails.
FLIGHT_MIN_EXTRA_S: float = 0.1
#: The output's body may rise this much higher above the ground than the input's, m ...
APEX_SLACK_M: float = 0.10
#: ... or this share of the input's apex, whichever is larger.
APEX_SLACK_SHARE: float = 0.20
#: Hovering: the whole body above the ground by more than this, m ...
HOVER_CLEARANCE_M: float = 0.03
#: ... while the lowest foot point is slower than this, m/s ...
HOVER_SPEED_M_PER_S: float = 0.3
#: ... on more than this share of frames (and that much more than the input).
HOVER_SHARE: float = 0.05
#: 99th-percentile pelvis speed limits (horizontal, vertical), m/s.
ROOT_SPEED_LIMITS_M_PER_S: tuple[float, float] = (12.0, 6.0)
#: 95th percentile of the pelvis' change of height above the ground from the input's, m.
ROOT_HEIGHT_CHANGE_M: float = 0.15
#: The pelvis above the ground by at most this, m (a DeepMimic humanoid's pelvis stands at about 0.85 m).
ROOT_HEIGHT_MAX_M: float = 2.5
#: Mean root-aligned keypoint change from the input, mm.
POSE_CHANGE_MEAN_MM: float = 60.0
#: A frame changes largely where its keypoints move by more than this on average, mm ...
POSE_CHANGE_FRAME_MM: float = 150.0
#: ... and the check fails where more than this share of frames does.
POSE_CHANGE_FRAME_SHARE: float = 0.10


@dataclass(frozen=True)
class Check:
    """One plausibility check.

    Attributes:
        name: ``"flight"``, ``"apex"``, ``"hovering"``, ``"root_speed"``, ``"root_height"`` or ``"pose_change"``.
        passed: whether the motion passes it.
        value: the output's figure (unit ``unit``).
        limit: the value at which it fails.
        unit: the figures' unit.
        input_value: the input's figure where the check compares with it, else ``None``.
        text: a sentence: why it failed, or what was measured.
    """

    name: str
    passed: bool
    value: float
    limit: float
    unit: str
    input_value: float | None
    text: str

    def to_dict(self) -> dict:
        return {"name": self.name, "passed": bool(self.passed), "value": _finite(self.value),
                "limit": _finite(self.limit), "unit": self.unit,
                "input_value": None if self.input_value is None else _finite(self.input_value), "text": self.text}


def _finite(v: float):
    v = float(v)
    return v if np.isfinite(v) else None


@dataclass(frozen=True)
class Plausibility:
    """The checks of one motion (against its input where given)."""

    checks: tuple[Check, ...]

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def failed(self) -> tuple[Check, ...]:
        return tuple(c for c in self.checks if not c.passed)

    @property
    def reasons(self) -> tuple[str, ...]:
        """The failed checks' sentences."""
        return tuple(c.text for c in self.failed)

    def to_dict(self) -> dict:
        return {"passed": self.passed, "checks": [c.to_dict() for c in self.checks]}


def _flat_ground():
    from .ground import PlaneGround

    return PlaneGround.flat(0.0)


def clearance(motion: Motion, ground=None) -> np.ndarray:
    """(T,) height of the lowest point of the body's collision geometry above ``ground`` (default ``y = 0``), m."""
    from .metrics import lowest_signed_distances

    low = lowest_signed_distances(motion, ground if ground is not None else _flat_ground())
    return np.min(low, axis=1)


def _foot_heights(motion: Motion, ground) -> np.ndarray:
    pts = np.asarray(motion.kinematics.foot_points)
    return np.asarray(ground.signed_distance(pts.reshape(-1, 3))).reshape(pts.shape[:2])


def _speed(x: np.ndarray, dt: float) -> np.ndarray:
    if x.shape[0] < 2:
        return np.zeros(x.shape[:-1])
    return np.linalg.norm(derivatives.velocity(x, dt, "smoothed"), axis=-1)


def _pelvis_height(motion: Motion, ground) -> np.ndarray:
    return np.asarray(ground.signed_distance(np.asarray(motion.root_position, float)))


def _pct(v: float) -> str:
    return f"{v * 100:.0f}%"


def _cm(v: float) -> str:
    return f"{v * 100:.0f} cm"


def _flight(after, before, ca, cb) -> list[Check]:
    n, fps = after.n_frames, after.fps
    fa = ca > FLIGHT_CLEARANCE_M
    fb = cb > FLIGHT_CLEARANCE_M
    sa, sb = float(fa.mean()), float(fb.mean())
    extra = int(fa.sum()) - int(fb.sum())
    limit = sb + FLIGHT_SHARE_SLACK
    ok = not (sa > limit and extra >= max(2, int(np.ceil(FLIGHT_MIN_EXTRA_S * fps))))
    where = f"{int(fa.sum())} of {n} frames ({_pct(sa)})"
    if ok:
        text = (f"Flight: no body point within {_cm(FLIGHT_CLEARANCE_M)} of the ground on {where}; the input "
                f"on {int(fb.sum())} ({_pct(sb)}).")
    elif fb.sum() == 0:
        text = (f"Flight the input does not support: the output is in flight (no body point within "
                f"{_cm(FLIGHT_CLEARANCE_M)} of the ground) on {where}, while the input never leaves the ground.")
    else:
        text = (f"Flight the input does not support: the output is in flight (no body point within "
                f"{_cm(FLIGHT_CLEARANCE_M)} of the ground) on {where}, the input on only {int(fb.sum())} "
                f"({_pct(sb)}).")
    checks = [Check("flight", ok, sa, limit, "share", sb, text)]
    apex_a, apex_b = float(np.max(ca)), float(np.max(cb))
    apex_limit = apex_b + max(APEX_SLACK_M, APEX_SLACK_SHARE * max(apex_b, 0.0))
    ok = apex_a <= apex_limit
    if ok:
        text = f"Apex: the body rises at most {_cm(apex_a)} above the ground, the input {_cm(apex_b)}."
    else:
        text = (f"Flight apex the input does not support: the output's body rises {_cm(apex_a)} above the ground "
                f"(frame {int(np.argmax(ca))}), the input's at most {_cm(apex_b)}.")
    checks.append(Check("apex", ok, apex_a, apex_limit, "m", apex_b, text))
    return checks


def _hover_share(motion: Motion, ground, clear: np.ndarray) -> tuple[float, int]:
    h = _foot_heights(motion, ground)  # (T, P)
    pts = np.asarray(motion.kinematics.foot_points)
    speed = _speed(pts, motion.dt)  # (T, P)
    lowest = np.argmin(h, axis=1)
    still = speed[np.arange(len(lowest)), lowest] < HOVER_SPEED_M_PER_S
    hover = still & (clear > HOVER_CLEARANCE_M)
    return float(hover.mean()), int(hover.sum())


def _hovering(after, before, ga, gb, ca, cb) -> Check:
    sa, ka = _hover_share(after, ga, ca)
    sb = None if before is None else _hover_share(before, gb, cb)[0]
    limit = HOVER_SHARE + (0.0 if sb is None else sb)
    ok = sa <= max(HOVER_SHARE, limit)
    vs = "" if sb is None else f"; the input on {_pct(sb)}"
    if ok:
        text = (f"Hovering: the lowest foot stands still more than {_cm(HOVER_CLEARANCE_M)} above the ground "
                f"(nothing touching it) on {_pct(sa)} of frames{vs}.")
    else:
        text = (f"Feet hovering in stance: on {ka} of {after.n_frames} frames ({_pct(sa)}) the lowest foot stands "
                f"still (under {HOVER_SPEED_M_PER_S:g} m/s) while no body point is within "
                f"{_cm(HOVER_CLEARANCE_M)} of the ground{vs}.")
    return Check("hovering", ok, sa, max(HOVER_SHARE, limit), "share", sb, text)


def _root_speed(after) -> Check:
    rp = np.asarray(after.root_position, float)
    if after.n_frames < 2:
        return Check("root_speed", True, 0.0, ROOT_SPEED_LIMITS_M_PER_S[0], "m/s", None,
                     "Root speed: too few frames to measure.")
    v = derivatives.velocity(rp, after.dt, "smoothed")
    hor = float(np.percentile(np.linalg.norm(v[:, [0, 2]], axis=1), 99))
    ver = float(np.percentile(np.abs(v[:, 1]), 99))
    lh, lv = ROOT_SPEED_LIMITS_M_PER_S
    ok = hor <= lh and ver <= lv
    if ok:
        text = f"Root speed: 99th percentile {hor:.2g} m/s horizontally, {ver:.2g} m/s vertically."
    else:
        text = (f"Implausible root speed: the pelvis moves at {hor:.3g} m/s horizontally and {ver:.3g} m/s "
                f"vertically (99th percentiles; limits {lh:g} and {lv:g} m/s).")
    return Check("root_speed", ok, max(hor / lh, ver / lv), 1.0, "share of limit", None, text)


def _root_height(after, before, ga, gb) -> Check:
    from .root import root_needs_recovery

    ha = _pelvis_height(after, ga)
    lo, hi = float(ha.min()), float(ha.max())
    bad_range = lo < 0.0 or hi > ROOT_HEIGHT_MAX_M
    if before is None:
        text = (f"Implausible root height: the pelvis is between {_cm(lo)} and {_cm(hi)} above the ground."
                if bad_range else f"Root height: the pelvis is {_cm(lo)} to {_cm(hi)} above the ground.")
        return Check("root_height", not bad_range, hi, ROOT_HEIGHT_MAX_M, "m", None, text)
    hb = _pelvis_height(before, gb)
    d = ha - hb
    p95 = float(np.percentile(np.abs(d), 95))
    ok = p95 <= ROOT_HEIGHT_CHANGE_M and not bad_range
    worst = int(np.argmax(np.abs(d)))
    if ok:
        text = (f"Root height: the pelvis' height above the ground changed by {_cm(p95)} (95th percentile) from "
                "the input's.")
    elif bad_range:
        text = f"Implausible root height: the pelvis is between {_cm(lo)} and {_cm(hi)} above the ground."
    else:
        text = (f"Implausible root height: the pelvis' height above the ground differs from the input's by "
                f"{_cm(p95)} (95th percentile; {d[worst] * 100:+.0f} cm at frame {worst}).")
        if root_needs_recovery(before):
            text += (" The input's root is no evidence of its height (root-relative or fixed in place): the "
                     "output's was inferred from contacts and the ground; check that the body stands on them.")
    return Check("root_height", ok, p95, ROOT_HEIGHT_CHANGE_M, "m", None, text)


def _pose_change(after, before) -> Check:
    from .metrics import keypoints

    pa, pb = keypoints(after), keypoints(before)
    pa = pa - pa[:, :1]
    pb = pb - pb[:, :1]
    per_frame = np.linalg.norm(pa - pb, axis=-1).mean(axis=1) * 1000.0  # (T,) mm
    mean = float(per_frame.mean())
    share = float(np.mean(per_frame > POSE_CHANGE_FRAME_MM))
    ok = mean <= POSE_CHANGE_MEAN_MM and share <= POSE_CHANGE_FRAME_SHARE
    if ok:
        text = (f"Pose change: keypoints moved {mean:.0f} mm from the input on average (root-aligned); "
                f"{_pct(share)} of frames by more than {POSE_CHANGE_FRAME_MM:.0f} mm.")
    else:
        text = (f"Large pose change from the input: the keypoints moved {mean:.0f} mm on average (root-aligned; "
                f"limit {POSE_CHANGE_MEAN_MM:.0f} mm), and by more than {POSE_CHANGE_FRAME_MM:.0f} mm on "
                f"{_pct(share)} of frames (limit {_pct(POSE_CHANGE_FRAME_SHARE)}).")
    return Check("pose_change", ok, mean, POSE_CHANGE_MEAN_MM, "mm", None, text)


def check(after: Motion, before: Motion | None = None, *, ground=None, before_ground=None) -> Plausibility:
    """The plausibility checks (module docstring) of ``after`` against its input ``before``.

    Args:
        after: the motion to check (a cleaned or filtered motion, or an estimate itself).
        before: its input (same skeleton and frames), or ``None`` for the absolute checks only.
        ground: ``after``'s ground (default level ``y = 0``).
        before_ground: ``before``'s ground (default: ``ground``).
    """
    ga = ground if ground is not None else _flat_ground()
    gb = before_ground if before_ground is not None else ga
    if before is not None and (before.n_frames != after.n_frames or before.skeleton != after.skeleton):
        raise ValueError(f"the input has {before.n_frames} frames on {before.skeleton.name!r}, the checked motion "
                         f"{after.n_frames} on {after.skeleton.name!r}: they must match")
    ca = clearance(after, ga)
    cb = None if before is None else clearance(before, gb)
    checks: list[Check] = []
    if before is not None:
        checks += _flight(after, before, ca, cb)
    checks.append(_hovering(after, before, ga, gb, ca, cb))
    checks.append(_root_speed(after))
    checks.append(_root_height(after, before, ga, gb))
    if before is not None:
        checks.append(_pose_change(after, before))
    return Plausibility(tuple(checks))
