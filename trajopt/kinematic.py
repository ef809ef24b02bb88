"""The kinematic stage: ground, contacts, the kinematic problem per window, the solve, and its result.

:func:`solve_kinematic` takes a motion and returns a :class:`~trajopt.result.CleanResult` whose motion is smooth,
foot-locked, on and above the ground and within joint limits while close to the input (``dynamics`` is ``None``:
the dynamics stage, :mod:`trajopt.dynamics`, runs after it in :func:`trajopt.pipeline.clean`). It imports neither
that stage nor the pipeline.

Long clips are solved in windows of ``config.window`` frames that overlap by ``config.overlap`` frames: the first
half of each overlap is *anchored* to the previous window's solution (a stiff prior on the corrections), the two
solutions are *blended* linearly over those anchored frames (where they nearly coincide), and the new window's
solution is taken after them; its smoothness terms span the junction, so seams carry neither jumps nor kinks (the
previous window's free end, which did not see the frames after it, is discarded). Every window is a
:class:`~trajopt.problem.Problem` solved by :func:`trajopt.solver.solve`; the cost of a window is linear in its
frames, so the whole clean is linear in the clip's length.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from motionfix.motion import Motion

from ._blas import single_threaded_blas
from .config import CleanConfig
from .problem import build_problem, ground_plane
from .result import INPUT_MOVED_KEY, SOLVER_NAME, CleanResult, SolveStats
from .solver import SolverOptions, solve
from .symbolic import VariableLayout, apply_corrections

__all__ = ["solve_kinematic"]

#: a final constraint violation above this many tolerances makes a solve "infeasible" rather than unconverged
_INFEASIBLE_FACTOR = 100.0
#: outlier frames of one track at most this many frames apart are taken for one event (a swapped or wild limb
#: for a few frames deviates from a low-pass of itself mostly at its edges) and bridged as a whole in the reference
_OUTLIER_GAP = 12
#: input more than this far below the ground (m) is reported
_DEEP_BELOW_M = 0.2


def solve_kinematic(motion: Motion, config: CleanConfig = CleanConfig(), contacts=None, ground=None, *,
                    com_target: np.ndarray | None = None, com_sigma: float = 0.01,
                    options: SolverOptions | None = None) -> CleanResult:
    """The kinematic stage on ``motion`` (the arguments, errors and result of :func:`trajopt.clean`, without the
    dynamics stage: ``result.dynamics`` is ``None``).

    Args:
        motion: the input (never modified).
        config: :class:`CleanConfig`.
        contacts: a :class:`~motionfix.contacts.ContactSchedule` (default: detected).
        ground: a :class:`~motionfix.ground.Ground` (default: ``config.terrain``, ``config.ground_height`` or
            estimated).
        com_target: optional (T, 3) whole-body CoM targets, m, weighted by ``com_sigma`` (m).
        options: solver settings (default: ``config.solver``, whose ``max_iterations`` is
            ``config.max_iterations``).

    Returns:
        :class:`CleanResult` with ``dynamics=None``; ``status`` ``"converged"``, ``"iteration_limit"``,
        ``"infeasible"`` or ``"failed"`` (then the corrections are zero: the motion is the input's pose).

    Raises:
        TypeError: ``motion`` is not a :class:`Motion`.
        ValueError: a motion with zero confidence in every frame, contradictory contact overrides, or a contact
            schedule / CoM target of the wrong length.
    """
    start = time.perf_counter()
    warnings = _check_input(motion, com_target)
    options = options or config.solver
    motion, contacts = _recover_root(motion, config, contacts, warnings)
    prepared = _prepare(motion, config, contacts, ground, warnings)
    solved = _solve_windows(prepared, config, options, com_target, com_sigma)
    return _result(motion, prepared, solved, config, warnings, start)


def _recover_root(motion: Motion, config: CleanConfig, contacts, warnings: list[str]):
    """``(motion, contacts)`` to clean: where the input's root translation is not evidence (metadata ``"root"`` in
    :data:`motionfix.root.WEAK_ROOTS`, or a root that never moves, :func:`motionfix.root.constant_root`) and
    ``config.recover_root``, the motion with the root that contacts, the ground and gravity imply
    (:func:`motionfix.root.recover_root`; its metadata ``"root"`` becomes ``"recovered"``, so a second pass does
    nothing); without contact evidence the input, and no contact (not invented) unless given."""
    from motionfix.contacts import ContactSchedule
    from motionfix.root import WEAK_ROOTS, recover_root, root_needs_recovery

    if not (config.recover_root and root_needs_recovery(motion)):
        return motion, contacts
    if str(motion.metadata.get("root", "world")) not in WEAK_ROOTS:
        warnings.append(f"the input's root does not move over its {motion.n_frames} frames while the body does: "
                        "taken for a root-relative pose, its root is recovered from contacts, the ground and gravity "
                        "(recover_root = false keeps it)")
    recovered, info = recover_root(motion)
    warnings.extend(info.warnings)
    if not info.applied and contacts is None:
        points = tuple(p.name for p in motion.skeleton.foot_points)
        contacts = ContactSchedule(points, np.zeros((motion.n_frames, len(points)), bool), source="none",
                                   notes=("no contact evidence for the root recovery: no ground contact assumed",))
    return recovered, contacts


def _check_input(motion: Motion, com_target) -> list[str]:
    """The first warnings (a very short clip); raises for input that cannot be cleaned (see :func:`solve_kinematic`)."""
    if not isinstance(motion, Motion):
        raise TypeError(f"clean() needs a motionfix.Motion, got {type(motion).__name__}")
    if not np.any(motion.confidence > 0):
        raise ValueError("the motion has zero confidence in every frame: there is no data to clean")
    warnings: list[str] = []
    n = motion.n_frames
    if n < 4:
        warnings.append(f"clip has only {n} frame(s): too short for smoothness terms; only constraints and "
                        "fidelity are applied")
    if com_target is not None and np.shape(com_target) != (n, 3):
        raise ValueError(f"com_target must have shape ({n}, 3), got {np.shape(com_target)}")
    return warnings


@dataclass(frozen=True)
class _Placement:
    """Where the input stands (:func:`_resolve_ground`): the ``motion`` (moved where its fitted ground became the
    floor), the ``ground``, the vertical shift ``moved_by`` (m, 0.0 if not moved) and ``notes`` for the motion's
    assumptions."""

    motion: Motion
    ground: object
    moved_by: float = 0.0
    notes: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class _Prepared:
    """What every window's problem is built from (:func:`_prepare`).

    Attributes:
        motion: the input as placed on the ground (moved by ``placement`` and lifted when deep below it).
        placement: the ground resolution (:class:`_Placement`).
        reference: the low-pass reference (:func:`_reference`; ``motion`` itself when off).
        contacts: the contact schedule used.
        outliers: block name -> (T,) 0/1 fidelity weights (:func:`_outlier_confidence`).
        likelihood: (T, P) soft-stance likelihood, or ``None``.
        tilt: (T, P) sole-edge tilts of ``flat_contact``, or ``None``.
        x_start: (T, n) corrections from ``motion`` to ``reference``, the solve's start.
    """

    motion: Motion
    placement: _Placement
    reference: Motion
    contacts: object
    outliers: dict
    likelihood: np.ndarray | None
    tilt: np.ndarray | None
    x_start: np.ndarray

    @property
    def ground(self):
        return self.placement.ground


def _prepare(motion: Motion, config: CleanConfig, contacts, ground, warnings: list[str]) -> _Prepared:
    """Ground (``config.terrain`` loaded when no ground is given), placement, the lift of input deep below the ground,
    the reference, the contacts and the per-frame weights of the problem."""
    if ground is None and config.terrain is not None:
        from .terrain import MeshGround

        ground = MeshGround.load(config.terrain)
    placement = _resolve_ground(motion, config, ground, warnings)
    motion, ground = placement.motion, placement.ground
    normal, offset = ground_plane(ground)
    lowest = float(np.min(_signed_lowest(motion, normal, offset)))
    if lowest < -_DEEP_BELOW_M:
        # far below a known ground (a wrong floor height, camera-space input): lift it rigidly first
        lift = -lowest / max(float(normal[1]), 1e-9)
        warnings.append(f"the input lies up to {-lowest:.3f} m below the ground; it was lifted by {lift:.3f} m onto it")
        motion = motion.translated(np.array([0.0, lift, 0.0]))
    reference = _reference(motion, config)
    contacts = _resolve_contacts(motion, config, contacts, ground, warnings, reference)
    outliers = _outlier_confidence(motion, reference, config)
    likelihood = _contact_likelihood(reference, ground, config)
    x_start = _initial_corrections(motion, reference, VariableLayout.of(motion.skeleton))
    tilt = _contact_tilt(reference, contacts, ground, config)
    return _Prepared(motion, placement, reference, contacts, outliers, likelihood, tilt, x_start)


def _resolve_ground(motion: Motion, config: CleanConfig, ground, warnings: list[str]) -> _Placement:
    """A given ground as is; else a known level floor (``config.ground_height``); else the ground fitted to the input,
    with the input moved so that the fitted ground becomes the floor ``y = 0`` when ``config.place_on_floor`` (and the
    fit is level). A fit that found no stance adds its note to ``warnings``."""
    from motionfix.contacts import ContactConfig, estimate_ground
    from motionfix.ground import PlaneGround

    if ground is not None:
        return _Placement(motion, ground)
    if config.ground_height is not None:
        return _Placement(motion, PlaneGround.flat(float(config.ground_height)))
    g, ground_notes = estimate_ground(motion, ContactConfig())
    warnings.extend(n for n in ground_notes if getattr(n, "kind", "") == "no_stance")
    if not config.place_on_floor:
        return _Placement(motion, g)
    normal, offset = ground_plane(g)
    if not np.allclose(normal, [0.0, 1.0, 0.0], atol=1e-9):
        return _Placement(motion, g)  # a tilted fit is kept in the input's frame
    if abs(offset) > 0.0:
        note = f"input moved by {-offset:+.4f} m vertically to put its fitted ground at y = 0"
        return _Placement(motion.translated(np.array([0.0, -offset, 0.0])), PlaneGround.flat(0.0), float(-offset),
                          (note,))
    return _Placement(motion, PlaneGround.flat(0.0))


@dataclass(frozen=True, eq=False)
class _Windows:
    """The windowed solve (:func:`_solve_windows`): corrections ``x`` (T, n) over the whole clip, Gauss-Newton
    ``iterations`` summed, each window's ``statuses``, ``objective`` terms summed, largest constraint ``violations``
    (m or rad) and the number of windows."""

    x: np.ndarray
    iterations: int
    statuses: tuple[str, ...]
    objective: dict
    violations: dict
    n_windows: int

    @property
    def status(self) -> str:
        """The clean's status: ``"failed"`` where a correction is not finite, else the worst window's (``failed`` >
        ``infeasible`` > ``iteration_limit`` > ``converged``)."""
        if not np.all(np.isfinite(self.x)):
            return "failed"
        for worst in ("failed", "infeasible", "iteration_limit"):
            if worst in self.statuses:
                return worst
        return "converged"


def _solve_windows(prep: _Prepared, config: CleanConfig, options: SolverOptions, com_target,
                   com_sigma: float) -> _Windows:
    """Solve the clip window by window (:func:`_windows`), each anchored to and blended with the previous one (see
    the module docstring)."""
    motion = prep.motion
    n = motion.n_frames
    size = max(config.window, 2 * config.overlap + 4)
    spans = _windows(n, size, config.overlap)
    x_all = np.zeros((n, 0))
    iterations = 0
    statuses = []
    objective: dict[str, float] = {}
    violations: dict[str, float] = {}
    prev_x = prev_span = None
    for a, b in spans:
        anchor, n_anchor = _anchor(prev_x, prev_span, a, b, config.overlap)
        problem = _window_problem(prep, config, a, b, anchor, com_target, com_sigma)
        x0 = prep.x_start[a:b].copy()
        if anchor is not None:
            x0[:n_anchor] = anchor[1][:n_anchor]
        with single_threaded_blas():
            report = solve(problem, options, x0=x0)
        iterations += report.iterations
        statuses.append(_window_status(report, problem))
        for k, v in report.objective.items():
            objective[k] = objective.get(k, 0.0) + v
        for k, v in report.violations.items():
            violations[k] = max(violations.get(k, 0.0), v)
        x = report.x
        if prev_x is None:
            x_all = np.zeros((n, x.shape[1]))
            x_all[a:b] = x
        else:
            # over the anchored frames both solutions (nearly) coincide: blend there, then take the new window,
            # whose smoothness terms already span the junction with the anchored frames
            blend = (np.arange(n_anchor) + 1.0) / (n_anchor + 1.0)
            x_all[a:a + n_anchor] = (1 - blend[:, None]) * x_all[a:a + n_anchor] + blend[:, None] * x[:n_anchor]
            x_all[a + n_anchor:b] = x[n_anchor:]
        prev_x, prev_span = x, (a, b)
    return _Windows(x_all, iterations, tuple(statuses), objective, violations, len(spans))


def _anchor(prev_x, prev_span, a: int, b: int, overlap: int):
    """``(anchor, n_anchor)`` of window ``a:b``: ``None, 0`` for the first; else the (mask (b - a,), corrections
    (b - a, n)) prior on its first ``overlap // 2`` frames from the previous window's solution ``prev_x`` over
    ``prev_span``."""
    if prev_x is None:
        return None, 0
    n_anchor = overlap // 2
    xa = np.zeros((b - a, prev_x.shape[1]))
    shared = prev_span[1] - a
    xa[:shared] = prev_x[a - prev_span[0]:]
    mask = np.zeros(b - a, bool)
    mask[:n_anchor] = True
    return (mask, xa), n_anchor


def _window_problem(prep: _Prepared, config: CleanConfig, a: int, b: int, anchor, com_target, com_sigma: float):
    """The :class:`~trajopt.problem.Problem` of frames ``a:b``."""
    motion, reference = prep.motion, prep.reference
    sub_com = None if com_target is None else np.asarray(com_target, float)[a:b]
    return build_problem(motion.slice(a, b), config, prep.contacts.slice(slice(a, b)), prep.ground,
                         com_target=sub_com, com_sigma=com_sigma, anchor=anchor,
                         joint_confidence={k: v[a:b] for k, v in prep.outliers.items()},
                         reference=reference.slice(a, b) if config.reference_acceleration and
                         reference is not motion else None,
                         contact_likelihood=None if prep.likelihood is None else prep.likelihood[a:b],
                         contact_tilt=None if prep.tilt is None else prep.tilt[a:b])


def _window_status(report, problem) -> str:
    """A window's status: the solver's, ``"infeasible"`` where it did not converge with a violation above
    ``_INFEASIBLE_FACTOR`` tolerances, ``"failed"`` where its solution is not finite."""
    status = report.status
    worst = max(report.violations.values(), default=0.0)
    if status != "converged" and worst > _INFEASIBLE_FACTOR * problem.tolerance:
        status = "infeasible"
    if not np.all(np.isfinite(report.x)):
        status = "failed"
    return status


def _result(original: Motion, prep: _Prepared, solved: _Windows, config: CleanConfig, warnings: list[str],
            start: float) -> CleanResult:
    """The :class:`CleanResult`: the corrections applied to the placed input (zero where the solve failed), with the
    status, objective, config and placement in ``metadata["clean"]``."""
    motion, ground = prep.motion, prep.ground
    overall = solved.status
    x_all = solved.x if np.all(np.isfinite(solved.x)) else np.zeros_like(solved.x)
    cleaned_poses = apply_corrections(motion.skeleton, motion.to_array(), x_all)
    meta = motion.metadata_dict()
    meta.setdefault("assumptions", []).extend(prep.placement.notes)
    meta["clean"] = {"status": overall, "solver": SOLVER_NAME, "iterations": solved.iterations,
                     "windows": solved.n_windows, "constraint_violations": solved.violations,
                     "objective": solved.objective,
                     "ground": ground.describe() if hasattr(ground, "describe") else repr(ground),
                     "config": config.to_dict(), INPUT_MOVED_KEY: prep.placement.moved_by}
    if overall != "converged":
        meta.setdefault("warnings", []).append(f"trajopt did not converge: status {overall}")
    meta.setdefault("warnings", []).extend(warnings)
    out = Motion.from_array(motion.skeleton, motion.fps, cleaned_poses, loop=motion.loop,
                            confidence=motion.confidence, observations=motion.observations, metadata=meta)
    stats = SolveStats(SOLVER_NAME, solved.iterations, time.perf_counter() - start, overall == "converged",
                       solved.n_windows, config.constraint_tolerance, solved.violations, solved.statuses)
    return CleanResult(out, original, prep.contacts, ground, solved.objective, stats, overall, tuple(warnings),
                       config, input_moved_m=prep.placement.moved_by)


def _windows(n: int, size: int, overlap: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of the windows of an ``n``-frame clip: ``size`` frames each, consecutive ones sharing
    ``overlap``; a tail of fewer than ``max(overlap, size // 4)`` new frames joins the last window instead of making
    one more (a short window costs nearly a full solve's iterations for few frames: 600 frames at the defaults are two
    windows of 300 and 330 frames, not three of 300, 300 and 60)."""
    if n <= size:
        return [(0, n)]
    out = []
    start = 0
    fold = max(overlap, size // 4)
    while True:
        stop = min(start + size, n)
        if n - stop < fold and stop < n:  # fold a short tail into this window
            stop = n
        out.append((start, stop))
        if stop >= n:
            return out
        start = stop - overlap


def _reference(motion: Motion, config: CleanConfig) -> Motion:
    """A zero-phase low-pass copy of the input (:func:`motionfix.baselines.butterworth`): contacts are detected on it
    (jitter hides slow stance feet from a speed threshold), outlier joint rotations are found against it, and the
    solve starts from it. Gaps (zero confidence) and outliers (:func:`_outlier_confidence` against a first filtered
    copy: a wild or swapped limb for a few frames; flags of one track up to ``_OUTLIER_GAP`` frames apart are one
    event) are bridged from their neighbours before the filter, so that the filter does not smear them into the frames
    around (a wild hip would lift a stance foot there); only the tracks with outliers are filtered a second time.
    Returns ``motion`` itself where the reference is off (``reference_cutoff_hz`` 0) or the clip is shorter than 8
    frames."""
    from motionfix.baselines import butterworth
    from motionfix.contacts import fill_gaps

    if config.reference_cutoff_hz <= 0 or motion.n_frames < 8:
        return motion
    gap = ~(motion.confidence > 0)
    layout = motion.skeleton.pose_layout()
    first = butterworth(_bridged(motion, {name: gap for name in layout}) if gap.any() else motion,
                        cutoff_hz=config.reference_cutoff_hz, order=4)
    outliers = {k: fill_gaps(v == 0, _OUTLIER_GAP) for k, v in _outlier_confidence(motion, first, config).items()
                if not v.all()}
    if not outliers:
        return first
    bridged = _bridged(motion, {name: gap | bad for name, bad in outliers.items()})
    mixed = first.replace(root_rotation=(bridged if "root_rotation" in outliers else first).root_rotation,
                          joint_rotations={k: bridged.joint_rotations[k] if k in outliers else v
                                           for k, v in first.joint_rotations.items()})
    return butterworth(mixed, cutoff_hz=config.reference_cutoff_hz, order=4, tracks=tuple(outliers))


def _bridged(motion: Motion, skip: dict) -> Motion:
    """``motion`` with the frames ``skip[track]`` ((T,) bool; tracks named as in ``Skeleton.pose_layout``) of each
    named track replaced by linear interpolation from the other frames (quaternions made sign-continuous first)."""
    from motionfix import rotations as rot

    poses = motion.to_array()
    t = np.arange(motion.n_frames)
    for name, sl in motion.skeleton.pose_layout().items():
        bad = skip.get(name)
        if bad is None or not bad.any() or bad.all():
            continue
        if sl.stop - sl.start == 4:
            poses[:, sl] = rot.continuous(poses[:, sl])
        for c in range(sl.start, sl.stop):
            poses[bad, c] = np.interp(t[bad], t[~bad], poses[~bad, c])
    return Motion.from_array(motion.skeleton, motion.fps, poses, loop=motion.loop)


def _outlier_confidence(motion: Motion, reference: Motion, config: CleanConfig) -> dict:
    """Block name -> (T,) 0/1 weights: 0 where an input rotation deviates from the reference by more than
    ``config.outlier_rad`` (a flipped or wild limb), so that smoothness bridges it instead of fidelity pulling."""
    from motionfix import rotations as rot

    out = {}
    if config.outlier_rad <= 0:
        return out
    blocks = {"root_rotation": (motion.root_rotation, reference.root_rotation), **{
        n: (motion.joint_rotations[n], reference.joint_rotations[n]) for n in motion.joint_rotations}}
    for name, (a, b) in blocks.items():
        d = rot.geodesic_angle(a, b) if a.ndim == 2 else np.abs(a - b)
        out[name] = np.where(d > config.outlier_rad, 0.0, 1.0)
    return out


def _initial_corrections(motion: Motion, reference: Motion, vl) -> np.ndarray:
    """(T, n) corrections that turn ``motion`` into ``reference`` (the solve's starting point)."""
    from motionfix import rotations as rot

    x = np.zeros((motion.n_frames, vl.size))
    x[:, vl.slices["root_translation"]] = reference.root_position - motion.root_position
    x[:, vl.slices["root_rotation"]] = rot.to_rotvec(rot.multiply(rot.conjugate(motion.root_rotation),
                                                                  reference.root_rotation))
    for j in motion.skeleton.movable:
        a, b = motion.joint_rotations[j.name], reference.joint_rotations[j.name]
        if j.kind == "spherical":
            x[:, vl.slices[j.name]] = rot.to_rotvec(rot.multiply(rot.conjugate(a), b))
        else:
            x[:, vl.slices[j.name]] = (b - a)[:, None]
    return x


def _contact_likelihood(reference: Motion, ground, config: CleanConfig) -> np.ndarray | None:
    """(T, P) likelihood in [0, 1] that each foot point is in contact, from its height above ``ground`` and its speed
    in the low-pass ``reference``: 1 on the ground at rest, falling linearly to 0 at ``config.soft_stance_height`` and
    at ``config.soft_stance_speed`` (``None`` when the soft lock is off)."""
    from motionfix import derivatives

    if config.soft_stance_sigma <= 0 or reference.n_frames < 2:
        return None
    pts = np.asarray(reference.kinematics.foot_points)  # (T, P, 3)
    # a terrain mesh may not answer for a point off its extent (NaN): no likelihood there
    height = np.maximum(np.nan_to_num(np.asarray(ground.signed_distance(pts), float), nan=np.inf), 0.0)
    speed = np.linalg.norm(derivatives.velocity(pts, reference.dt, method="smoothed"), axis=-1)
    low = np.clip(1.0 - height / config.soft_stance_height, 0.0, 1.0)
    slow = np.clip(1.0 - speed / config.soft_stance_speed, 0.0, 1.0)
    return low * slow


def _drop_sliding(contacts, motion: Motion, config: CleanConfig, warnings: list[str]):
    """Detected contact intervals over which the point travels more than ``config.max_stance_slide`` (m,
    horizontally, in ``motion``) are dropped: such a "stance" is a pivot, a slide or a detection error, and locking
    it would distort the pose."""
    from motionfix.contacts import ContactSchedule

    if config.max_stance_slide <= 0 or not contacts.mask.any():
        return contacts
    pts = np.asarray(motion.kinematics.foot_points)[..., [0, 2]]
    mask = contacts.mask.copy()
    dropped = 0
    for j, name in enumerate(contacts.points):
        for a, b in contacts.intervals(name):
            p = pts[a:b, j]
            if np.linalg.norm(p - p[0], axis=1).max() > config.max_stance_slide:
                mask[a:b, j] = False
                dropped += 1
    if not dropped:
        return contacts
    warnings.append(f"{dropped} detected contact interval(s) dropped: the foot point slides more than "
                    f"{config.max_stance_slide:g} m during them")
    return ContactSchedule(contacts.points, mask, np.where(mask, contacts.confidence, 0.0), contacts.source,
                           contacts.notes + (f"{dropped} sliding interval(s) dropped by trajopt",))


def _resolve_contacts(motion: Motion, config: CleanConfig, contacts, ground, warnings: list[str], reference=None):
    """The contact schedule (T frames of ``motion``): ``contacts`` as given, or detected on ``reference`` (else
    ``motion``) with ``config``'s thresholds, missed stances restored (``flight_fall``) and sliding intervals dropped
    (``max_stance_slide``); then ``config.contacts_file``'s overrides. Estimator contact probabilities (a
    ``config.contacts_file`` with a :data:`motionfix.contact_evidence.PROBABILITY_SUFFIXES` suffix, or the motion's
    ``metadata["contact_probabilities"]``: foot point or foot -> (T,) values) are evidence for the detection. What the
    user should know goes to ``warnings``. Raises ``ValueError`` for a given schedule of another length or
    contradictory overrides, ``FormatError`` for an unreadable probability file."""
    from motionfix.contacts import ContactConfig, apply_overrides, detect_contacts, restore_missed_stance

    probabilities, overrides = _contact_evidence(motion, config)
    if contacts is None:
        cc = ContactConfig(height_on=config.contact_height, height_off=max(config.contact_height * 1.7,
                                                                             ContactConfig().height_off),
                           speed_on=config.contact_speed, speed_off=config.contact_speed * 1.7,
                           swing=config.contact_swing)
        source = reference if reference is not None else motion
        detected = detect_contacts(source, ground, cc, probabilities=probabilities)
        if config.flight_fall > 0:
            detected, flights = restore_missed_stance(source, detected, ground, cc, min_fall=config.flight_fall)
            if flights:
                warnings.append(f"{len(flights)} detected flight(s) in which the CoM does not fall freely (frames "
                                + ", ".join(f"{a}-{b - 1}" for a, b in flights) + "): stance detected again "
                                "relative to the lowest foot point")
        detected = _drop_sliding(detected, source, config, warnings)
        contacts = detected
    elif contacts.n_frames != motion.n_frames:
        raise ValueError(f"contact schedule has {contacts.n_frames} frames, the motion {motion.n_frames}")
    if overrides is not None:
        contacts = apply_overrides(contacts, overrides)
    if not contacts.mask.any():
        warnings.append("no foot contact detected or given: stance constraints are off (flight, swimming, a flip)")
    return contacts


def _contact_evidence(motion: Motion, config: CleanConfig):
    """``(probabilities (T, P) or None, override file or None)`` from ``config.contacts_file`` and the motion's
    ``metadata["contact_probabilities"]`` (see :func:`_resolve_contacts`)."""
    from pathlib import Path

    from motionfix.contact_evidence import PROBABILITY_SUFFIXES, expand_probabilities, load_contact_probabilities

    points = tuple(p.name for p in motion.skeleton.foot_points)
    path = config.contacts_file
    if path is not None and Path(path).suffix.lower() in PROBABILITY_SUFFIXES:
        return load_contact_probabilities(path, points, motion.n_frames), None
    given = motion.metadata.get("contact_probabilities")
    probabilities = None if not given else expand_probabilities(
        {k: np.asarray(v) for k, v in given.items()}, points, motion.n_frames,
        motion.metadata.get("source") or "contact_probabilities")
    return probabilities, path


def _contact_tilt(reference: Motion, contacts, ground, config: CleanConfig):
    """(T, P) sole-edge tilts the ``flat_contact`` constraint keeps, from the low-pass reference over the whole clip
    (``None`` when the constraint is off or nothing is in contact)."""
    from .problem import contact_tilt_of, ground_plane

    if not (config.ground_contact and config.flat_contact) or contacts is None:
        return None
    mask = contacts.mask_of([fp.name for fp in reference.skeleton.foot_points])
    if not mask.any():
        return None
    return contact_tilt_of(reference, mask, ground_plane(ground)[0])


def _signed_lowest(motion: Motion, normal: np.ndarray, offset: float) -> np.ndarray:
    """(T,) lowest body height above the ground plane (approximated by the lowest points along y for a level
    ground; exact for it)."""
    low = np.asarray(motion.kinematics.lowest_points).min(axis=1)
    return (low - offset / max(normal[1], 1e-9)) * normal[1]
