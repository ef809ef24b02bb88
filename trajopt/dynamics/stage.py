"""The stage that ties the dynamics pieces together: :func:`solve_dynamics` (problem, QP, re-fit, iterations,
quality gate, ballistic flight; see :mod:`trajopt.dynamics`).

One solve (:func:`_solve_once`) runs as named steps over a shared :class:`_Context`: :func:`_candidates` (where a
force may act), :func:`_pins` (what the re-fit holds), :func:`_iterate` (QP and re-fit, keeping the :class:`_Best`
motion), :func:`_gate` (the quality gate) and :func:`_ballistic_pass`; each returns a small frozen dataclass.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from motionfix.arrays import read_only as _ro
from motionfix.contacts import ContactSchedule
from motionfix.conventions import GRAVITY, G
from motionfix.ground import Ground
from motionfix.motion import Motion

from .config import MIN_FRAMES, TIGHT_REFIT_SIGMA, DynamicsConfig, DynamicsStatus
from .flight import ballistic_within_limits, flight_phases
from .problem import CentroidalProblem, residual
from .qp import CentroidalSolution, solve_centroidal
from .quality import keep_quality
from .refit import (_BODY_POINT_WEIGHT, _body_points, _heights, _point_targets, _points_world, _swing_follow,
                    refit_com, sole_points)
from .result import DynamicsResult, _flight_mask
from .schedule import _timed_schedule, _timing_candidates

if TYPE_CHECKING:
    from motionfix.centroidal import Centroidal, DynamicsResidual

__all__ = ["solve_dynamics"]


def solve_dynamics(motion: Motion, contacts: ContactSchedule | None = None, ground: Ground | None = None,
                   config: DynamicsConfig = DynamicsConfig(), *, check=None) -> DynamicsResult:
    """Make ``motion`` consistent with centroidal dynamics under its contacts (see :mod:`trajopt.dynamics`).

    Where the quality gate scaled the correction down to ``s`` < 1 and the residual is above
    ``config.tighten_above``, ``config.tighten`` solves once more with the correction priced ``1 / s^2`` higher and a
    stiffer re-fit (within what is left of ``config.time_limit``) and keeps the result with less residual.

    Args:
        motion: usually the kinematic stage's output (smooth, feet locked).
        contacts: the contact schedule (detected on ``motion`` against ``ground`` when ``None``).
        ground: a :class:`~motionfix.ground.Ground` (plane or :class:`trajopt.terrain.MeshGround`); estimated from
            the motion when ``None``.
        config: :class:`DynamicsConfig`.
        check: optional ``motion -> str``, why a re-fitted motion is not acceptable (``""`` if it is); the quality
            gate (:func:`keep_quality`) scales a correction it rejects down, as one beyond the gate's limits
            (inside ``trajopt.clean``: the kinematic guarantees, :func:`trajopt.pipeline.ik_violation`).

    Returns:
        :class:`DynamicsResult`; ``motion`` unchanged where the status is ``"skipped"``, ``"failed"`` or
        ``"infeasible"`` for lack of contacts. Never raises for physically infeasible input: the status says what
        happened.

    Raises:
        ValueError: a contact schedule that does not match the motion.
    """
    t0 = time.perf_counter()
    if motion.n_frames < MIN_FRAMES:
        return _skipped(motion, contacts)
    setup = _prepare(motion, contacts, ground, config)
    first = _solve_once(motion, setup, config, check, t0)
    scale = first.correction_scale
    left = config.time_limit - (time.perf_counter() - t0)
    if not (config.tighten and 0.0 < scale < 1.0 and first.status in ("converged", "infeasible")
            and first.mean_residual_share > config.tighten_above):
        return first
    if left <= 0:  # the result then depends on the machine's speed: say so
        return dataclasses.replace(first, warnings=first.warnings + (
            f"the second, tightened solve was skipped: the time limit ({config.time_limit:g} s) was used up",))

    def or_tight(sigma):
        return TIGHT_REFIT_SIGMA if sigma is None else sigma

    tight = dataclasses.replace(config, com_sigma=config.com_sigma * scale,
                                shift_accel_sigma=config.shift_accel_sigma * scale, time_limit=left,
                                refit_root_sigma=or_tight(config.refit_root_sigma),
                                refit_hanging_sigma=or_tight(config.refit_hanging_sigma))
    again = _solve_once(motion, setup, tight, check, time.perf_counter())
    better = again.status in ("converged", "infeasible") and again.mean_residual_share < first.mean_residual_share
    kept = again if better else first
    note = (f"solved again with the correction priced {1 / scale ** 2:.0f}x higher and a stiffer re-fit (the gate "
            f"kept {scale:.0%} of the first): residual {first.mean_residual_share:.1%} -> "
            f"{again.mean_residual_share:.1%} of body weight, {'kept' if better else 'not kept'}"
            + ("" if again.status in ("converged", "infeasible") else f" (it ended {again.status})"))
    return dataclasses.replace(kept, seconds=time.perf_counter() - t0, warnings=kept.warnings + (note,))


def _skipped(motion: Motion, contacts: ContactSchedule | None) -> DynamicsResult:
    """The result for a clip shorter than :data:`MIN_FRAMES`: the input, nothing solved."""
    zeros = np.zeros((motion.n_frames, len(motion.skeleton.foot_points), 3))
    com = _ro(motion.kinematics.com)
    schedule = contacts if contacts is not None else ContactSchedule(
        tuple(p.name for p in motion.skeleton.foot_points), np.zeros(zeros.shape[:2], bool))
    nan = np.full(motion.n_frames, np.nan)
    return DynamicsResult(motion, "skipped", com, com, _ro(zeros), _ro(zeros), _ro(np.full((motion.n_frames, 6),
                          np.nan)), _ro(nan), _ro(nan), motion.skeleton.total_mass * G, schedule,
                          warnings=(f"clip of {motion.n_frames} frames is too short for the dynamics stage "
                                    f"(needs {MIN_FRAMES}): skipped",))


@dataclass(frozen=True, eq=False)
class _Setup:
    """What every solve of the stage on one motion shares (:func:`_prepare`); depends on ``config``'s
    ``body_contacts``, ``support`` and ``mu`` only.

    Attributes:
        ground: the ground, as given or estimated.
        contacts: the contact schedule, as given or detected.
        notes: notes on the ground and contacts (the first warnings of every solve).
        terrain_error: why the terrain is not under every foot point (``None`` when it is).
        heights: (T, P) foot point heights above the ground, m (``None`` with a terrain error).
        body: where links other than the feet touch the ground (``None`` off or not detected).
        settled: (T, P) bool, foot points resting near the ground without a lock.
        near: (T, P) bool, ``settled`` where ``config.support`` is on (they push), else all false.
        input_residual: the input's residual with those contacts.
        input_state: the input's centroidal state.
    """

    ground: Ground
    contacts: ContactSchedule
    notes: tuple[str, ...]
    terrain_error: str | None
    heights: np.ndarray | None
    body: ContactSchedule | None
    settled: np.ndarray
    near: np.ndarray
    input_residual: DynamicsResidual
    input_state: Centroidal


def _prepare(motion: Motion, contacts: ContactSchedule | None, ground: Ground | None,
             config: DynamicsConfig) -> _Setup:
    """The stage's set-up on ``motion`` (:class:`_Setup`; raises ``ValueError`` for a schedule that does not match)."""
    from motionfix.centroidal import centroidal
    from motionfix.contacts import detect_body_contacts, detect_contacts, detect_support, estimate_ground

    notes: list[str] = []
    if ground is None:
        ground, found = estimate_ground(motion)
        notes += found
    if contacts is None:
        contacts = detect_contacts(motion, ground)
    names = tuple(p.name for p in motion.skeleton.foot_points)
    if contacts.mask.shape != (motion.n_frames, len(names)) or tuple(contacts.points) != names:
        raise ValueError(f"contact schedule has points {contacts.points} and {contacts.n_frames} frames; the motion "
                         f"has {motion.n_frames} frames and foot points {names}")
    # terrain must be under every point that may touch it
    terrain_error = heights = None
    try:
        heights = _heights(ground, np.asarray(motion.kinematics.foot_points))
    except ValueError as e:
        terrain_error = str(e)
    body = None
    if config.body_contacts and terrain_error is None:
        try:
            body = detect_body_contacts(motion, ground)
        except ValueError as e:  # a link over no terrain face
            notes.append(f"body contacts not detected ({e}): only the feet push")
    # foot points that push without a lock (pivoting, sliding: motionfix.contacts.detect_support), as the metric has
    settled = (np.zeros(contacts.mask.shape, bool) if terrain_error is not None else
               detect_support(motion, ground, contacts=np.zeros(contacts.mask.shape, bool)).mask)
    near = settled if config.support else np.zeros(contacts.mask.shape, bool)
    state = centroidal(motion)
    input_residual = residual(motion, np.asarray(contacts.mask, bool) | near, None if terrain_error else ground,
                              mu=config.mu, body_contacts=body, state=state)
    return _Setup(ground, contacts, tuple(notes), terrain_error, heights, body, settled, near, input_residual, state)


# ---- one solve, in named steps ------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class _Context:
    """What the steps of one solve share: its input, set-up and config, its clock (``t_start``, ``deadline``:
    ``time.perf_counter`` values) and its ``warnings`` so far (a list the steps append to, in order)."""

    motion: Motion
    setup: _Setup
    config: DynamicsConfig
    t_start: float
    deadline: float
    warnings: list

    @property
    def com_ref(self) -> np.ndarray:
        """(T, 3) the input's CoM, m."""
        return np.asarray(self.motion.kinematics.com)

    @property
    def zero_forces(self) -> np.ndarray:
        """(T, P, 3) zeros, one per foot point."""
        return np.zeros(np.asarray(self.motion.kinematics.foot_points).shape)

    def pushing(self, schedule: ContactSchedule) -> np.ndarray:
        """(T, P) bool, foot points that may push under ``schedule``: its own and the supporting ones."""
        return np.asarray(schedule.mask, bool) | self.setup.near

    def residual_of(self, motion: Motion, schedule: ContactSchedule) -> DynamicsResidual:
        """The residual of ``motion`` with the points ``schedule`` lets push (and the body contacts)."""
        return residual(motion, self.pushing(schedule), self.setup.ground, mu=self.config.mu,
                        body_contacts=self.setup.body)

    def result(self, out_motion: Motion, status: DynamicsStatus, schedule: ContactSchedule, planned: np.ndarray,
               iters: int, extra: tuple[str, ...] = (), res_given=None, ballistic=None) -> DynamicsResult:
        """The :class:`DynamicsResult` of ``out_motion`` (its residual measured unless ``res_given``; the input's
        own where it is the input), with the warnings so far and ``extra``."""
        setup, motion = self.setup, self.motion
        res = res_given
        if res is None:
            res = setup.input_residual if out_motion is motion else self.residual_of(out_motion, schedule)
        phases = tuple(flight_phases(out_motion.kinematics.com, _flight_mask(self.pushing(schedule), setup.body),
                                     motion.dt))
        return DynamicsResult(
            motion=out_motion, status=status, com=_ro(out_motion.kinematics.com), com_input=_ro(self.com_ref),
            contact_forces=_ro(res.contact_forces), planned_forces=_ro(planned), residual=_ro(res.residual),
            residual_share=_ro(res.force_share), input_residual_share=_ro(setup.input_residual.force_share),
            body_weight=motion.skeleton.total_mass * G, contacts=schedule, flight=phases, iterations=iters,
            seconds=time.perf_counter() - self.t_start, warnings=tuple(self.warnings) + tuple(extra),
            body_contacts=setup.body, body_forces=None if setup.body is None else _ro(res.body_forces),
            support=_ro(setup.near & ~schedule.mask, bool), ballistic=ballistic)

    def kept_input(self, status: DynamicsStatus, why: str) -> DynamicsResult:
        """The result that keeps the input motion, with ``why`` as its last warning."""
        return self.result(self.motion, status, self.setup.contacts, self.zero_forces, 0, (why,))


@dataclass(frozen=True, eq=False)
class _Candidates:
    """Where a contact force may act (:func:`_candidates`).

    Attributes:
        allowed: (T, P) bool, foot points that may push (schedule, timing and relabel candidates, support).
        optional: (T, P) bool, the priced candidates among them.
        touching: the body links that touch the ground somewhere in the clip (only these enter the QP and re-fit).
        body_allowed: (T, len(touching)) bool, where each of them touches.
    """

    allowed: np.ndarray
    optional: np.ndarray
    touching: tuple[str, ...]
    body_allowed: np.ndarray


@dataclass(frozen=True, eq=False)
class _Pins:
    """The pose re-fit's pinned points (:func:`_pins`): ``points`` ``(joint, offset)`` pairs (the foot points, a sole
    corner per foot with ``rigid_feet``, then the touching body links' lowest points), their input positions
    ``world`` (T, K, 3) m, how much each follows the CoM correction ``follow`` (T, K) in [0, 1], its weight
    ``weight`` (T, K) in [0, 1], and ``groups`` (K,) labels of the points that move as one foot."""

    points: tuple
    world: np.ndarray
    follow: np.ndarray
    weight: np.ndarray
    groups: np.ndarray

    def targets(self, shift: np.ndarray, ground: Ground, config: DynamicsConfig) -> np.ndarray:
        """(T, K, 3) the points' targets for the CoM correction ``shift`` (T, 3), m (:func:`_point_targets`)."""
        return _point_targets(self.world, self.follow, shift, ground, groups=self.groups, deep=config.keep_depth,
                              low=0.03 if config.rigid_feet else 0.0)

    def refit_options(self, config: DynamicsConfig) -> dict:
        """The keyword arguments of :func:`refit_com` for these points."""
        return dict(iterations=int(config.refit_iterations), tolerance=config.refit_tolerance, points=self.points,
                    point_weights=self.weight, root_rotation_sigma=config.refit_root_sigma,
                    hanging_sigma=config.refit_hanging_sigma, smooth_hz=config.refit_smooth_hz)


@dataclass(frozen=True, eq=False)
class _Best:
    """The re-fitted motion with the least residual so far (the input until one beats it).

    Attributes:
        share: its mean residual force, bw.
        motion: the motion.
        planned: (T, P, 3) the QP's foot forces for it, N (zeros for the input).
        schedule: the contact schedule after timing shifts.
        residual: its :class:`~motionfix.centroidal.DynamicsResidual`.
        com_target: (T, 3) the CoM it was re-fitted to, m.
        change: (T, n_dof) the re-fit's total DoF change (``None`` for the input).
    """

    share: float
    motion: Motion
    planned: np.ndarray
    schedule: ContactSchedule
    residual: DynamicsResidual
    com_target: np.ndarray
    change: np.ndarray | None


@dataclass(frozen=True, eq=False)
class _Iterated:
    """What the outer iterations left (:func:`_iterate`): the best motion, the status so far, the iterations done and
    the last QP solution (``None`` when none finished)."""

    best: _Best
    status: DynamicsStatus
    iterations: int
    solution: CentroidalSolution | None


@dataclass(frozen=True, eq=False)
class _Kept:
    """The motion a step keeps, with its QP forces ``planned`` (T, P, 3) N, contact ``schedule``, ``residual`` and
    the ``scale`` of the CoM correction in it (1 full, < 1 scaled by the gate, 0 the input)."""

    motion: Motion
    planned: np.ndarray
    schedule: ContactSchedule
    residual: DynamicsResidual
    scale: float


def _solve_once(motion: Motion, setup: _Setup, config: DynamicsConfig, check, t_start: float) -> DynamicsResult:
    """One run of the stage (:func:`solve_dynamics`, without its tightened second solve) from its set-up, with
    ``config.time_limit`` counted from ``t_start`` (a ``time.perf_counter`` value)."""
    ctx = _Context(motion, setup, config, t_start, t_start + config.time_limit, list(setup.notes))
    if setup.terrain_error is not None:
        return ctx.kept_input("infeasible", f"terrain: {setup.terrain_error}; the dynamics stage needs ground under "
                                            "the feet; kinematic result kept")
    cand = _candidates(ctx)
    flight_share = float((~cand.allowed.any(axis=1) & ~cand.body_allowed.any(axis=1)).mean())
    if not (cand.allowed.any() or cand.body_allowed.any()) or flight_share > config.max_flight_share:
        return ctx.kept_input("infeasible", f"{flight_share:.0%} of frames have no contact to push with (limit "
                                            f"{config.max_flight_share:.0%}); a ballistic CoM would change the motion "
                                            "beyond recognition: kinematic result kept")
    pins = _pins(ctx, cand)
    done = _iterate(ctx, cand, pins)
    if isinstance(done, DynamicsResult):  # the QP solver failed
        return done
    if done.solution is None:
        return ctx.result(motion, done.status if done.status == "time_limit" else "failed", setup.contacts,
                          ctx.zero_forces, 0, ("no QP solve finished within the time limit",))
    kept = _gate(ctx, pins, done.best, check)
    kept, ballistic = _ballistic_pass(ctx, cand, kept, done.best.schedule)
    status = done.status
    res = ctx.result(kept.motion, status, kept.schedule, kept.planned, done.iterations, res_given=kept.residual,
                     ballistic=ballistic)
    if status == "converged" and (res.mean_residual_share > config.tolerance_bw
                                  or res.flight_error > config.flight_tolerance):
        res = ctx.result(kept.motion, "infeasible", kept.schedule, kept.planned, done.iterations,
                         res_given=kept.residual, ballistic=ballistic, extra=(
                             f"residual {res.mean_residual_share:.1%} of body weight left (tolerance "
                             f"{config.tolerance_bw:.0%}), flight parabola error {res.flight_error * 100:.2f} cm",))
    return dataclasses.replace(res, correction_scale=float(kept.scale))


def _candidates(ctx: _Context) -> _Candidates:
    """Where a force may act: the schedule grown by the timing candidates (``timing_shift``, ``timing_height``),
    the relabel candidates (``relabel_height``) and the supporting points (unpriced), and the touching body links."""
    motion, setup, config = ctx.motion, ctx.setup, ctx.config
    allowed, optional = _timing_candidates(setup.contacts, setup.heights,
                                           int(round(config.timing_shift * motion.fps)), config.timing_height)
    if config.relabel_height > 0:
        low = (setup.heights <= config.relabel_height) & ~allowed
        optional = optional | low
        allowed = allowed | low
    near = setup.near
    allowed, optional = allowed | near, optional & ~near  # supporting points push without a price
    body = setup.body
    touching = tuple(n for k, n in enumerate(body.points) if body.mask[:, k].any()) if body is not None else ()
    body_allowed = body.mask_of(list(touching)) if touching else np.zeros((motion.n_frames, 0), bool)
    return _Candidates(allowed, optional, touching, body_allowed)


def _pins(ctx: _Context, cand: _Candidates) -> _Pins:
    """The re-fit's pinned points: foot points (and a sole corner per foot moving as its heel point, with
    ``rigid_feet``), and the touching body links, held softly near their contacts."""
    motion, config = ctx.motion, ctx.config
    sk = motion.skeleton
    n_feet = len(sk.foot_points)
    ramp = max(1, int(round(config.swing_ramp * motion.fps)))
    follow = _swing_follow(cand.allowed, ramp)
    pinned = sole_points(sk) if config.rigid_feet else tuple((fp.joint, np.asarray(fp.offset)) for fp in
                                                             sk.foot_points)
    world = _points_world(motion, pinned)
    heel_of = {fp.joint: k for k, fp in enumerate(sk.foot_points) if fp.kind == "heel"}
    pinned_follow = np.concatenate([follow, follow[:, [heel_of[j] for j, _ in pinned[n_feet:]]]], axis=1)
    groups = (np.unique([j for j, _ in pinned], return_inverse=True)[1] if config.rigid_feet
              else np.arange(len(pinned)))
    weight = np.ones(pinned_follow.shape)
    touching = list(cand.touching)
    if touching:  # a body link that pushes stays where it is while it does (fading out away from its contacts)
        body_follow = _swing_follow(cand.body_allowed, ramp)
        pinned = tuple(pinned) + _body_points(motion, touching)
        world = np.concatenate([world, _points_world(motion, pinned[-len(touching):])], axis=1)
        pinned_follow = np.concatenate([pinned_follow, body_follow], axis=1)
        # held softly (1 mm where the feet have 0.01 mm): many hard points at once conflict and the re-fit diverges
        weight = np.concatenate([weight, _BODY_POINT_WEIGHT * (1.0 - body_follow)], axis=1)
        groups = np.concatenate([groups, groups.max() + 1 + np.arange(len(touching))])
    return _Pins(tuple(pinned), world, pinned_follow, weight, groups)


def _iterate(ctx: _Context, cand: _Candidates, pins: _Pins) -> _Iterated | DynamicsResult:
    """The outer iterations: ``sqp_iterations`` QP solves about the current pose, then the re-fit to the optimised
    CoM, up to ``iterations`` times (fewer once the residual is at most ``stop_below``, or at the deadline). Returns
    the :class:`_Iterated` state, or the ``"failed"`` result where the QP solver raised."""
    from motionfix.centroidal import centroidal, sole_corners

    motion, setup, config = ctx.motion, ctx.setup, ctx.config
    sk = motion.skeleton
    mass = sk.total_mass
    weight = mass * G
    n_feet = len(sk.foot_points)
    com_ref = ctx.com_ref
    refit_options = pins.refit_options(config)
    current = motion
    best = _Best(setup.input_residual.mean_force_share, motion, ctx.zero_forces, setup.contacts,
                 setup.input_residual, com_ref, None)
    status: DynamicsStatus = "converged"
    # the QP's points: the foot points (or the two sole corners beside each, pushing where it may), then the lowest
    # points of the body links (never priced, no timing shifts)
    per_point = 2 if config.sole_corners else 1
    qp_allowed = np.concatenate([np.repeat(cand.allowed, per_point, axis=1), cand.body_allowed], axis=1)
    qp_optional = np.concatenate([np.repeat(cand.optional, per_point, axis=1),
                                  np.zeros(cand.body_allowed.shape, bool)], axis=1)

    def foot_point_forces(forces: np.ndarray) -> np.ndarray:  # (T, per_point P + L, 3) -> (T, P, 3): corners summed
        f = np.asarray(forces)[:, :per_point * n_feet]
        return f.reshape(len(forces), n_feet, per_point, 3).sum(axis=2)

    def foot_contact_points(m: Motion) -> np.ndarray:
        return sole_corners(m) if config.sole_corners else np.asarray(m.kinematics.foot_points)

    force0 = np.where(qp_allowed.any(axis=1)[:, None], -mass * GRAVITY[None], 0.0)
    com0 = com_ref
    iters = 0
    solution = None
    for it in range(int(config.iterations)):
        state = setup.input_state if current is motion else centroidal(current)
        points = np.concatenate([foot_contact_points(current),
                                 current.kinematics.lowest_point_positions[:, sk.indices(list(cand.touching))]],
                                axis=1)
        normals = np.asarray(setup.ground.normal(points[..., [0, 2]]), float)
        for _ in range(int(config.sqp_iterations)):
            left = ctx.deadline - time.perf_counter()
            if left <= 0:
                status = "time_limit"
                break
            problem = CentroidalProblem(mass, motion.dt, com_ref, state.angular_momentum_rate, points, normals,
                                        qp_allowed, qp_optional, com0, force0, config.mu)
            try:
                solution = solve_centroidal(problem, config, time_limit=left)
            except RuntimeError as e:  # CasADi plugin errors
                return ctx.result(motion, "failed", setup.contacts, ctx.zero_forces, it,
                                  (f"QP solver {config.solver}: {e}",))
            if not solution.success:
                ctx.warnings.append(f"QP solver {config.solver} at iteration {it + 1}: {solution.solver_status}")
                if time.perf_counter() >= ctx.deadline:
                    status = "time_limit"
                    break
            com0 = np.asarray(solution.com)
            force0 = np.asarray(solution.forces).sum(axis=1)
        if solution is None:
            break
        if status == "time_limit" and not np.all(np.isfinite(solution.com)):
            break
        point_targets = pins.targets(np.asarray(solution.com) - com_ref, setup.ground, config)
        current, info = refit_com(motion, solution.com, point_targets, **refit_options)
        iters = it + 1
        if info.com_error > 1e-4:
            ctx.warnings.append(f"pose re-fit left a CoM error of {info.com_error * 1000:.2f} mm")
        used = cand.optional & (np.linalg.norm(foot_point_forces(solution.forces), axis=-1) > 1e-3 * weight)
        schedule = _timed_schedule(setup.contacts, used, cand.optional)
        res_now = ctx.residual_of(current, schedule)
        if res_now.mean_force_share < best.share:
            best = _Best(res_now.mean_force_share, current, foot_point_forces(solution.forces), schedule, res_now,
                         np.asarray(solution.com), info.change)
        if status == "time_limit" or res_now.mean_force_share <= config.stop_below:
            break
    return _Iterated(best, status, iters, solution)


def _gate(ctx: _Context, pins: _Pins, best: _Best, check) -> _Kept:
    """The quality gate (:func:`keep_quality`) on the best motion: kept, its CoM correction scaled down (re-fitted
    from the scaled change of the full re-fit, whose targets move almost linearly), or the input kept (also where
    the scaled correction does not lower the residual)."""
    motion, setup, config = ctx.motion, ctx.setup, ctx.config
    kept = _Kept(best.motion, best.planned, best.schedule, best.residual, 1.0)
    if best.motion is motion:
        return kept
    com_ref = ctx.com_ref
    refit_options = pins.refit_options(config)

    def refit_scaled(scale):
        shift = scale * (best.com_target - com_ref)
        return refit_com(motion, com_ref + shift, pins.targets(shift, setup.ground, config),
                         start=scale * best.change, **refit_options)[0]

    out, scale, note = keep_quality(motion, best.motion, refit_scaled, config, check)
    if note:
        ctx.warnings.append(note)
    if out is motion:
        return _Kept(out, ctx.zero_forces, setup.contacts, setup.input_residual, scale)
    if scale < 1:
        res_scaled = ctx.residual_of(out, best.schedule)
        if res_scaled.mean_force_share < setup.input_residual.mean_force_share:
            return _Kept(out, best.planned * scale, best.schedule, res_scaled, scale)
        ctx.warnings.append("the scaled CoM correction did not lower the residual: input motion kept")
        return _Kept(motion, ctx.zero_forces, setup.contacts, setup.input_residual, 0.0)
    return _Kept(out, best.planned, best.schedule, best.residual, scale)


def _ballistic_pass(ctx: _Context, cand: _Candidates, kept: _Kept,
                    best_schedule: ContactSchedule) -> tuple[_Kept, np.ndarray | None]:
    """With ``config.ballistic``, every flight run of the kept motion made ballistic (:func:`ballistic_flight`).

    Flight is as detected (no contact, no supporting foot, no body contact); a priced candidate the QP used counts
    only where its point rests near the ground (a swing foot skimming the floor does not carry the body). The pass
    never moves the detected contact frames, so an interval end the timing shift dropped pushes again. Returns the
    kept motion after the pass and the (T,) bool flight frames it treated (``None`` when it did not run).
    """
    setup, config = ctx.setup, ctx.config
    if not config.ballistic:
        return kept, None
    contacts, schedule = setup.contacts, kept.schedule
    flight = _flight_mask(ctx.pushing(contacts) | (np.asarray(schedule.mask, bool) & setup.settled), setup.body)
    ballistic = _ro(flight, bool)
    moved, notes = ballistic_within_limits(kept.motion, flight, setup.ground, config)
    ctx.warnings.extend(notes)
    if (np.asarray(contacts.mask, bool) & ~np.asarray(schedule.mask, bool)).any():
        schedule = _timed_schedule(contacts, (np.asarray(schedule.mask, bool) | contacts.mask) & cand.optional,
                                   cand.optional)
    if moved is not kept.motion or schedule is not best_schedule:
        kept = dataclasses.replace(kept, motion=moved, schedule=schedule, residual=ctx.residual_of(moved, schedule))
    else:
        kept = dataclasses.replace(kept, schedule=schedule)
    return kept, ballistic
