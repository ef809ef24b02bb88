"""Foot contacts: detection from height and speed of the heel and toe points, and user overrides.

Each foot has a heel and a toe point on the sole of its collision box (:attr:`Skeleton.foot_points`). A point is in
contact where it is close to the ground and slow, and not far above the lowest point of its own foot (a heel over a
foot that points down into the ground is not what touches it); hysteresis (separate on/off thresholds) and minimum
durations keep the schedule from chattering on noisy input. Speeds come from :mod:`motionfix.derivatives` (smoothed
differences, robust to jitter). When no ground is given it is estimated: a first pass finds candidate stance frames
relative to the motion's own lowest foot heights, :func:`motionfix.ground.fit_ground` fits a plane to them, and a
second pass detects contacts against that plane.

Hands, knees, elbows, the back and the head touch the ground too (a crawl, a roll, getting up).
:func:`detect_body_contacts` marks, per frame, every other link whose collision geometry's lowest point
(:attr:`Kinematics.lowest_point_positions`) is near the ground and slow; the dynamics residual and the dynamics stage
let such a point push like a foot point. A link that carries no foot (an arm, the chest, the head) also touches where
its lowest point rests, nearly still, a little higher (``rest_height``, ``rest_speed``): the humanoid's hand is a
sphere at the wrist, and a planted hand's fingers reach below it (the bench crawl's planted hands rest 6-11 cm up,
still).

A foot pushes without being locked, too: it pivots in a spin, slides in a dance, lands fast at the start of a stance.
:func:`detect_support` adds to a contact schedule every foot point that is as near the ground and as slow as a body
link must be to count (``body_height``, ``body_speed``), or touches it (``touch_height``) at any speed; the dynamics
residual uses that wider set, the foot locks and the skating metric the schedule itself.

A stance can hide from the height threshold: an estimate whose root floats (a depth error, a drifting camera height)
lifts the standing foot several centimetres off the ground, and the schedule shows a "flight".
:func:`restore_missed_stance` checks every detected flight against physics: in a real flight the centre of mass falls
freely, a parabola with downward acceleration g; a body whose CoM hangs level for 0.15 s or more while no foot
touches is a floating stance. There the detector runs again with heights measured from the lowest foot point of each
frame, so the slow foot that carries the body becomes the stance.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from . import derivatives
from .conventions import G, UP_AXIS
from .ground import Ground, PlaneGround, fit_ground
from .motion import Motion

__all__ = ["ContactConfig", "ContactSchedule", "detect_contacts", "detect_body_contacts", "detect_support",
           "restore_missed_stance", "estimate_ground", "apply_overrides", "load_overrides", "true_runs", "fill_gaps",
           "com_fall", "GroundNote"]


@dataclass(frozen=True)
class ContactConfig:
    """Contact detection settings (SI units; fps-independent).

    Attributes:
        height_on: a point may enter contact below this height above the ground, m.
        height_off: a point in contact leaves it above this height, m (>= height_on: hysteresis).
        speed_on: a point may enter contact below this speed, m/s.
        speed_off: a point in contact leaves it above this speed, m/s (>= speed_on).
        min_duration: contact intervals shorter than this are dropped, s.
        min_gap: gaps between contacts shorter than this are filled, s.
        derivative_method: method of :func:`motionfix.derivatives.velocity` for point speeds.
        fit_tilt: let an estimated ground tilt (for camera-space input whose up axis is uncertain); the default
            fits a level floor, since a tilt fitted to stance points of level-floor motion is mostly noise.
        body_height: a body link (:attr:`Skeleton.body_contact_links`) touches the ground where the lowest point of
            its geometry is below this height above it, m (below the height of a shin's lower end over a standing
            foot, about 5 cm on the humanoid); a foot point outside the stance schedule supports the body
            (:func:`detect_support`) below it ...
        body_speed: ... and that point moves slower than this, m/s (looser than the feet's: a rolling back or a
            hand planted in a cartwheel moves its lowest point along the body; a pivoting heel moves too).
        rest_height: a body link that carries no foot (its subtree holds no foot: arms, chest, neck) touches the
            ground also where its lowest point is below this height, m (0 disables) ...
        rest_speed: ... and slower than this, m/s: a planted hand whose fingers reach below the model's hand sphere
            (measured on the bench clips' ground truth: the mean dynamics residual of the crawl 0.172 -> 0.094 bw,
            the getups' 0.065 -> 0.047 and 0.053 -> 0.030; 0.08 m: 0.129, 0.051, 0.030; no other clip changes but
            one frame of the cartwheel).
        touch_height: a point (a body link's lowest point, a foot point outside the stance schedule) this close to
            the ground touches it and may push at any speed, m (0 disables): at a take-off or landing frame the
            frame-rate speed of a foot is high while it stands on the ground.
        sole_gap: a foot point more than this above the lowest point of its own foot's geometry is not in contact,
            m (``inf`` disables): the foot points into the ground (a noisy ankle turned toe-down through the floor)
            and its other end or edge is the part that would touch. Locking such a heel on the ground while the
            penetration constraint lifts the rest of the foot is contradictory. The bench clips' ground truth
            reaches 0.108 m in stance (the crawl's feet lie on their backs, the toe point above the instep); a foot
            pointing straight down puts its heel about a foot length (0.19 m) above its toe.
        swing: a point is not in contact where its height above the ground (m, from 0) times its speed (m/s)
            exceeds this, m^2/s (``inf`` disables): a foot lifted only a little but moving is swinging (a slow
            walker's shuffling step, a glide), however low both are on their own; a stance foot that is down but
            slides (an estimate's drift) or is still but raised (a sunk or floating estimate) stays in contact.
    """

    height_on: float = 0.035
    height_off: float = 0.06
    speed_on: float = 0.45
    speed_off: float = 0.8
    min_duration: float = 0.05
    min_gap: float = 0.05
    derivative_method: str = "smoothed"
    fit_tilt: bool = False
    body_height: float = 0.03
    body_speed: float = 1.5
    rest_height: float = 0.10
    rest_speed: float = 0.3
    touch_height: float = 0.01
    sole_gap: float = 0.12
    swing: float = float("inf")

    def __post_init__(self):
        for name in ("height_on", "height_off", "speed_on", "speed_off", "body_height", "body_speed", "sole_gap",
                     "swing"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ContactConfig.{name} must be positive, got {getattr(self, name)}")
        for name in ("rest_height", "rest_speed", "touch_height"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"ContactConfig.{name} must be finite and >= 0, got {getattr(self, name)}")
        if self.height_off < self.height_on or self.speed_off < self.speed_on:
            raise ValueError("ContactConfig: the 'off' thresholds must not be below the 'on' thresholds")
        if self.min_duration < 0 or self.min_gap < 0:
            raise ValueError("ContactConfig: durations must be non-negative")


@dataclass(frozen=True, eq=False)
class ContactSchedule:
    """Which foot points touch the ground in which frames.

    Attributes:
        points: foot point names, in :attr:`Skeleton.foot_points` order (e.g. ``left_heel``, ``left_toe``, ...).
        mask: (T, P) bool, True where the point is in contact.
        confidence: (T, P) confidence of the label in [0, 1].
        source: how the schedule was made (``"detected"``, ``"given"``, ``"detected+overrides"``).
    """

    points: tuple[str, ...]
    mask: np.ndarray
    confidence: np.ndarray = None  # type: ignore[assignment]
    source: str = "detected"
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self):
        mask = np.array(self.mask, dtype=bool)
        if mask.ndim != 2 or mask.shape[1] != len(self.points):
            raise ValueError(f"contact mask must have shape (T, {len(self.points)}), got {mask.shape}")
        conf = np.where(mask, 1.0, 0.0) if self.confidence is None else np.array(self.confidence, float)
        if conf.shape != mask.shape:
            raise ValueError(f"contact confidence must have shape {mask.shape}, got {conf.shape}")
        mask.setflags(write=False)
        conf.setflags(write=False)
        object.__setattr__(self, "mask", mask)
        object.__setattr__(self, "confidence", conf)
        object.__setattr__(self, "points", tuple(self.points))

    @property
    def n_frames(self) -> int:
        return self.mask.shape[0]

    def index(self, name: str) -> int:
        try:
            return self.points.index(name)
        except ValueError:
            raise KeyError(f"unknown foot point {name!r}; points are {', '.join(self.points)}") from None

    def mask_of(self, names) -> np.ndarray:
        """(T, len(names)) contact mask in the order of ``names``; a point the schedule does not hold is never in
        contact."""
        out = np.zeros((self.n_frames, len(names)), bool)
        for j, name in enumerate(names):
            if name in self.points:
                out[:, j] = self.mask[:, self.index(name)]
        return out

    def intervals(self, name: str) -> list[tuple[int, int]]:
        """Contact intervals of one point as ``(start, stop)`` frame ranges (stop exclusive)."""
        return true_runs(self.mask[:, self.index(name)])

    def all_intervals(self) -> dict[str, list[tuple[int, int]]]:
        return {p: self.intervals(p) for p in self.points}

    @property
    def flight(self) -> np.ndarray:
        """(T,) bool, True where no point is in contact."""
        return ~self.mask.any(axis=1)

    @property
    def contact_share(self) -> float:
        """Share of frames with at least one point in contact."""
        return float(self.mask.any(axis=1).mean()) if self.n_frames else 0.0

    def to_dict(self) -> dict:
        """JSON-ready ``{"points": ..., "intervals": {point: [[start, stop], ...]}, "source": ...}``."""
        return {"points": list(self.points), "n_frames": self.n_frames, "source": self.source,
                "intervals": {p: [list(r) for r in self.intervals(p)] for p in self.points}}

    @classmethod
    def from_intervals(cls, points, n_frames: int, intervals: Mapping[str, list], source: str = "given"
                       ) -> "ContactSchedule":
        mask = np.zeros((n_frames, len(points)), bool)
        for name, runs in intervals.items():
            j = list(points).index(name)
            for a, b in runs:
                mask[int(a):int(b), j] = True
        return cls(tuple(points), mask, source=source)

    def slice(self, sl: slice) -> "ContactSchedule":
        return ContactSchedule(self.points, self.mask[sl], self.confidence[sl], self.source, self.notes)


def true_runs(m: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` frame ranges (stop exclusive) of the runs of True in a (T,) bool array."""
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def fill_gaps(m: np.ndarray, shorter_than: int) -> np.ndarray:
    """A copy of the (T,) bool array ``m`` with every run of False between two runs of True set True where it is
    shorter than ``shorter_than`` frames (runs at either end stay False)."""
    out = np.array(m, bool, copy=True)
    for a, b in true_runs(~out):
        if a > 0 and b < len(out) and b - a < shorter_than:
            out[a:b] = True
    return out


def com_fall(height: np.ndarray, dt: float) -> float:
    """Downward acceleration (m/s^2) of the least-squares parabola through a CoM height track ``height`` (n,) m
    sampled every ``dt`` s (n >= 3): about ``g`` in a real flight, about 0 where the body is carried."""
    height = np.asarray(height, float)
    if height.ndim != 1 or len(height) < 3:
        raise ValueError(f"com_fall needs a (n,) height track with n >= 3, got shape {height.shape}")
    return float(-2.0 * np.polyfit(np.arange(len(height)) * dt, height, 2)[0])


def _hysteresis(enter: np.ndarray, stay: np.ndarray) -> np.ndarray:
    """Per column: on where ``enter``, stays on while ``stay``; (T, P) bool."""
    out = np.zeros_like(enter)
    state = enter[0].copy()
    out[0] = state
    for t in range(1, len(enter)):
        state = enter[t] | (state & stay[t])
        out[t] = state
    return out


def _clean_runs(col: np.ndarray, min_len: int, min_gap: int) -> np.ndarray:
    col = fill_gaps(col, min_gap)  # fill short gaps between contacts first, then drop short contacts
    for a, b in true_runs(col):
        if b - a < min_len:
            col[a:b] = False
    return col


def _point_heights_speeds(motion: Motion, ground: Ground, method: str, points: np.ndarray | None = None):
    """``(points (T, P, 3), heights above ground (T, P), speeds (T, P))`` of the foot points, or of ``points``."""
    pts = np.asarray(motion.kinematics.foot_points if points is None else points)  # (T, P, 3)
    h = ground.signed_distance(pts)
    if motion.n_frames >= 2:
        v = derivatives.velocity(pts, motion.dt, method=method)
        speed = np.linalg.norm(v, axis=-1)
    else:
        speed = np.zeros(h.shape)
    return pts, h, speed


def _sole_gaps(motion: Motion, ground: Ground, heights: np.ndarray) -> np.ndarray:
    """(T, P) height of each foot point (``heights`` (T, P) above ``ground``) above the lowest point of its own foot's
    collision geometry, m (0 where the foot has no geometry)."""
    sk = motion.skeleton
    idx = [sk.index(fp.joint) for fp in sk.foot_points]
    low = ground.signed_distance(np.asarray(motion.kinematics.lowest_point_positions)[:, idx])
    return np.nan_to_num(np.asarray(heights, float) - low, nan=0.0)


def _body_heights_speeds(motion: Motion, ground: Ground, method: str) -> tuple[np.ndarray, np.ndarray]:
    """``(heights above ground (T, L), speeds (T, L))`` of the lowest points of :attr:`Skeleton.body_contact_links`."""
    idx = [motion.skeleton.index(n) for n in motion.skeleton.body_contact_links]
    _, h, speed = _point_heights_speeds(motion, ground, method,
                                        np.asarray(motion.kinematics.lowest_point_positions)[:, idx])
    return h, speed


def _contact_runs(enter: np.ndarray, stay: np.ndarray, config: ContactConfig, fps: float) -> np.ndarray:
    """(T, P) contact mask from (T, P) enter / stay conditions: hysteresis, then ``config``'s minimum durations."""
    mask = _hysteresis(enter, stay)
    min_len = max(1, int(round(config.min_duration * fps)))
    min_gap = max(1, int(round(config.min_gap * fps)))
    return np.stack([_clean_runs(mask[:, j], min_len, min_gap) for j in range(mask.shape[1])], axis=1)


def _detect(motion: Motion, ground: Ground, config: ContactConfig, probabilities: np.ndarray | None = None,
            evidence=None) -> tuple[np.ndarray, np.ndarray]:
    """(T, P) contact mask and label confidence; ``probabilities`` (T, P) from an estimator (``nan``: none) are
    soft evidence as :class:`motionfix.contact_evidence.ContactEvidence` describes."""
    _, h, speed = _point_heights_speeds(motion, ground, config.derivative_method)
    swinging = np.maximum(h, 0.0) * speed > config.swing
    can_touch = (_sole_gaps(motion, ground, h) <= config.sole_gap) & ~swinging
    enter = (h < config.height_on) & (speed < config.speed_on) & can_touch
    stay = (h < config.height_off) & (speed < config.speed_off) & can_touch
    ch = np.clip(1.0 - np.maximum(h, 0.0) / config.height_off, 0.0, 1.0)
    cs = np.clip(1.0 - speed / config.speed_off, 0.0, 1.0)
    likelihood = np.sqrt(ch * cs)
    if probabilities is not None:
        from .contact_evidence import ContactEvidence

        ev = evidence or ContactEvidence()
        p = np.asarray(probabilities, float)
        known = np.isfinite(p)
        p0 = np.where(known, p, 0.5)
        reachable = (h < ev.max_height) & can_touch
        enter = np.where(known, (enter & (p0 >= ev.veto)) | ((p0 >= ev.enter) & reachable & (speed < config.speed_off)),
                         enter)
        stay = np.where(known, (stay & (p0 >= ev.veto)) | ((p0 >= ev.stay) & reachable), stay)
        likelihood = np.where(known, 0.5 * (likelihood + p0), likelihood)
    mask = _contact_runs(enter, stay, config, motion.fps)
    conf = np.where(mask, likelihood, 1.0 - likelihood) * motion.confidence[:, None]
    return mask, conf


class GroundNote(str):
    """A note of :func:`estimate_ground`: the human-readable text (it is a ``str``) and a machine-readable ``kind``,
    ``"no_stance"`` (no stance frames: a level floor assumed under the lowest foot point) or ``"fitted"`` (the ground
    fitted to stance points). Callers test ``note.kind``, never the wording."""

    kind: str

    def __new__(cls, text: str, kind: str = "") -> "GroundNote":
        note = super().__new__(cls, text)
        note.kind = kind
        return note


def estimate_ground(motion: Motion, config: ContactConfig = ContactConfig()) -> tuple[PlaneGround, list[str]]:
    """Estimate the floor from the motion itself (two passes; see the module docstring).

    Returns ``(ground, notes)``, the notes :class:`GroundNote` strings. Falls back to a level floor under the lowest
    foot point, with a ``"no_stance"`` note, when no stance frames are found (a swimmer, a flip).
    """
    pts, h, speed = _point_heights_speeds(motion, PlaneGround.flat(0.0), config.derivative_method)
    notes = []
    # provisional floor: the low end of the heights of slow foot points (stance candidates), robust to a few sunk or
    # raised outliers; without slow points, a low quantile of the body's lowest points (hands and knees count)
    slow = speed < config.speed_on
    if slow.sum() >= 3:
        floor0 = float(np.quantile(h[slow], 0.25))
    else:
        floor0 = float(np.quantile(np.asarray(motion.kinematics.lowest_points).min(axis=1), 0.05))
    mask, conf = _detect(motion, PlaneGround.flat(floor0), config)
    if not mask.any():
        notes.append(GroundNote(f"no stance frames found; ground assumed level at y={floor0:.3f} m", "no_stance"))
        return PlaneGround.flat(floor0), notes
    if config.fit_tilt:
        g = fit_ground(pts[mask], weights=np.maximum(conf[mask], 1e-3), level=None)
    else:
        # stance heights deviate one way (heel or toe lifting at the ends of a stance), so a low quantile, not a
        # symmetric fit, finds the floor the soles rest on
        g = PlaneGround.flat(float(np.quantile(pts[mask][:, 1], 0.25)))
    notes.append(GroundNote(f"ground fitted to {int(mask.sum())} stance points: {g!r}", "fitted"))
    return g, notes


def _pushes(h: np.ndarray, speed: np.ndarray, config: ContactConfig) -> np.ndarray:
    """Where a point (a body link's lowest point, or a foot point outside the stance schedule) may push the ground:
    below ``config.body_height`` above it and slower than ``config.body_speed``, or touching it (below
    ``config.touch_height``) at any speed."""
    return ((h < config.body_height) & (speed < config.body_speed)) | (h < config.touch_height)


def _footless(skeleton) -> np.ndarray:
    """(L,) bool over :attr:`Skeleton.body_contact_links`: the links whose subtree holds no foot (arms, chest,
    neck), which may rest on the ground a little above their geometry (``ContactConfig.rest_height``)."""
    carrying = skeleton.subtree[:, skeleton.indices(skeleton.feet.values())].any(axis=1)
    return ~carrying[skeleton.indices(skeleton.body_contact_links)]


def _body_pushes(motion: Motion, h: np.ndarray, speed: np.ndarray, config: ContactConfig) -> np.ndarray:
    """(T, L) where the body links of :func:`_body_heights_speeds` touch the ground (:func:`_pushes`, and the
    links without a foot below ``config.rest_height`` and slower than ``config.rest_speed``)."""
    resting = _footless(motion.skeleton)[None] & (h < config.rest_height) & (speed < config.rest_speed)
    return _pushes(h, speed, config) | resting


def detect_contacts(motion: Motion, ground: Ground | None = None, config: ContactConfig = ContactConfig(), *,
                    probabilities: np.ndarray | None = None, evidence=None) -> ContactSchedule:
    """Detect the contact schedule of ``motion``'s foot points against ``ground`` (estimated if ``None``).

    Args:
        probabilities: (T, P) estimator contact probabilities over :attr:`Skeleton.foot_points` (``nan`` where
            there is none; :func:`motionfix.contact_evidence.load_contact_probabilities` reads them from a file),
            combined with the geometric test as ``evidence`` (a
            :class:`~motionfix.contact_evidence.ContactEvidence`, default thresholds) says.
    """
    notes: list[str] = []
    points = tuple(p.name for p in motion.skeleton.foot_points)
    if probabilities is not None and np.shape(probabilities) != (motion.n_frames, len(points)):
        raise ValueError(f"contact probabilities must have shape ({motion.n_frames}, {len(points)}), got "
                         f"{np.shape(probabilities)}")
    if ground is None:
        ground, notes = estimate_ground(motion, config)
    mask, conf = _detect(motion, ground, config, probabilities, evidence)
    source = "detected"
    if probabilities is not None:
        source = "detected+probabilities"
        notes.append(f"estimator contact probabilities used as evidence for "
                     f"{int(np.isfinite(np.asarray(probabilities)).any(axis=0).sum())} of {len(points)} foot points")
    if not mask.any():
        notes.append("no foot contact detected (flight, swimming or the feet far from the ground)")
    return ContactSchedule(points, mask, conf, source, tuple(notes))


#: over a standing foot the lowest point of the shin is about 5 cm up; a foot point less than this far below every
#: other link's lowest point (m) may share the load with a knee or a hand
_STANDING_GAP = 0.03


def restore_missed_stance(motion: Motion, schedule: ContactSchedule, ground: Ground,
                          config: ContactConfig = ContactConfig(), *, min_fall: float = 1.0 / 3.0,
                          min_duration: float = 0.15, max_height: float = 0.12,
                          body: np.ndarray | None = None) -> tuple[ContactSchedule, list[tuple[int, int]]]:
    """``schedule`` with the stances hidden in implausible flights restored (module docstring).

    A flight (a run of frames with no point of ``schedule`` in contact) at least ``min_duration`` s long is
    implausible when a parabola fitted to ``motion``'s CoM height over it accelerates downwards with less than
    ``min_fall`` x g, and no body link touches the ground there (``body``: (T,) bool, default
    :func:`detect_body_contacts`). Within such a flight, a foot point enters contact where it is within
    ``config.height_on`` of the frame's lowest foot point and at most ``config.speed_on`` faster than the frame's
    slowest one, and stays while within ``config.height_off`` and ``config.speed_off``; ``config``'s minimum
    durations apply. Only frames whose lowest foot point is at most ``max_height`` above ``ground`` and at least
    3 cm below the lowest point of every other link (a leg that stands) take part. Use it on a low-pass motion
    (speeds and the fit are taken as they are).

    Returns:
        ``(schedule, flights)``: the new schedule (the input one when nothing changed; restored point-frames have
        confidence 0.5) and the ``(start, stop)`` frame ranges of the implausible flights (whether or not a stance
        was found in them).
    """
    mask = np.asarray(schedule.mask, bool)
    if mask.shape != (motion.n_frames, len(motion.skeleton.foot_points)):
        raise ValueError(f"contact mask must have shape {(motion.n_frames, len(motion.skeleton.foot_points))} "
                         f"(frames, foot points), got {mask.shape}")
    if not 0.0 < min_fall <= 1.0:
        raise ValueError(f"min_fall must be in (0, 1], got {min_fall}")
    n_min = max(3, int(round(min_duration * motion.fps)))
    runs = [(a, b) for a, b in true_runs(~mask.any(axis=1)) if b - a >= n_min]
    if not runs:
        return schedule, []
    _, h, speed = _point_heights_speeds(motion, ground, config.derivative_method)
    h_body, speed_body = _body_heights_speeds(motion, ground, config.derivative_method)
    body = (_body_pushes(motion, h_body, speed_body, config).any(axis=1) if body is None
            else np.asarray(body, bool))
    body_low = np.nan_to_num(np.asarray(h_body, float), nan=np.inf).min(axis=1)
    sole = _sole_gaps(motion, ground, h) <= config.sole_gap
    com_y = np.asarray(motion.kinematics.com)[:, UP_AXIS]
    out = mask.copy()
    flights = []
    for a, b in runs:
        if body[a:b].any():
            continue
        if com_fall(com_y[a:b], motion.dt) >= min_fall * G:
            continue
        flights.append((a, b))
        low = h[a:b].min(axis=1, keepdims=True)
        rel = h[a:b] - low
        # speeds relative to the frame's slowest foot point: an estimate that floats often drifts as a whole too
        slow = speed[a:b] - speed[a:b].min(axis=1, keepdims=True)
        # a foot carries the body only where it stands below the rest of it: near a hand or a knee, the body may
        # rest on those (a crawl, getting up)
        near = (low <= max_height) & (body_low[a:b, None] - low >= _STANDING_GAP) & sole[a:b]
        enter = near & (rel < config.height_on) & (slow < config.speed_on)
        stay = near & (rel < config.height_off) & (slow < config.speed_off)
        out[a:b] |= _contact_runs(enter, stay, config, motion.fps)
    if not (out != mask).any():
        return schedule, flights
    conf = np.where(out & ~mask, 0.5, schedule.confidence)
    note = f"stance restored in {len(flights)} flight(s) whose CoM does not fall freely"
    return ContactSchedule(schedule.points, out, conf, schedule.source, schedule.notes + (note,)), flights


def detect_body_contacts(motion: Motion, ground: Ground | None = None, config: ContactConfig = ContactConfig()
                         ) -> ContactSchedule:
    """Where links other than the feet touch the ground (module docstring): a :class:`ContactSchedule` whose points
    are :attr:`Skeleton.body_contact_links` (link names), ``mask`` (T, L). ``ground`` defaults to the estimated one."""
    if ground is None:
        ground, _ = estimate_ground(motion, config)
    links = motion.skeleton.body_contact_links
    h, speed = _body_heights_speeds(motion, ground, config.derivative_method)
    mask = _body_pushes(motion, h, speed, config)
    conf = np.clip(1.0 - np.maximum(h, 0.0) / config.body_height, 0.0, 1.0)
    conf = np.where(mask & (h >= config.body_height), 0.5, conf) * motion.confidence[:, None]  # resting: 0.5
    return ContactSchedule(links, mask, np.where(mask, conf, 1.0 - conf), "detected-body")


def detect_support(motion: Motion, ground: Ground | None = None, config: ContactConfig = ContactConfig(),
                   contacts=None) -> ContactSchedule:
    """The foot points that may push the ground (module docstring): ``contacts`` (a :class:`ContactSchedule` or
    (T, P) mask over :attr:`Skeleton.foot_points`; detected on ``motion`` when ``None``) plus every point below
    ``config.body_height`` above ``ground`` (estimated when ``None``) and slower than ``config.body_speed``.
    Source ``"support"``; the added point-frames have confidence 0.5."""
    if ground is None:
        ground, _ = estimate_ground(motion, config)
    if contacts is None:
        contacts = detect_contacts(motion, ground, config)
    names = tuple(p.name for p in motion.skeleton.foot_points)
    stance = np.asarray(getattr(contacts, "mask", contacts), dtype=bool)
    if stance.shape != (motion.n_frames, len(names)):
        raise ValueError(f"contact mask must have shape {(motion.n_frames, len(names))} (frames, foot points), "
                         f"got {stance.shape}")
    _, h, speed = _point_heights_speeds(motion, ground, config.derivative_method)
    near = _pushes(h, speed, config)
    return ContactSchedule(names, stance | near, np.where(stance, 1.0, np.where(near, 0.5, 0.0)), "support")


def load_overrides(path: str | Path) -> dict:
    """Read a contact override file (JSON or TOML).

    Schema: ``{"contact": {point: [[start, stop], ...]}, "no_contact": {point: [[start, stop], ...]}}``; ``point``
    is a foot point name (``left_heel``) or a side (``left``: both its points); frames are ``start`` inclusive,
    ``stop`` exclusive.
    """
    from .errors import FormatError
    from .fileio import check_input_file

    p = check_input_file(path)
    text = p.read_text(encoding="utf-8")
    try:
        if p.suffix.lower() == ".toml":
            import tomllib

            return tomllib.loads(text)
        return json.loads(text)
    except Exception as e:  # noqa: BLE001 - any parse error is the user's file
        raise FormatError(p, f"cannot parse contact overrides: {e}") from None


def apply_overrides(schedule: ContactSchedule, overrides: Mapping | str | Path) -> ContactSchedule:
    """The schedule with user frame ranges forced on (``contact``) or off (``no_contact``).

    Raises ``ValueError`` for unknown point names, ranges outside the clip, empty ranges, and contradictory overrides
    (a frame both forced on and forced off for the same point).
    """
    if isinstance(overrides, (str, Path)):
        overrides = load_overrides(overrides)
    unknown_keys = set(overrides) - {"contact", "no_contact"}
    if unknown_keys:
        raise ValueError(f"contact overrides: unknown sections {sorted(unknown_keys)} (use 'contact', 'no_contact')")
    n = schedule.n_frames
    force = {}
    for section, value in (("contact", True), ("no_contact", False)):
        for name, runs in dict(overrides.get(section, {})).items():
            sides = {p.rsplit("_", 1)[0] for p in schedule.points}
            targets = [p for p in schedule.points if p.startswith(name + "_")] if name in sides else [name]
            for t in targets:
                schedule.index(t)  # raises for unknown names
            for run in runs:
                if len(run) != 2:
                    raise ValueError(f"contact overrides: {section}.{name}: expected [start, stop], got {run}")
                a, b = int(run[0]), int(run[1])
                if not (0 <= a < b <= n):
                    raise ValueError(f"contact overrides: {section}.{name}: range [{a}, {b}) outside the clip's "
                                     f"{n} frames or empty")
                for t in targets:
                    for f in range(a, b):
                        prev = force.get((t, f))
                        if prev is not None and prev != value:
                            raise ValueError(f"contradictory contact overrides for {t} at frame {f}: both "
                                             "'contact' and 'no_contact'")
                        force[(t, f)] = value
    mask = schedule.mask.copy()
    conf = schedule.confidence.copy()
    for (t, f), value in force.items():
        j = schedule.index(t)
        mask[f, j] = value
        conf[f, j] = 1.0
    return ContactSchedule(schedule.points, mask, conf, "detected+overrides",
                           schedule.notes + (f"{len(force)} point-frames set by user overrides",))
