"""Flight: ballistic fits of flight runs (:func:`flight_phases`) and the ballistic pass (:func:`ballistic_flight`)
that translates each run onto the parabola through its take-off and landing CoM."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motionfix.contacts import com_fall, true_runs
from motionfix.conventions import GRAVITY, G, UP_AXIS
from motionfix.ground import Ground
from motionfix.motion import Motion

from .config import DynamicsConfig

__all__ = ["FlightPhase", "flight_phases", "ballistic_flight", "ballistic_within_limits", "penetration"]


@dataclass(frozen=True)
class FlightPhase:
    """A run of frames without contact: ``start``..``stop`` (exclusive) and the largest distance (m) of the CoM from
    the best ballistic parabola ``c0 + v0 t + g t^2 / 2`` (gravity fixed, ``c0`` and ``v0`` fitted)."""

    start: int
    stop: int
    error: float


def flight_phases(com: np.ndarray, flight: np.ndarray, dt: float, min_frames: int = 3) -> list[FlightPhase]:
    """Ballistic fit of every flight run of at least ``min_frames`` frames.

    Args:
        com: (T, 3) CoM, m.
        flight: (T,) bool, frames with no contact force.
        dt: frame duration, s.
    """
    com = np.asarray(com, float)
    flight = np.asarray(flight, bool)
    out = []
    for a, b in true_runs(flight):
        if b - a < min_frames:
            continue
        t = np.arange(b - a) * dt
        free = com[a:b] - 0.5 * GRAVITY[None] * t[:, None] ** 2
        basis = np.stack([np.ones_like(t), t], axis=1)
        coef, *_ = np.linalg.lstsq(basis, free, rcond=None)
        err = np.linalg.norm(free - basis @ coef, axis=1).max()
        out.append(FlightPhase(int(a), int(b), float(err)))
    return out


def _depth(links: np.ndarray, low: np.ndarray, ground: Ground) -> float:
    """Largest depth (m, >= 0) below ``ground`` of links at ``links`` (T, J, 3) whose geometry reaches down to heights
    ``low`` (T, J) (+inf: no geometry); raises ``ValueError`` for a link over no terrain face."""
    floor = np.asarray(ground.height(links[..., [0, 2]]), float)
    return float(np.max(np.where(np.isfinite(low), floor - low, 0.0), initial=0.0))


def ballistic_flight(motion: Motion, flight: np.ndarray, ground: Ground | None = None, *, keep_depth: float = 0.0,
                     max_shift: float = float("inf"), falling_shift: float | None = None,
                     min_fall: float = 1.0 / 3.0) -> tuple[Motion, tuple[str, ...]]:
    """Translate the whole body in every flight run so that its CoM follows a ballistic parabola exactly.

    In flight nothing pushes, so the CoM must fall freely; the pose does not matter. Each run of ``flight`` frames
    ``a .. b-1`` between two frames with contact is moved rigidly (root translation only) onto the parabola
    ``c(t) = c_{a-1} + v (t - t_{a-1}) + g (t - t_{a-1})^2 / 2`` through the CoM at the contact frames ``a-1`` and
    ``b`` (gravity and both ends fixed, so ``v`` is determined); a run at the start or end of the clip has one such
    frame and the velocity that fits its CoM best. With the three-point stencil of :mod:`motionfix.derivatives` every
    flight frame then has a CoM acceleration of exactly ``g`` (zero residual force), and since only the root moves,
    root-aligned joint positions and accelerations (MPJPE, acceleration error) do not change at all; the take-off and
    landing frames take the velocity change, where contact forces act.

    A run whose translation would put any link deeper into the ground than ``keep_depth`` (and deeper than before), or
    be longer than ``max_shift`` along any axis (inside the stage its ``max_com_shift``, the bound of its own CoM
    correction: a parabola farther than that from the CoM is not the motion given), is left as it is, with a note.
    A run whose own CoM height falls freely already (its least-squares parabola, :func:`motionfix.contacts.com_fall`,
    falls with at least ``min_fall`` x g: a real jump whose apex or timing the estimate got wrong, not a missed
    stance) may move up to ``falling_shift`` instead (``None``: ``max_shift`` for every run).
    A clip with no contact at all is returned unchanged (nothing to anchor a parabola to).

    Args:
        motion: the motion.
        flight: (T,) bool, frames where no contact force may act.
        ground: the ground (default: level floor ``y = 0``).
        keep_depth: allowed penetration, m.
        max_shift: largest translation per axis, m.
        falling_shift: largest translation per axis of a run whose CoM falls freely (at least ``min_fall`` x g), m.
        min_fall: share of g above which a run's CoM falls freely (used with ``falling_shift`` only).

    Returns:
        ``(motion, notes)``: the motion with its flight runs moved (``motion`` itself if none moved) and a note for
        every run left as it was.
    """
    from motionfix.ground import PlaneGround

    flight = np.asarray(flight, bool)
    n = motion.n_frames
    if flight.shape != (n,):
        raise ValueError(f"flight mask must have shape ({n},) (frames), got {flight.shape}")
    ground = PlaneGround.flat(0.0) if ground is None else ground
    fk = motion.kinematics
    com = np.asarray(fk.com)
    links = np.asarray(fk.positions)  # (T, J, 3)
    low = np.asarray(fk.lowest_points)  # (T, J), +inf without geometry
    shift = np.zeros((n, 3))
    notes = []
    for a, b in true_runs(flight):
        if a == 0 and b == n:
            continue
        if a > 0 and b < n:  # both ends anchored: the parabola is determined
            s = (np.arange(a, b) - (a - 1)) * motion.dt
            span = (b - (a - 1)) * motion.dt
            start = com[a - 1]
            v = (com[b] - start - 0.5 * GRAVITY * span ** 2) / span
        else:  # one end: the best velocity from that anchor
            anchor = a - 1 if a > 0 else b
            s = (np.arange(a, b) - anchor) * motion.dt
            start = com[anchor]
            free = com[a:b] - start - 0.5 * GRAVITY[None] * s[:, None] ** 2
            v = (s @ free) / float(s @ s)
        d = start + s[:, None] * v + 0.5 * GRAVITY[None] * s[:, None] ** 2 - com[a:b]  # (b - a, 3)
        away = float(np.abs(d).max())
        limit = max_shift
        if falling_shift is not None and b - a >= 3 and com_fall(com[a:b, UP_AXIS], motion.dt) >= min_fall * G:
            limit = max(max_shift, falling_shift)
        if away > limit:
            notes.append(f"flight frames {a}-{b - 1} not made ballistic: the parabola is up to {away * 100:.1f} cm "
                         f"from the CoM (limit {limit * 100:.1f} cm)")
            continue
        try:
            before = _depth(links[a:b], low[a:b], ground)
            after = _depth(links[a:b] + d[:, None], low[a:b] + d[:, UP_AXIS, None], ground)
        except ValueError as e:  # moved over no terrain face
            notes.append(f"flight frames {a}-{b - 1} not made ballistic: {e}")
            continue
        if after > max(keep_depth, before) + 1e-9:
            notes.append(f"flight frames {a}-{b - 1} not made ballistic: the parabola would put the body "
                         f"{after * 1000:.1f} mm into the ground")
            continue
        shift[a:b] = d
    if not shift.any():
        return motion, tuple(notes)
    return motion.replace(root_position=np.asarray(motion.root_position) + shift), tuple(notes)


def ballistic_within_limits(motion: Motion, flight: np.ndarray, ground: Ground, config: DynamicsConfig):
    """:func:`ballistic_flight` with the stage's limits from ``config``: ``keep_depth``, ``max_com_shift``, and
    ``flight_shift`` for a run whose CoM falls with at least ``flight_fall`` x g (none when that is 0)."""
    return ballistic_flight(motion, flight, ground, keep_depth=config.keep_depth, max_shift=config.max_com_shift,
                            falling_shift=config.flight_shift if config.flight_fall > 0 else None,
                            min_fall=config.flight_fall)


def penetration(motion: Motion, ground: Ground) -> float:
    """Largest depth (m, >= 0) of any link's collision geometry below ``ground`` under the link (0 where a link is
    over no terrain face: then only the feet's terrain is measured, by the stage itself)."""
    fk = motion.kinematics
    try:
        return _depth(np.asarray(fk.positions), np.asarray(fk.lowest_points), ground)
    except ValueError:  # a link over no terrain face: measure against the feet's terrain only
        return 0.0
