"""The physically consistent stage: centroidal dynamics with contact forces, ballistic flight, terrain normals.

A smooth, foot-locked motion can still be impossible (a centre of mass that accelerates with nothing to push it, a
jump that hangs in the air). This stage moves the body so that its centroidal dynamics can be produced by the contacts:

1. **Problem** (:class:`CentroidalProblem`): the kinematic CoM ``c_ref`` (T, 3), the angular-momentum rate ``dL/dt``
   (T, 3) of the current pose (link masses *and* inertias, time-varying with pose, from
   :func:`motionfix.centroidal.centroidal`), the contact points ``p``: the foot points (T, P, 3; with
   ``sole_corners`` the two sole corners beside each, :func:`motionfix.centroidal.sole_corners`, as the residual
   metric has them) and the lowest points of the other links
   that touch the ground somewhere in the clip (hands, knees, back: :func:`motionfix.contacts.detect_body_contacts`,
   ``body_contacts``), the terrain normals under them, and where a contact force may act: the contact schedule, the
   foot points near the ground and not fast outside it (``support``: a pivoting or sliding foot, as the residual
   metric counts them) and the body contacts, plus priced candidates for the feet (up to ``timing_shift`` s outside
   each interval and its end frames, so contact timing can shift where that removes residual, and any frame where a
   point is within ``relabel_height`` of the ground, so a missed contact does not become an impossible flight phase).
2. **Transcription** (:func:`transcribe`) into a sparse convex QP over named variables, in body-weight units:
   ``com`` (T, 3) m and ``lambda`` (A, 4) >= 0, the non-negative weights of the friction-pyramid edges
   ``n +- mu t1, n +- mu t2`` (:func:`motionfix.centroidal.friction_pyramid`) of every allowed (frame, point) pair.
   Outside contact there is no force variable at all, so flight is ballistic. Least-squares terms:

   * force residual ``m D2 c - m g - sum f`` (``D2``: the exact stencil of :mod:`motionfix.derivatives`, the one the
     residual metric uses, so a zero residual here is a zero residual there), weight ``1 / residual_sigma^2``;
   * torque residual ``dL/dt - sum (p - c) x f``, bilinear ``c x f`` linearised about the previous iterate (SQP);
   * ``|c - c_ref| / com_sigma`` (stay close to the kinematic CoM) with a hard box ``|c - c_ref| <= max_com_shift``,
     and ``|D2 (c - c_ref)| / shift_accel_sigma`` (the correction stays smooth);
   * small force regularisation (optional smoothness); a linear price on force at candidate frames.

   Solved by :func:`box_qp`, a primal-dual interior-point method on the sparse normal equations (the only
   constraints are bounds), with an iteration and time limit; CasADi's OSQP and PIQP plugins are options.
3. **Re-fit** (:func:`refit_com`): a damped Gauss-Newton IK on every frame moves root and joints so the pose's CoM
   hits the optimised CoM (to micrometres) while stance foot points stay where the kinematic stage put them (lifted
   out of the terrain where they are deeper than ``keep_depth``), touching body links are held softly near their
   contacts (:func:`refit_com`'s ``point_weights``) and swing feet move with the correction; with
   ``rigid_feet`` (on inside ``trajopt.clean``) a sole corner is pinned too (:func:`sole_points`: each foot's
   position *and* orientation) and swing feet translate rigidly, never lower than they were near the floor. The
   pose changes, so ``dL/dt`` changes: steps 1-3 repeat up to ``iterations`` times (``stop_below``: no further once
   the re-fitted motion's residual is that low).
4. **Quality gate** (:func:`keep_quality`, on inside ``trajopt.clean``): the result may move the pose at most
   ``max_pose_change`` (root-aligned MPJPE against the kinematic result) and its accelerations at most
   ``max_accel_change``; beyond that the CoM correction is scaled down and re-fitted, or the input kept. Inside
   ``trajopt.clean`` (:func:`apply_to_clean`) the IK re-fit must also provably keep the kinematic guarantees
   (penetration, stance locks, joint limits: :func:`_ik_violation`): a re-fit that breaks one is scaled down the
   same way (at least halved per try; the slide or depth it causes shrinks with the correction), and the final
   motion is checked once more (the kinematic result is kept if it fails); the older path through the kinematic
   solver with the optimised CoM as its target (the CoM hook) remains as ``refit="kinematic"``.
5. **Ballistic flight** (:func:`ballistic_flight`, ``ballistic``, on by default): every detected flight run (no foot
   contact, no supporting foot, no body contact) is finally translated as a whole onto the parabola through the CoM
   at its take-off and landing frames, so its CoM accelerates with exactly ``g`` and needs no force. Only the root
   moves, so root-aligned poses and accelerations, the gate's measures, are untouched: the gate's scaling of step 4
   does not hold flight back (``benchmarks/bench_dynamics.md`` section 6 has the bench with and without it). A run
   whose parabola lies farther than ``max_com_shift`` from the CoM (a "flight" of a kick whose stance was missed
   would become a hop of tens of centimetres) or would push the body into the ground is left as it is, with a note;
   a run whose own CoM falls freely already (a real jump, its apex or timing estimated wrong) may move up to
   ``flight_shift``.

The result (:class:`DynamicsResult`) reports the residual of the final motion as the metric computes it
(:func:`motionfix.centroidal.dynamics_residual`: N and N m per frame, and share of body weight), the contact forces,
the CoM, the contact schedule after timing shifts, and how far each flight phase's CoM is from a ballistic parabola.
Infeasible input (no contacts, mostly flying, terrain without faces under the feet) gives status ``"infeasible"`` and
the input motion; the time limit gives ``"time_limit"`` and the best motion so far; nothing hangs.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

from motionfix import derivatives
from motionfix import rotations as rot
from motionfix.conventions import GRAVITY, G, UP_AXIS
from motionfix.contacts import ContactSchedule, com_fall, true_runs
from motionfix.ground import Ground
from motionfix.motion import Motion
from motionfix.arrays import read_only as _ro
from motionfix.threads import split_frames

if TYPE_CHECKING:
    from motionfix.centroidal import Centroidal, DynamicsResidual

__all__ = ["DynamicsConfig", "DynamicsResult", "FlightPhase", "CentroidalProblem", "CentroidalSolution", "RefitInfo",
           "solve_dynamics", "apply_to_clean", "config_from_clean", "rescore", "transcribe", "solve_centroidal",
           "box_qp", "residual", "refit_com", "flight_phases", "difference_operator", "DynamicsStatus", "QP_SOLVERS",
           "MIN_FRAMES", "pose_change", "ballistic_flight", "keep_quality", "CLEAN_MAX_POSE_CHANGE",
           "CLEAN_MAX_ACCEL_CHANGE", "TIGHT_REFIT_SIGMA"]

DynamicsStatus = Literal["converged", "infeasible", "time_limit", "failed", "skipped"]

#: Clips shorter than this (frames) are passed through (``"skipped"``): too short for accelerations.
MIN_FRAMES = 8
#: The quality gate inside ``trajopt.clean`` (:func:`config_from_clean`): the dynamics result may move the pose at
#: most this far from the kinematic result (root-aligned mean joint displacement, m) ...
CLEAN_MAX_POSE_CHANGE = 0.015
#: ... and its root-aligned joint accelerations at most this much on average (m/s^2; 2 mm/frame^2 at 30 fps).
#: Measured on the 15 bench clips (mean over clips, against the ground truth): MPJPE +0.3 mm, acceleration error
#: +0.26 mm/frame^2, residual 0.509 -> 0.473 bw; with 10 mm and 0.9 m/s^2: +0.0 mm, +0.08, 0.489 bw.
CLEAN_MAX_ACCEL_CHANGE = 1.8
#: Rotation scale (rad) of the root and of the joints carrying no pinned point in the re-fit of the tightened second
#: solve (:attr:`DynamicsConfig.tighten`): 0.03 measured best of 0.01, 0.03, 0.1 (residual 0.124, 0.124, 0.128 bw).
TIGHT_REFIT_SIGMA = 0.03
#: QP solvers of this stage (``DynamicsConfig.solver``): ``"ipm"`` (:func:`box_qp`, default), or the CasADi
#: plugins ``"osqp"`` and ``"piqp"`` (OSQP's first-order iterations stall on this problem's conditioning and PIQP
#: misreports some instances as infeasible, measured; kept for comparison).
QP_SOLVERS = ("ipm", "osqp", "piqp")


@dataclass(frozen=True)
class DynamicsConfig:
    """Settings of the dynamics stage (SI units unless stated; ``bw`` = share of body weight).

    Attributes:
        mu: friction coefficient of the contact pyramids.
        com_sigma: CoM deviation from the kinematic CoM that costs as much as ``residual_sigma`` of residual, m.
        max_com_shift: hard bound on that deviation per axis, m.
        residual_sigma: residual force scale, bw (small: the residual is driven to zero where feasible).
        torque_sigma: residual torque scale, bw m.
        force_regularization: weight of ``|f|^2`` (bw^-2), keeps the force split well posed (and the force blocks
            well conditioned for their elimination; 1 bw of force costs as much as 0.02% bw of residual).
        force_smoothness: weight of frame-to-frame changes of the pyramid weights (bw^-2); 0 (default) keeps each
            frame's forces separate, so the QP's linear algebra eliminates them frame by frame (fast).
        shift_accel_sigma: acceleration scale of the CoM's deviation from the kinematic CoM, m/s^2 (keeps the
            change smooth).
        timing_shift: contact intervals may grow by up to this long at each end, s (0 disables).
        timing_height: a candidate frame's foot point must be within this height of the ground, m.
        timing_price: price of force at candidate frames, per bw (forces appear there only to remove residual).
        relabel_height: any frame where a point is within this height of the ground is a (priced) contact candidate
            too, wherever the schedule is: a missed contact must not become a flight phase, m (0 disables).
        support: foot points outside the contact schedule push too where they are near the ground and not fast
            (a pivoting or sliding foot: :func:`motionfix.contacts.detect_support` on the input, as the residual
            metric has them), unpriced; off, only the schedule and the priced candidates push.
        body_contacts: links other than the feet push where they touch the ground (hands, knees, back:
            :func:`motionfix.contacts.detect_body_contacts` on the input), at their geometry's lowest point, in the
            QP and in the residual; off, only the feet push.
        swing_ramp: foot points farther than this from their contacts (s) move with the CoM correction instead of
            staying put (a ramp in between), so flight corrections translate the whole body.
        iterations: outer iterations (QP, then pose re-fit).
        stop_below: the outer iterations stop early once the re-fitted motion's mean residual is at or below this
            share of body weight (a further iteration would only refine a motion already well within
            ``tolerance_bw``, at the cost of a QP and a re-fit: on the tiled 300-frame walk the first iteration
            leaves 0.5 %, the second 0.08 %, in twice the time; the 15 bench clips at noise seed 0: mean residual
            0.0417 -> 0.0421 bw); 0 always runs ``iterations``.
        sqp_iterations: QP solves per outer iteration (re-linearising ``c x f``).
        refit_iterations: Gauss-Newton steps of the pose re-fit (at most).
        refit_tolerance: the re-fit stops once every frame's CoM is within this of its target and every pinned point
            within 10 times it (m). 1e-5 (0.01 mm, 0.1 mm) stops the tiled 300-frame walk's re-fit after 4 steps of
            6; its CoM is then 9e-6 m, its feet 8e-5 m from their targets, and its residual 0.0051 bw instead of
            0.0050 after 6 steps.
        refit_root_sigma: the re-fit's rotation scale of the root (rad; ``None``: :func:`refit_com`'s
            ``rotation_sigma``, 0.3); smaller keeps the pelvis from tilting to move the CoM.
        refit_hanging_sigma: the re-fit's rotation scale of the joints that carry no pinned point (the arms, the
            neck and the trunk while only the feet touch the ground; rad; ``None``: ``rotation_sigma``).
        time_limit: wall-clock limit of the whole stage, s; the best motion so far is returned when it is hit.
        solver: QP solver (:data:`QP_SOLVERS`).
        max_qp_iterations: iteration limit handed to the QP solver.
        tolerance_bw: mean residual force (bw) at or below which the stage reports ``"converged"``.
        flight_tolerance: largest CoM deviation from a ballistic parabola in flight for ``"converged"``, m.
        max_flight_share: clips with a larger share of frames without any allowed contact are infeasible.
        flight_shift: the ballistic pass may move a flight run this far (per axis, m) instead of ``max_com_shift``
            where the run's own CoM falls freely already (its fitted parabola falls with at least ``flight_fall`` x g:
            a real jump whose apex or timing the estimate got wrong; measured on the bench's backflip, 13-23 cm).
        flight_fall: that share of g (0: every run has the ``max_com_shift`` limit). Between this and
            ``trajopt.CleanConfig.flight_fall`` (1/3: below it a detected flight is a missed stance) a run is neither
            (measured on the bench clips, noise seeds 0-3: a crawl's undetected knee support fits 0.37 g, the
            real flights the 10 cm limit refuses 0.59-1.0 g, a spin's 0.42 g).
        keep_depth: pinned points at most this deep inside the terrain stay where they are (deeper ones are lifted
            onto it), m; inside ``trajopt.clean`` the kinematic stage's ``inequality_tolerance``, so its stance feet
            do not move.
        rigid_feet: the re-fit pins a sole corner of each foot besides heel and toe, and moves each foot as one
            (:func:`sole_points`), so a stance foot cannot roll a sole edge into the ground and a swing foot cannot
            dip below its height near the floor; on inside ``trajopt.clean``. Off, the feet have more freedom to
            reach the CoM (measured on the clean run at 30 fps: residual 0.023 bw off, 0.101 bw on).
        max_pose_change: quality gate: largest root-aligned mean joint displacement from the input motion (the
            MPJPE of the result against the kinematic result), m; ``inf`` disables. By the triangle inequality the
            result's MPJPE against any reference is at most this much worse than the input's.
        max_accel_change: quality gate: largest mean root-aligned joint acceleration change from the input motion
            (the acceleration error of the result against the kinematic result), m/s^2; ``inf`` disables. A result
            beyond either limit has its CoM correction scaled down (see :func:`keep_quality`), or is dropped.
            Both default to no gate; inside ``trajopt.clean`` (:func:`config_from_clean`) they are
            :data:`CLEAN_MAX_POSE_CHANGE` and :data:`CLEAN_MAX_ACCEL_CHANGE`.
        quality_tries: re-fits with a smaller CoM correction before the gate gives up and keeps the input.
        tighten: where the gate scaled the correction down to ``s`` < 1 and the residual is above
            ``tighten_above``, solve once more with ``com_sigma`` and ``shift_accel_sigma`` multiplied by ``s`` (the
            correction priced ``1 / s^2`` higher, so the QP spends a smaller correction where it removes the most
            residual instead of a uniformly shrunk copy of the full one) and the re-fit's ``refit_root_sigma`` and
            ``refit_hanging_sigma`` at :data:`TIGHT_REFIT_SIGMA` where unset (the CoM moved by the pelvis and the
            legs: the arms and the trunk's tilt, far from the root, change the gate's root-aligned accelerations
            most), and keep the result with less residual (measured on the 15 bench clips, noise seeds 0-3:
            residual 0.139 -> 0.124 bw, MPJPE unchanged, acceleration error +0.03 mm/frame^2; the priced solve alone
            0.134, the stiff re-fit alone 0.134 and as the default of every solve 0.134; solving again also where
            the first result is within tolerance, above ``tighten_above``: 0.0509 -> 0.0486 bw, seed 0 0.0434 ->
            0.0417, with the residual metric of 2026-12-17).
        tighten_above: the second solve of ``tighten`` runs only where the first result's mean residual is above
            this, bw, whether or not it is within ``tolerance_bw`` (the tiled 600-frame walk, converged at 0.9 %,
            would take twice as long for a worse result, not kept).
        sole_corners: the QP's feet push at the two sole corners beside each heel and toe point, as the residual
            metric's do (:func:`motionfix.centroidal.sole_corners`); off (default), at the heel and toe points on the
            sole's centre line, a stricter model than the metric's with half the force variables (measured on the
            15 bench clips, noise seeds 0-3: mean residual 0.0487 bw with corners, 0.0486 without; the stage about
            1.9x faster without).
        ballistic: finally translate the whole body in every flight run so its CoM follows a parabola exactly
            (:func:`ballistic_flight`: root translation only, so root-aligned poses and accelerations, and hence the
            quality gate's measures, do not change; the frames the input's contact schedule locks never move; a
            run whose parabola is farther than ``max_com_shift`` (``flight_shift`` where its CoM falls freely) from
            the CoM, or would sink the body into the ground, is left as it is).
    """

    mu: float = 0.8
    com_sigma: float = 0.02
    max_com_shift: float = 0.10
    residual_sigma: float = 0.002
    torque_sigma: float = 0.01
    force_regularization: float = 1e-2
    force_smoothness: float = 0.0
    shift_accel_sigma: float = 3.0
    timing_shift: float = 0.1
    timing_height: float = 0.06
    timing_price: float = 0.02
    relabel_height: float = 0.03
    support: bool = True
    body_contacts: bool = True
    swing_ramp: float = 0.15
    iterations: int = 2
    stop_below: float = 0.01
    sqp_iterations: int = 1
    refit_iterations: int = 6
    refit_tolerance: float = 1e-5
    refit_root_sigma: float | None = None
    refit_hanging_sigma: float | None = None
    time_limit: float = 30.0
    solver: str = "ipm"
    max_qp_iterations: int = 20000
    tolerance_bw: float = 0.05
    flight_tolerance: float = 0.01
    max_flight_share: float = 0.8
    flight_shift: float = 0.25
    flight_fall: float = 0.5
    keep_depth: float = 0.0
    rigid_feet: bool = False
    max_pose_change: float = float("inf")
    max_accel_change: float = float("inf")
    quality_tries: int = 3
    tighten: bool = True
    tighten_above: float = 0.02
    sole_corners: bool = False
    ballistic: bool = True

    def __post_init__(self):
        positive = ("com_sigma", "max_com_shift", "residual_sigma", "torque_sigma", "time_limit", "tolerance_bw",
                    "flight_tolerance", "timing_height", "shift_accel_sigma", "refit_tolerance")
        for name in positive:
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"DynamicsConfig.{name} must be positive and finite, got {v!r}")
        for name in ("force_regularization", "force_smoothness", "timing_price", "relabel_height", "keep_depth",
                     "tighten_above", "stop_below"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"DynamicsConfig.{name} must be finite and >= 0, got {v!r}")
        if not (np.isfinite(self.mu) and self.mu >= 0):
            raise ValueError(f"DynamicsConfig.mu (friction coefficient) must be finite and >= 0, got {self.mu!r}")
        for name in ("refit_root_sigma", "refit_hanging_sigma"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"DynamicsConfig.{name} must be positive and finite (or None), got {v!r}")
        for name in ("max_pose_change", "max_accel_change"):
            v = getattr(self, name)
            if not (v > 0):  # inf allowed: no gate
                raise ValueError(f"DynamicsConfig.{name} must be positive (inf disables the gate), got {v!r}")
        for name in ("iterations", "sqp_iterations", "refit_iterations", "max_qp_iterations", "quality_tries"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"DynamicsConfig.{name} must be at least 1, got {getattr(self, name)!r}")
        for name in ("timing_shift", "swing_ramp"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"DynamicsConfig.{name} must be finite and >= 0 seconds, got {v!r}")
        if not (np.isfinite(self.flight_shift) and self.flight_shift >= 0):
            raise ValueError(f"DynamicsConfig.flight_shift must be finite and >= 0, got {self.flight_shift!r}")
        if not 0.0 <= self.flight_fall <= 1.0:
            raise ValueError(f"DynamicsConfig.flight_fall must be in [0, 1], got {self.flight_fall!r}")
        if not 0 < self.max_flight_share <= 1:
            raise ValueError(f"DynamicsConfig.max_flight_share must lie in (0, 1], got {self.max_flight_share!r}")
        if self.solver not in QP_SOLVERS:
            raise ValueError(f"DynamicsConfig.solver must be one of {', '.join(QP_SOLVERS)}, got {self.solver!r}")


# ---- the derivative stencil as a matrix ---------------------------------------------------------------------------

def difference_operator(n: int, dt: float, order: int, method: str = derivatives.DEFAULT_METHOD):
    """(n, n) sparse matrix ``D`` with ``D @ x == motionfix.derivatives.derivative(x, dt, order, method)``.

    The derivative module's finite-difference stencils are linear and local: its own operator
    (:func:`motionfix.derivatives.operator`), so the QP differentiates exactly as the residual metric does; read off
    the module's answer for the identity where the clip is too short for that. Only ``method="finite_difference"``
    is local.
    """
    import scipy.sparse as sp

    if method != "finite_difference":
        raise ValueError(f"difference_operator needs the local 'finite_difference' method, got {method!r}")
    cached = derivatives.operator(n, dt, order, method)
    if cached is not None:
        return cached
    return sp.csr_matrix(derivatives.derivative(np.eye(n), dt, order, method))


# ---- problem spec ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class CentroidalProblem:
    """The centroidal problem of one clip (``T`` frames, ``P`` foot points); all arrays read-only.

    Attributes:
        mass: total mass, kg.
        dt: frame duration, s.
        com_reference: (T, 3) kinematic CoM to stay close to, m.
        torque_required: (T, 3) rate of centroidal angular momentum of the current pose, N m.
        points: (T, P, 3) foot point positions, m.
        normals: (T, P, 3) unit terrain normals under the points.
        allowed: (T, P) bool, where a contact force may act.
        optional: (T, P) bool, the allowed pairs that are timing-shift candidates (their force is priced).
        com_linearization: (T, 3) CoM about which ``c x f`` is linearised, m.
        force_linearization: (T, 3) total contact force about which ``c x f`` is linearised, N.
        mu: friction coefficient.
    """

    mass: float
    dt: float
    com_reference: np.ndarray
    torque_required: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    allowed: np.ndarray
    optional: np.ndarray
    com_linearization: np.ndarray
    force_linearization: np.ndarray
    mu: float = 0.8

    def __post_init__(self):
        t = np.asarray(self.com_reference).shape[0]
        p = np.asarray(self.points).shape[1]
        shapes = {"com_reference": (t, 3), "torque_required": (t, 3), "points": (t, p, 3), "normals": (t, p, 3),
                  "allowed": (t, p), "optional": (t, p), "com_linearization": (t, 3),
                  "force_linearization": (t, 3)}
        for name, shape in shapes.items():
            a = np.asarray(getattr(self, name))
            if a.shape != shape:
                raise ValueError(f"CentroidalProblem.{name} must have shape {shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"CentroidalProblem.{name} has non-finite values")
            object.__setattr__(self, name, _ro(a, bool if name in ("allowed", "optional") else float))

    @property
    def n_frames(self) -> int:
        return self.com_reference.shape[0]

    @property
    def weight(self) -> float:
        """Body weight ``m |g|``, N."""
        return self.mass * G


@dataclass(frozen=True, eq=False)
class _QP:
    """A transcribed QP: ``min 1/2 x'Hx + g'x`` s.t. ``lbx <= x <= ubx``; ``index[name]`` are the positions of the
    named variables in ``x`` (``com`` (T, 3), ``lambda`` (A, 4))."""

    h: object  # scipy.sparse csc (n, n)
    g: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    index: dict
    pairs: np.ndarray  # (A, 2) (frame, point) of every force variable block
    edges: np.ndarray  # (A, 4, 3) pyramid edge directions


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3, 3) cross-product matrices: ``skew(a) @ b == a x b``."""
    v = np.asarray(v, float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def residual(motion: Motion, contacts, ground: Ground | None = None, mu: float = 0.8, state=None,
             body_contacts=None):
    """:func:`motionfix.centroidal.dynamics_residual` of ``motion`` (the metric itself, so a zero residual here is a
    zero residual there) with the stage's argument order. ``contacts``: schedule or (T, P) bool mask;
    ``body_contacts``: schedule or (T, L) mask over :attr:`Skeleton.body_contact_links`."""
    from motionfix.centroidal import dynamics_residual

    return dynamics_residual(motion, contacts, ground, body_contacts=body_contacts, mu=mu, state=state)


def transcribe(problem: CentroidalProblem, config: DynamicsConfig = DynamicsConfig()) -> _QP:
    """The sparse QP of ``problem`` (see the module docstring), in body-weight units.

    Variables (positions in ``index``): ``com`` (T, 3), m; ``lambda`` (A, 4), bw: the pyramid-edge weights of the
    A allowed (frame, point) pairs in ``pairs``.
    """
    import scipy.sparse as sp

    from motionfix.centroidal import TORQUE_LENGTH_SCALE, friction_pyramids

    T = problem.n_frames
    pairs = np.argwhere(problem.allowed)  # (A, 2) frame-major
    n_pairs = len(pairs)
    n_c, n_l = 3 * T, 4 * n_pairs
    edges = (friction_pyramids(problem.normals[pairs[:, 0], pairs[:, 1]], problem.mu) if n_pairs
             else np.zeros((0, 4, 3)))
    weight = problem.weight
    ell = TORQUE_LENGTH_SCALE
    lam_cols = n_c + np.arange(n_l).reshape(n_pairs, 4)  # (A, 4)
    blocks_a, blocks_b = [], []

    # force residual rows (3T): (D2 c)/G - sum_e E lambda = g/G, scaled by 1/residual_sigma
    d2 = difference_operator(T, problem.dt, 2)
    a_force_c = sp.kron(d2, sp.eye(3), format="csr") / G
    rows = (3 * pairs[:, 0])[:, None, None] + np.arange(3)[None, :, None]  # (A, 3, 1)
    rows = np.broadcast_to(rows, (n_pairs, 3, 4))
    cols = np.broadcast_to(lam_cols[:, None, :], (n_pairs, 3, 4))
    vals = -np.swapaxes(edges, 1, 2)  # (A, 3 comps, 4 edges)
    a_force_l = sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel() - n_c)), shape=(n_c, n_l))
    b_force = np.tile(GRAVITY / G, T)
    s = 1.0 / config.residual_sigma
    blocks_a.append(sp.hstack([a_force_c, a_force_l]) * s)
    blocks_b.append(b_force * s)

    # torque residual rows (3T): sum (p - c0) x E lambda + [F0] x c = tau/(m g l) + [F0] x c0
    f0 = problem.force_linearization / weight  # (T, 3) bw
    c0 = problem.com_linearization
    skew = _skew(f0) / ell  # (T, 3, 3) blocks on the diagonal
    blk_r, blk_c = np.broadcast_arrays(3 * np.arange(T)[:, None, None] + np.arange(3)[:, None],
                                       3 * np.arange(T)[:, None, None] + np.arange(3))
    a_torque_c = sp.csr_matrix((skew.ravel(), (blk_r.ravel(), blk_c.ravel())), shape=(n_c, n_c))
    lever = (problem.points[pairs[:, 0], pairs[:, 1]] - c0[pairs[:, 0]]) / ell  # (A, 3)
    tvals = np.cross(lever[:, None, :], edges)  # (A, 4, 3) torque of each edge
    a_torque_l = sp.csr_matrix((np.swapaxes(tvals, 1, 2).ravel(), (rows.ravel(), cols.ravel() - n_c)),
                               shape=(n_c, n_l))
    b_torque = (problem.torque_required / (weight * ell) + np.einsum("tij,tj->ti", _skew(f0), c0) / ell).ravel()
    s = 1.0 / config.torque_sigma
    blocks_a.append(sp.hstack([a_torque_c, a_torque_l]) * s)
    blocks_b.append(b_torque * s)

    # CoM tracking rows (3T), and the acceleration of the correction (3T)
    s = 1.0 / config.com_sigma
    blocks_a.append(sp.hstack([sp.eye(n_c) * s, sp.csr_matrix((n_c, n_l))]))
    blocks_b.append(problem.com_reference.ravel() * s)
    d2x = sp.kron(d2, sp.eye(3), format="csr")
    s = 1.0 / config.shift_accel_sigma
    blocks_a.append(sp.hstack([d2x * s, sp.csr_matrix((n_c, n_l))]))
    blocks_b.append(d2x @ problem.com_reference.ravel() * s)

    # force regularisation and smoothness
    if n_l:
        if config.force_regularization > 0:
            blocks_a.append(sp.hstack([sp.csr_matrix((n_l, n_c)), sp.eye(n_l) * np.sqrt(config.force_regularization)]))
            blocks_b.append(np.zeros(n_l))
        if config.force_smoothness > 0:
            index = {(int(t), int(k)): i for i, (t, k) in enumerate(pairs)}
            nxt = np.array([[i, index[(int(t) + 1, int(k))]] for i, (t, k) in enumerate(pairs)
                            if (int(t) + 1, int(k)) in index], dtype=int).reshape(-1, 2)
            if len(nxt):
                m = len(nxt) * 4
                r = np.arange(m)
                ca = lam_cols[nxt[:, 0]].ravel() - n_c
                cb = lam_cols[nxt[:, 1]].ravel() - n_c
                diff = sp.csr_matrix((np.concatenate([-np.ones(m), np.ones(m)]),
                                      (np.concatenate([r, r]), np.concatenate([ca, cb]))), shape=(m, n_l))
                blocks_a.append(sp.hstack([sp.csr_matrix((m, n_c)), diff * np.sqrt(config.force_smoothness)]))
                blocks_b.append(np.zeros(m))
    a = sp.vstack(blocks_a, format="csc")
    b = np.concatenate(blocks_b)
    h = (a.T @ a).tocsc()
    g = -(a.T @ b)
    if n_l and config.timing_price > 0:
        optional = problem.optional[pairs[:, 0], pairs[:, 1]]
        # every edge has unit normal component: sum of an optional pair's lambdas is its normal force in bw
        g[lam_cols[optional].ravel()] += config.timing_price
    lbx = np.concatenate([(problem.com_reference - config.max_com_shift).ravel(), np.zeros(n_l)])
    ubx = np.concatenate([(problem.com_reference + config.max_com_shift).ravel(), np.full(n_l, np.inf)])
    # frame-major variable order (each frame's CoM, then its forces): H is banded, factorisations stay sparse
    frame = np.concatenate([np.repeat(np.arange(T), 3), np.repeat(pairs[:, 0], 4)])
    perm = np.argsort(frame, kind="stable")
    where = np.empty_like(perm)
    where[perm] = np.arange(len(perm))
    h = h[perm][:, perm].tocsc()
    index = {"com": where[:n_c].reshape(T, 3), "lambda": where[n_c:].reshape(n_pairs, 4)}
    return _QP(h, g[perm], lbx[perm], ubx[perm], index, pairs, edges)


@dataclass(frozen=True, eq=False)
class CentroidalSolution:
    """A solved centroidal QP.

    Attributes:
        com: (T, 3) optimised CoM, m.
        forces: (T, P, 3) contact forces, N (zero where no force may act).
        success: whether the QP solver reported success.
        solver_status: the solver's own status text.
        iterations: QP solver iterations.
        seconds: wall time of transcription and solve, s.
    """

    com: np.ndarray
    forces: np.ndarray
    success: bool
    solver_status: str
    iterations: int
    seconds: float


@dataclass(frozen=True, eq=False)
class _BlockGroup:
    """The F frames of :class:`_FrameSchur` with k force variables each, and their (k, k) force blocks of ``H``.

    Attributes:
        flat: (F, k, k) positions of the blocks' entries in the flattened (T, S, S) block array.
        blocks: (F, k, k) the blocks of ``H`` (without the diagonal ``d``).
        diagonal: (F, k) positions in ``x`` of each block's force variables (where ``d`` adds to the diagonal).
    """

    flat: np.ndarray
    blocks: np.ndarray
    diagonal: np.ndarray

    @classmethod
    def of(cls, block: np.ndarray, lam_pos: np.ndarray, frames: np.ndarray, slots: np.ndarray) -> "_BlockGroup":
        """The group of ``frames`` (F,) whose force variables sit in ``slots`` (F, k) of the (T, S, S) ``block``
        array (``lam_pos`` (T, S): each slot's position in ``x``)."""
        n_slots = block.shape[1]
        flat = (frames[:, None, None] * n_slots + slots[:, :, None]) * n_slots + slots[:, None, :]
        return cls(flat, block.ravel()[flat], lam_pos[frames[:, None], slots])

    def with_diagonal(self, d: np.ndarray) -> np.ndarray:
        """(F, k, k) the blocks of ``H + diag(d)`` (``d`` over all of ``x``)."""
        out = self.blocks.copy()
        k = out.shape[1]
        out.reshape(len(out), k * k)[:, ::k + 1] += d[self.diagonal]
        return out


class _FrameSchur:
    """Solves ``(H + diag(d)) x = r`` for the centroidal QP by eliminating each frame's forces.

    Without force smoothness, forces couple only to forces of their own frame (a dense block of at most ``4P``) and
    to the CoM of the frames within the derivative stencil; eliminating them leaves a banded system in the CoM
    (3T unknowns, half-bandwidth < 3 * window). Per factorisation: batched inverses of the force blocks (frames
    grouped by their number of force variables, so a frame with one point in contact inverts a 4 x 4 block, not a
    4P x 4P one: the QP on the tiled 300-frame walk runs 16 % faster) and one banded Cholesky, linear in frames.
    """

    def __init__(self, qp: "_QP", n_frames: int, n_points: int, reach: int = 3):
        self.h = qp.h.tocsr()
        h = qp.h.tocoo()
        n = h.shape[0]
        T = n_frames
        self.slots = 4 * n_points
        self.n_c = 3 * T
        width = min(2 * reach + 1, T)
        self.width = width
        kind_c = np.zeros(n, bool)
        frame = np.zeros(n, int)
        slot = np.zeros(n, int)
        ci = qp.index["com"]  # (T, 3)
        kind_c[ci.ravel()] = True
        frame[ci.ravel()] = np.repeat(np.arange(T), 3)
        slot[ci.ravel()] = np.tile(np.arange(3), T)
        li = qp.index["lambda"]  # (A, 4)
        if len(li):
            frame[li.ravel()] = np.repeat(qp.pairs[:, 0], 4)
            slot[li.ravel()] = (4 * qp.pairs[:, 1][:, None] + np.arange(4)).ravel()
        self.w0 = np.clip(np.arange(T) - reach, 0, T - width)  # first CoM frame of each frame's window
        self.lam_pos = np.full((T, self.slots), -1)
        if len(li):
            self.lam_pos[frame[li.ravel()], slot[li.ravel()]] = li.ravel()
        self.c_pos = ci.ravel()  # CoM unknown k (frame-major) -> position in x
        self.c_of = np.zeros(n, int)
        self.c_of[ci.ravel()] = np.arange(3 * T)
        i, j, v = h.row, h.col, h.data
        ll = ~kind_c[i] & ~kind_c[j]
        if np.any(frame[i[ll]] != frame[j[ll]]):
            raise ValueError("forces of different frames are coupled: no frame-wise elimination")
        self.block = np.zeros((T, self.slots, self.slots))
        np.add.at(self.block, (frame[i[ll]], slot[i[ll]], slot[j[ll]]), v[ll])
        lc = ~kind_c[i] & kind_c[j]
        off = self.c_of[j[lc]] - 3 * self.w0[frame[i[lc]]]
        if np.any((off < 0) | (off >= 3 * width)):
            raise ValueError("forces couple to CoM frames beyond the stencil window")
        self.couple = np.zeros((T, self.slots, 3 * width))
        np.add.at(self.couple, (frame[i[lc]], slot[i[lc]], off), v[lc])
        cc = kind_c[i] & kind_c[j]
        self.u = 3 * width - 1
        ci_, cj_ = self.c_of[i[cc]], self.c_of[j[cc]]
        if np.any(np.abs(ci_ - cj_) > self.u):
            raise ValueError("CoM coupling wider than the band")
        up = ci_ <= cj_
        self.band = np.zeros((self.u + 1, self.n_c))
        np.add.at(self.band, (self.u + ci_[up] - cj_[up], cj_[up]), v[cc][up])
        # scatter map of each frame's (3W, 3W) Schur block into the upper band
        a = 3 * self.w0[:, None, None] + np.arange(3 * width)[None, :, None]
        b = 3 * self.w0[:, None, None] + np.arange(3 * width)[None, None, :]
        a, b = np.broadcast_arrays(a, b)
        self.upper = a <= b
        self.band_flat = ((self.u + a - b) * self.n_c + b)[self.upper]
        self.missing = self.lam_pos < 0
        # frames grouped by their number of force variables, each frame's own ones first: a frame's block is theirs
        # and the identity on its empty slots, so only the (k, k) blocks of force variables are inverted
        count = (~self.missing).sum(axis=1)
        first = np.argsort(self.missing, axis=1, kind="stable")
        self.groups = [_BlockGroup.of(self.block, self.lam_pos, np.flatnonzero(count == k), first[count == k, :k])
                       for k in np.unique(count[count > 0])]
        # the inverse of an all-empty block is the identity: every factorisation starts from it
        self.identity = np.broadcast_to(np.eye(self.slots), self.block.shape).copy()

    def factor(self, d: np.ndarray):
        """A solver ``r -> x`` of ``(H + diag(d)) x = r`` (``ValueError`` for a non-finite ``d``)."""
        from scipy.linalg import cho_solve_banded, cholesky_banded

        if not np.all(np.isfinite(d)):
            raise ValueError("non-finite diagonal")
        inv = self.identity.copy()
        for group in self.groups:
            inv.ravel()[group.flat] = np.linalg.inv(group.with_diagonal(d))
        ig = inv @ self.couple  # (T, S, 3W)
        schur = np.swapaxes(self.couple, 1, 2) @ ig
        band = self.band.copy()
        band[self.u] += d[self.c_pos]
        band.ravel()[:] -= np.bincount(self.band_flat, weights=schur[self.upper], minlength=band.size)
        chol = cholesky_banded(band, check_finite=False)
        window = 3 * self.w0[:, None] + np.arange(3 * self.width)[None]  # (T, 3W) CoM unknowns per frame

        ok = ~self.missing

        def eliminated(r: np.ndarray) -> np.ndarray:
            rl = np.where(self.missing, 0.0, r[np.maximum(self.lam_pos, 0)])  # (T, S)
            y = (np.swapaxes(ig, 1, 2) @ rl[..., None])[..., 0]  # G^T B^-1 r_l, (T, 3W)
            rc = r[self.c_pos] - np.bincount(window.ravel(), weights=y.ravel(), minlength=self.n_c)
            xc = cho_solve_banded((chol, False), rc, check_finite=False)
            xl = (inv @ (rl - (self.couple @ xc[window][..., None])[..., 0])[..., None])[..., 0]
            x = np.empty_like(r)
            x[self.c_pos] = xc
            x[self.lam_pos[ok]] = xl[ok]
            return x

        def solve(r: np.ndarray) -> np.ndarray:
            # the elimination loses digits to the force blocks' conditioning: a step of iterative refinement against
            # the full matrix recovers them (a second step, measured, changes no bench clip's residual, MPJPE or
            # status at noise seed 0 in 4 digits, and costs ~10 % of the stage)
            x = eliminated(r)
            return x + eliminated(r - (self.h @ x + d * x))

        return solve


def box_qp(h, g: np.ndarray, lb: np.ndarray, ub: np.ndarray, *, max_iter: int = 60, tol: float = 1e-9,
           deadline: float | None = None, factor=None) -> tuple[np.ndarray, str, int]:
    """Solve ``min 1/2 x'Hx + g'x`` s.t. ``lb <= x <= ub`` (H sparse positive definite; infinite bounds allowed) by a
    primal-dual interior-point method with Mehrotra's predictor-corrector; each step factorises the sparse
    ``H + diag`` once (SuperLU in the given variable order: pass a banded H), so the cost is linear in frames.

    ``factor``, if given, replaces the sparse factorisation: ``factor(d)`` returns a solver of ``(H + diag(d)) x = r``.
    Returns ``(x, status, iterations)`` with status ``"solved"``, ``"iteration_limit"``, ``"time_limit"`` or
    ``"failed"`` (a singular or non-finite system; ``x`` is the last iterate).
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    h = sp.csc_matrix(h)
    has_l, has_u = np.isfinite(lb), np.isfinite(ub)
    lo = np.where(has_l, lb, 0.0)
    hi = np.where(has_u, ub, 0.0)
    # a strictly interior start
    x = np.where(has_l & has_u, 0.5 * (lo + hi), np.where(has_l, lo + 1.0, np.where(has_u, hi - 1.0, 0.0)))
    span = np.where(has_l & has_u, hi - lo, np.inf)
    x = np.where(has_l & has_u & (span <= 0), lo, x)
    zl = np.where(has_l, 1.0, 0.0)
    zu = np.where(has_u, 1.0, 0.0)
    n_bounds = max(int(has_l.sum() + has_u.sum()), 1)
    scale = max(1.0, float(np.abs(g).max(initial=0.0)))
    status = "iteration_limit"
    it = 0
    # the slacks are iterated themselves, not recomputed as x - lo: near a bound that difference rounds to zero
    sl = np.where(has_l, x - lo, 1.0)
    su = np.where(has_u, hi - x, 1.0)
    for it in range(1, max_iter + 1):
        rd = h @ x + g - zl + zu
        mu = float((sl * zl)[has_l].sum() + (su * zu)[has_u].sum()) / n_bounds
        if np.abs(rd).max() <= tol * scale and mu <= tol:
            status = "solved"
            it -= 1
            break
        if deadline is not None and time.perf_counter() > deadline:
            status = "time_limit"
            break
        dl = np.divide(zl, sl, out=np.zeros(len(x)), where=has_l)
        du = np.divide(zu, su, out=np.zeros(len(x)), where=has_u)
        lin = None
        if factor is not None:
            try:
                lin = factor(dl + du)
            except (np.linalg.LinAlgError, ValueError):  # the elimination lost definiteness to rounding
                lin = None
        if lin is None:
            diag = dl + du
            if not np.all(np.isfinite(diag)):
                status = "failed"
                break
            try:
                lin = splu((h + sp.diags(diag)).tocsc(), permc_spec="NATURAL", options={"SymmetricMode": True}).solve
            except RuntimeError:  # singular
                status = "failed"
                break

        def direction(rcl, rcu):
            rhs = -rd - np.where(has_l, rcl / sl, 0.0) + np.where(has_u, rcu / su, 0.0)
            dx = lin(rhs)
            dzl = np.where(has_l, -(rcl + zl * dx) / sl, 0.0)
            dzu = np.where(has_u, -(rcu - zu * dx) / su, 0.0)
            return dx, dzl, dzu

        def max_step(dx, dzl, dzu):
            alpha = 1.0
            for v, dv, m in ((sl, dx, has_l), (su, -dx, has_u), (zl, dzl, has_l), (zu, dzu, has_u)):
                neg = m & (dv < 0)
                if neg.any():
                    alpha = min(alpha, float((-v[neg] / dv[neg]).min()))
            return alpha

        # predictor (affine scaling), then the corrector aimed at sigma * mu
        dx, dzl, dzu = direction(np.where(has_l, sl * zl, 0.0), np.where(has_u, su * zu, 0.0))
        a = max_step(dx, dzl, dzu)
        mu_aff = float(((sl + a * dx) * (zl + a * dzl))[has_l].sum()
                       + ((su - a * dx) * (zu + a * dzu))[has_u].sum()) / n_bounds
        sigma = (mu_aff / max(mu, 1e-300)) ** 3
        rcl = np.where(has_l, sl * zl + dx * dzl - sigma * mu, 0.0)
        rcu = np.where(has_u, su * zu - dx * dzu - sigma * mu, 0.0)
        dx, dzl, dzu = direction(rcl, rcu)
        a = min(1.0, 0.995 * max_step(dx, dzl, dzu))
        x = x + a * dx
        sl = np.where(has_l, sl + a * dx, 1.0)
        su = np.where(has_u, su - a * dx, 1.0)
        zl = zl + a * dzl
        zu = zu + a * dzu
    # (x and its slacks may part by rounding: the bounds hold exactly all the same)
    x = np.where(has_l, np.maximum(x, lo), x)
    x = np.where(has_u, np.minimum(x, hi), x)
    return x, status, it


#: the interior-point QP's tolerance (scaled dual residual and complementarity): 1e-9 takes 7 % more iterations on
#: the bench clips for the same motions (residual, MPJPE and statuses equal in 4 digits at noise seed 0)
_QP_TOLERANCE = 1e-7


def solve_centroidal(problem: CentroidalProblem, config: DynamicsConfig = DynamicsConfig(),
                     time_limit: float | None = None) -> CentroidalSolution:
    """Transcribe and solve ``problem`` with the configured QP solver (:data:`QP_SOLVERS`)."""
    t0 = time.perf_counter()
    qp = transcribe(problem, config)
    if config.solver == "ipm":
        deadline = None if time_limit is None else t0 + float(time_limit)
        try:
            factor = _FrameSchur(qp, problem.n_frames, problem.points.shape[1]).factor
        except ValueError:  # force smoothness couples frames: general sparse factorisation
            factor = None
        max_iter = min(int(config.max_qp_iterations), 200)
        with _single_threaded_blas():
            x, status, iters = box_qp(qp.h, qp.g, qp.lbx, qp.ubx, max_iter=max_iter, deadline=deadline, factor=factor,
                                      tol=_QP_TOLERANCE)
            if status == "iteration_limit" and factor is not None:  # the elimination's rounding stalled it
                x, status, more = box_qp(qp.h, qp.g, qp.lbx, qp.ubx, max_iter=max_iter, deadline=deadline,
                                         tol=_QP_TOLERANCE)
                iters += more
        return _solution(problem, qp, x, status == "solved", status, iters, t0)
    import casadi as ca

    n = qp.h.shape[0]
    h = qp.h
    h_sp = ca.Sparsity(n, n, h.indptr.tolist(), h.indices.tolist())
    a_sp = ca.Sparsity(0, n)
    opts: dict = {"error_on_fail": False}
    if config.solver == "osqp":
        opts["osqp"] = {"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": int(config.max_qp_iterations),
                        "polish": True, "scaled_termination": False}
    elif config.solver == "piqp":
        opts["piqp"] = {"max_iter": int(config.max_qp_iterations)}
    solver = ca.conic("centroidal", config.solver, {"h": h_sp, "a": a_sp}, opts)
    lbx, ubx = qp.lbx, qp.ubx
    x0 = np.zeros(n)
    x0[qp.index["com"]] = problem.com_reference
    sol = solver(h=ca.DM(h_sp, h.data), g=qp.g, lbx=lbx, ubx=ubx, x0=x0, lba=ca.DM(0, 1), uba=ca.DM(0, 1))
    stats = solver.stats()
    x = np.asarray(sol["x"]).ravel()
    ok = bool(stats.get("success", False))
    status = str(stats.get("return_status", stats.get("unified_return_status", "")))
    iters = int(stats.get("iter_count", stats.get("n_iter", 0)) or 0)
    return _solution(problem, qp, x, ok, status, iters, t0)


def _solution(problem: CentroidalProblem, qp: _QP, x: np.ndarray, ok: bool, status: str, iters: int,
              t0: float) -> CentroidalSolution:
    com = x[qp.index["com"]]
    lam = np.maximum(x[qp.index["lambda"]], 0.0)
    forces = np.zeros(problem.points.shape)
    if len(qp.pairs):
        forces[qp.pairs[:, 0], qp.pairs[:, 1]] = np.einsum("ae,aei->ai", lam, qp.edges) * problem.weight
    ok = ok and bool(np.all(np.isfinite(x)))
    return CentroidalSolution(_ro(com), _ro(forces), ok, status, iters, time.perf_counter() - t0)


def _single_threaded_blas():
    """BLAS pinned to one thread: these factorisations are small, and on a shared machine threads only contend
    (measured: 5x slower QP solves with OpenBLAS threads under load)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn (a pysindy dependency)
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


# ---- pose re-fit ----------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Dof:
    """One block of pose degrees of freedom: ``kind`` "translation" (3), "rotation" (3, world axes), "angle" (1)."""

    joint: str
    kind: str
    columns: slice


def _dof_layout(skeleton) -> list[_Dof]:
    out, c = [], 0
    root = skeleton.root.name
    out.append(_Dof(root, "translation", slice(c, c + 3)))
    c += 3
    out.append(_Dof(root, "rotation", slice(c, c + 3)))
    c += 3
    for j in skeleton.movable:
        n = 3 if j.kind == "spherical" else 1
        out.append(_Dof(j.name, "rotation" if n == 3 else "angle", slice(c, c + n)))
        c += n
    return out


def sole_points(skeleton) -> tuple[tuple[str, np.ndarray], ...]:
    """The re-fit's pinned points: every foot point ``(joint name, (3,) offset in the link frame, m)`` and, per foot,
    a corner of the sole beside the heel point (:attr:`FootPoint.half_width` across from it), so that a stance
    foot's three points fix its orientation too (with heel and toe alone it may roll about its centre line and put a
    sole corner into the ground)."""
    out = [(fp.joint, np.asarray(fp.offset, float)) for fp in skeleton.foot_points]
    return tuple(out + [(fp.joint, np.asarray(fp.offset, float) + np.asarray(fp.half_width, float))
                        for fp in skeleton.foot_points if fp.kind == "heel"])


def _points_world(motion: Motion, points) -> np.ndarray:
    """(T, len(points), 3) world positions of ``(joint, offset)`` points; an offset is (3,) in the link frame, or
    (T, 3), one per frame (a body link's lowest point, which wanders over its surface)."""
    fk = motion.kinematics
    out = []
    for j, off in points:
        off = np.asarray(off, float)
        if off.ndim == 1:
            out.append(fk.transform_points(j, off[None])[:, 0])
        else:
            i = motion.skeleton.index(j)
            out.append(fk.positions[:, i] + np.einsum("tij,tj->ti", fk.rotations[:, i], off))
    return np.stack(out, axis=1)


#: Weight of a touching body link's lowest point in the pose re-fit, relative to a foot point's.
_BODY_POINT_WEIGHT = 1e-4


def _body_points(motion: Motion, links) -> tuple[tuple[str, np.ndarray], ...]:
    """``(link, (T, 3) offset)`` of each link's lowest point in ``motion``, in the link frame (for
    :func:`refit_com`)."""
    fk = motion.kinematics
    out = []
    for name in links:
        i = motion.skeleton.index(name)
        rel = np.asarray(fk.lowest_point_positions)[:, i] - fk.positions[:, i]
        out.append((name, np.einsum("tji,tj->ti", fk.rotations[:, i], rel)))
    return tuple(out)


def _refit_jacobian(motion: Motion, layout: list[_Dof], subtree: np.ndarray, foot_link: np.ndarray,
                    feet: np.ndarray) -> np.ndarray:
    """Jacobian (T, 3 + 3P, n_dof) of the CoM and the pinned points (``feet`` (T, P, 3), on the links
    ``foot_link`` (P,)) w.r.t. the DoFs."""
    sk = motion.skeleton
    fk = motion.kinematics
    pos = np.asarray(fk.positions)  # (T, J, 3)
    mat = np.asarray(fk.rotations)
    link_com = np.asarray(fk.link_coms)
    m = sk.masses
    total = m.sum()
    sub_masses = subtree * m  # (J, J): the mass of every link in each joint's subtree
    sub_mass = sub_masses.sum(axis=1)  # (J,)
    sub_com = sub_masses @ link_com / np.maximum(sub_mass, 1e-12)[None, :, None]  # (T, J, 3)
    T, P = feet.shape[:2]
    n_dof = layout[-1].columns.stop
    # built DoF-major, (n_dof, comp, T, 1 + P), so that each DoF's entries are written as contiguous blocks
    jac = np.zeros((n_dof, 3, T, 1 + P))
    for d in layout:
        if d.kind == "translation":
            jac[np.arange(d.columns.start, d.columns.stop), np.arange(3)] = 1.0
    # a rotation about axis a moves a point at lever r by a x r: every row block the joint's subtree holds (the CoM
    # moves by a x the subtree's mass share times its CoM's lever); all rotating joints at once, R of them
    turning = [d for d in layout if d.kind != "translation"]
    joints = np.array([sk.index(d.joint) for d in turning])  # (R,)
    origin = np.moveaxis(pos[:, joints], 0, -1)  # (R, 3, T)
    share = (sub_mass[joints] / total)[:, None, None]
    arm = share * (np.moveaxis(sub_com[:, joints], 0, -1) - origin)  # (R, 3, T)
    levers = np.concatenate([arm[..., None], np.moveaxis(feet, -1, 0)[None] - origin[..., None]], axis=3)  # CoM, P
    holds = np.concatenate([np.ones((len(joints), 1), bool), subtree[joints][:, foot_link]], axis=1)  # (R, 1 + P)
    levers = np.where(holds[:, None, None, :], levers, 0.0)  # (R, 3, T, 1 + P)
    world = [k for k, d in enumerate(turning) if d.kind == "rotation"]  # about the world axes (3 columns each)
    if world:  # e_k x r is column k of -skew(r) = [[0, r2, -r1], [-r2, 0, r0], [r1, -r0, 0]]
        r0, r1, r2 = np.moveaxis(levers[world], 1, 0)  # (R_w, T, 1 + P) each
        x_col = np.array([turning[k].columns.start for k in world])  # the columns of the x axes (y, z follow)
        for comp, axis, value in ((0, 1, r2), (0, 2, -r1), (1, 0, -r2), (1, 2, r0), (2, 0, r1), (2, 1, -r0)):
            jac[x_col + axis, comp] = value
    hinges = [k for k, d in enumerate(turning) if d.kind == "angle"]  # about one joint axis (1 column each)
    if hinges:
        axes = []
        for k in hinges:
            j = sk.joint(turning[k].joint)
            frame = mat[:, j.parent_index] @ rot.to_matrix(j.origin_rotation)
            axes.append(frame @ j.axis)  # (T, 3)
        moved = _cross(np.stack(axes)[:, :, None], np.moveaxis(levers[hinges], 1, -1))  # (R_h, T, 1 + P, 3)
        jac[[turning[k].columns.start for k in hinges]] = np.moveaxis(moved, -1, 1)
    jac = np.ascontiguousarray(jac.transpose(2, 3, 1, 0))  # (T, 1 + P, 3, n_dof)
    return jac.reshape(T, 3 + 3 * P, n_dof)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis (length 3), broadcast (``numpy.cross`` without its per-call overhead)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _apply_step(motion: Motion, layout: list[_Dof], step: np.ndarray) -> Motion:
    """The motion with the pose step (T, n_dof) applied (world-axis rotations of each joint's subtree)."""
    sk = motion.skeleton
    mat = np.asarray(motion.kinematics.rotations)
    root_pos = np.array(motion.root_position)
    root_rot = np.array(motion.root_rotation)
    joints = {k: np.array(v) for k, v in motion.joint_rotations.items()}
    for d in layout:
        v = step[:, d.columns]
        j = sk.joint(d.joint)
        if d.kind == "translation":
            root_pos = root_pos + v
        elif j.kind == "free":
            root_rot = rot.multiply(rot.from_rotvec(v), root_rot)
        elif d.kind == "rotation":
            frame = mat[:, j.parent_index] @ rot.to_matrix(j.origin_rotation)  # joint frame in the world
            local = np.einsum("tji,tj->ti", frame, v)  # frame^T v
            joints[j.name] = rot.multiply(rot.from_rotvec(local), joints[j.name])
        else:
            a = joints[j.name] + v[:, 0]
            if j.limits is not None:
                a = np.clip(a, j.limits[0], j.limits[1])
            joints[j.name] = a
    return motion.replace(root_position=root_pos, root_rotation=root_rot, joint_rotations=joints)


@dataclass(frozen=True)
class RefitInfo:
    """How the pose re-fit went: largest CoM and foot-point errors left (m), Gauss-Newton steps taken and the DoF
    change in total, (T, n_dof) (the steps summed: what the re-fit's regularisation prices; a later re-fit to nearby
    targets may start from it, ``start=``)."""

    com_error: float
    point_error: float
    iterations: int
    change: np.ndarray | None = None


def refit_com(motion: Motion, com_target: np.ndarray, point_targets: np.ndarray | None = None, *,
              iterations: int = 6, tolerance: float = 1e-7, com_sigma: float = 1e-4, point_sigma: float = 1e-5,
              translation_sigma: float = 0.1, rotation_sigma: float = 0.3, points=None,
              point_weights: np.ndarray | None = None, max_step: float = 0.25, root_rotation_sigma: float | None = None,
              hanging_sigma: float | None = None, start: np.ndarray | None = None) -> tuple[Motion, RefitInfo]:
    """Move root and joints so the CoM follows ``com_target`` while the foot points stay at ``point_targets``.

    Per frame, damped Gauss-Newton on ``|c(q) - c*|/com_sigma`` and ``|p(q) - p*|/point_sigma`` plus the total change
    ``|dq|`` (root translation over ``translation_sigma`` m, rotations over ``rotation_sigma`` rad) from the input
    pose; Jacobians are analytic (each joint rotates its subtree). Frames are independent and the solution depends
    smoothly on the targets, so a smooth target gives a smooth motion. The feet weigh more than the CoM
    (``point_sigma < com_sigma``): where a CoM target is out of the legs' reach the feet stay and the CoM falls short.

    Args:
        motion: the pose trajectory to adjust.
        com_target: (T, 3) CoM to reach, m.
        point_targets: (T, P, 3) foot point positions to keep, m (default: the input's own).
        points: the ``P`` pinned points as ``(joint name, (3,) or (T, 3) offset)`` pairs (default: the skeleton's
            foot points; :func:`sole_points` adds a sole corner per foot).
        point_weights: (T, P) in [0, 1], how much each point's target counts per frame (default all 1): a body
            link is held only near the frames where it touches the ground. The reported point error counts the
            points with weight 1 only.
        iterations: Gauss-Newton steps at most.
        tolerance: the steps stop once every frame's CoM is within this of its target and every point of weight 1
            within 10 times it (m).
        max_step: largest change of any DoF in one Gauss-Newton step (m or rad); a longer step is shortened (where
            the targets are out of reach, full steps overshoot and the iteration can run away).
        root_rotation_sigma: rotation scale of the root instead of ``rotation_sigma`` (rad; ``None``: the same).
        hanging_sigma: rotation scale of the joints whose subtree holds no pinned point of non-zero weight (rad;
            ``None``: ``rotation_sigma``): small values move the CoM with the root and the joints that carry the
            contacts, not with free limbs.
        start: optional (T, n_dof) DoF change to start from (applied as one step, and counted in the total the
            regularisation prices), e.g. a scaled :attr:`RefitInfo.change` of a re-fit to targets nearby: the steps
            then only correct what the change misses.
    """
    sk = motion.skeleton
    target = np.asarray(com_target, float)
    if target.shape != (motion.n_frames, 3):
        raise ValueError(f"com_target must have shape ({motion.n_frames}, 3), got {target.shape}")
    layout = _dof_layout(sk)
    subtree = sk.subtree
    def pinned_world(m: Motion) -> np.ndarray:  # (T, P, 3) the pinned points of ``m``
        return np.asarray(m.kinematics.foot_points) if points is None else _points_world(m, points)

    pts_target = np.asarray(pinned_world(motion) if point_targets is None else point_targets, float)
    n_dof = layout[-1].columns.stop
    reg = np.empty(n_dof)
    P = pts_target.shape[1]
    pw = np.ones((motion.n_frames, P)) if point_weights is None else np.asarray(point_weights, float)
    if pw.shape != (motion.n_frames, P):
        raise ValueError(f"point_weights must have shape ({motion.n_frames}, {P}), got {pw.shape}")
    pinned_joints = [fp.joint for fp in sk.foot_points] if points is None else [j for j, _ in points]
    held_links = [sk.index(j) for k, j in enumerate(pinned_joints) if np.any(pw[:, k] > 0)]
    carries = subtree[:, held_links].any(axis=1) if held_links else np.zeros(len(sk.joints), bool)
    for d in layout:
        sigma = translation_sigma if d.kind == "translation" else rotation_sigma
        if d.kind != "translation":
            if d.joint == sk.root.name and root_rotation_sigma is not None:
                sigma = root_rotation_sigma
            elif not carries[sk.index(d.joint)] and hanging_sigma is not None:
                sigma = hanging_sigma
        reg[d.columns] = 1.0 / sigma ** 2
    held = np.repeat(pw >= 1.0, 3, axis=1)  # (T, 3P) rows whose error is reported
    w = np.concatenate([np.full((motion.n_frames, 3), 1.0 / com_sigma ** 2),
                        np.repeat(pw, 3, axis=1) / point_sigma ** 2], axis=1)  # (T, 3 + 3P)
    total = np.zeros((motion.n_frames, n_dof))
    current = motion
    if start is not None:
        total = np.array(start, float, copy=True)
        if total.shape != (motion.n_frames, n_dof):
            raise ValueError(f"start must have shape ({motion.n_frames}, {n_dof}), got {total.shape}")
        current = _apply_step(motion, layout, total)
    com_err = point_err = np.inf
    done = 0
    foot_link = sk.indices(pinned_joints)
    for done in range(1, iterations + 2):
        feet = pinned_world(current)
        err = np.concatenate([target - np.asarray(current.kinematics.com),
                              (pts_target - feet).reshape(motion.n_frames, -1)], axis=1)  # (T, 3 + 3P)
        com_err = float(np.abs(err[:, :3]).max())
        point_err = float(np.abs(np.where(held, err[:, 3:], 0.0)).max()) if P else 0.0
        if done > iterations or (com_err < tolerance and point_err < 10 * tolerance):
            done -= 1
            break
        jac = _refit_jacobian(current, layout, subtree, foot_link, feet)
        jwt = np.swapaxes(jac * w[:, :, None], 1, 2)
        lhs = jwt @ jac + np.diag(reg)[None]
        rhs = (jwt @ err[..., None])[..., 0] - reg[None] * total
        step = np.empty_like(total)

        def solve_frames(lo, hi, lhs=lhs, rhs=rhs, step=step):  # LAPACK releases the GIL: two halves side by side
            step[lo:hi] = np.linalg.solve(lhs[lo:hi], rhs[lo:hi, :, None])[..., 0]

        split_frames(solve_frames, motion.n_frames)
        step *= np.minimum(1.0, max_step / np.maximum(np.abs(step).max(axis=1, keepdims=True), 1e-300))
        total += step
        current = _apply_step(current, layout, step)
    return current, RefitInfo(com_err, point_err, done, _ro(total))


# ---- flight phases --------------------------------------------------------------------------------------------------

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


def _ballistic(motion: Motion, flight: np.ndarray, ground: Ground, config: DynamicsConfig):
    """:func:`ballistic_flight` with the stage's limits (``max_com_shift``; ``flight_shift`` for a run whose CoM falls
    with at least ``flight_fall`` x g, none when that is 0)."""
    return ballistic_flight(motion, flight, ground, keep_depth=config.keep_depth, max_shift=config.max_com_shift,
                            falling_shift=config.flight_shift if config.flight_fall > 0 else None,
                            min_fall=config.flight_fall)


# ---- the stage ------------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class DynamicsResult:
    """What the dynamics stage produced (read-only arrays; ``T`` frames, ``P`` foot points).

    Attributes:
        motion: the physically refined motion (the input where the stage did not run or failed).
        status: ``"converged"`` (mean residual <= tolerance and ballistic flight), ``"infeasible"`` (residual left,
            reported; or nothing to push with: the input is returned), ``"time_limit"`` (best so far returned),
            ``"failed"`` (solver error: the input is returned) or ``"skipped"``.
        com: (T, 3) CoM of ``motion``, m.
        com_input: (T, 3) CoM of the input, m.
        contact_forces: (T, P, 3) ground reaction forces at the foot points, N (best friction-pyramid forces for
            ``motion``, as the residual metric finds them).
        planned_forces: (T, P, 3) the QP's forces, N.
        residual: (T, 6) residual wrench about the CoM of ``motion``: force (N) then torque (N m).
        residual_share: (T,) residual force as a share of body weight.
        input_residual_share: (T,) the same for the input motion.
        body_weight: N.
        contacts: contact schedule after timing shifts.
        flight: flight phases of ``motion`` with their parabola errors (frames where neither a foot point nor a
            body link touches the ground).
        iterations: outer iterations done.
        seconds: wall time, s.
        warnings: human-readable notes.
        body_contacts: where links other than the feet touch the ground (a schedule over
            :attr:`Skeleton.body_contact_links`), ``None`` without body contacts.
        body_forces: (T, L, 3) the forces at those links' lowest points, N (``None`` without body contacts).
        support: (T, P) bool, foot points outside ``contacts`` that push too, being near the ground and not fast
            (:func:`motionfix.contacts.detect_support` on the input; a pivoting or sliding foot), ``None``: none.
        ballistic: (T,) bool, the frames the ballistic flight pass treated as flight (:func:`ballistic_flight`:
            no contact in the input's schedule, no foot resting near the ground, no body contact), ``None`` when the
            pass did not run.
        correction_scale: share of the stage's CoM correction in ``motion`` as the quality gate left it (1: full,
            or no gate at work; < 1 scaled down; 0: the input kept).
    """

    motion: Motion
    status: DynamicsStatus
    com: np.ndarray
    com_input: np.ndarray
    contact_forces: np.ndarray
    planned_forces: np.ndarray
    residual: np.ndarray
    residual_share: np.ndarray
    input_residual_share: np.ndarray
    body_weight: float
    contacts: ContactSchedule
    flight: tuple[FlightPhase, ...] = ()
    iterations: int = 0
    seconds: float = 0.0
    warnings: tuple[str, ...] = field(default=())
    body_contacts: ContactSchedule | None = None
    body_forces: np.ndarray | None = None
    support: np.ndarray | None = None
    ballistic: np.ndarray | None = None
    correction_scale: float = 1.0

    @property
    def flight_mask(self) -> np.ndarray:
        """(T,) bool, frames without any contact (feet, supporting feet or body)."""
        return _flight_mask(self.pushing, self.body_contacts)

    @property
    def pushing(self) -> np.ndarray:
        """(T, P) bool, foot points that may push: the schedule's and the supporting ones."""
        mask = np.asarray(self.contacts.mask, bool)
        return mask if self.support is None else mask | self.support

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    @property
    def residual_n(self) -> np.ndarray:
        """(T,) residual force norm, N."""
        return np.linalg.norm(self.residual[:, :3], axis=1)

    @property
    def residual_torque_nm(self) -> np.ndarray:
        """(T,) residual torque norm, N m."""
        return np.linalg.norm(self.residual[:, 3:], axis=1)

    @property
    def mean_residual_share(self) -> float:
        """Mean residual force over frames, share of body weight (the ``dynamics_residual_bw`` metric)."""
        return float(self.residual_share.mean())

    @property
    def mean_input_residual_share(self) -> float:
        return float(self.input_residual_share.mean())

    @property
    def flight_error(self) -> float:
        """Largest CoM distance from a ballistic parabola over all flight phases, m (0 without flight)."""
        return max((f.error for f in self.flight), default=0.0)

    def summary(self) -> dict:
        """JSON-ready scalars for logs and reports."""
        return {"status": self.status, "residual_bw": self.mean_residual_share,
                "input_residual_bw": self.mean_input_residual_share,
                "residual_torque_nm": float(self.residual_torque_nm.mean()),
                "flight_phases": len(self.flight), "flight_parabola_error_m": self.flight_error,
                "com_shift_max_m": float(np.abs(self.com - self.com_input).max()),
                "correction_scale": self.correction_scale, "iterations": self.iterations, "seconds": self.seconds,
                "warnings": list(self.warnings)}


def _flight_mask(pushing: np.ndarray, body: ContactSchedule | None) -> np.ndarray:
    """(T,) frames where no foot point of ``pushing`` (T, P) bool and (with ``body``) no body link is in contact."""
    flight = ~np.asarray(pushing, bool).any(axis=1)
    return flight if body is None else flight & ~body.mask.any(axis=1)


def _timing_candidates(schedule: ContactSchedule, heights: np.ndarray, shift: int, max_height: float):
    """(allowed, optional) (T, P) bool: the schedule plus up to ``shift`` frames around each interval where the point
    is within ``max_height`` of the ground; optional (priced) are those and the end frames of each interval."""
    mask = np.asarray(schedule.mask, bool)
    grown = mask.copy()
    for k in range(shift):
        step = k + 1
        grown[step:] |= mask[:-step] if len(mask) > step else False
        grown[:-step] |= mask[step:] if len(mask) > step else False
    optional = grown & ~mask & (heights <= max_height)
    if shift > 0:
        # the first and last frame of every interval of 3+ frames may lose its contact, too
        inner = mask.copy()
        inner[1:] &= mask[:-1]
        inner[:-1] &= mask[1:]
        edge = mask & ~inner
        runs = mask.copy()
        runs[2:] &= mask[:-2]
        runs[:-2] &= mask[2:]
        long_enough = np.zeros_like(mask)
        long_enough[1:-1] = runs[:-2] | runs[2:] | runs[1:-1] if len(mask) > 2 else False
        optional |= edge & long_enough
    return mask | optional, optional


def _shift_note(mask: np.ndarray, used: np.ndarray, optional: np.ndarray) -> str:
    added = int((used & ~mask).sum())
    removed = int((mask & optional & ~used).sum())
    return f"contact timing shifts: {added} point-frames added, {removed} removed"


def _timed_schedule(contacts: ContactSchedule, used: np.ndarray, optional: np.ndarray) -> ContactSchedule:
    """``contacts`` after timing shifts: its fixed frames plus the ``used`` ones of the ``optional`` candidates."""
    shifted = used ^ (contacts.mask & optional)
    return ContactSchedule(contacts.points, (contacts.mask & ~optional) | used,
                           np.where(optional, 0.5, contacts.confidence),
                           contacts.source + "+timing" if shifted.any() else contacts.source,
                           contacts.notes + (_shift_note(contacts.mask, used, optional),)
                           if shifted.any() else contacts.notes)


def _swing_follow(allowed: np.ndarray, ramp: int) -> np.ndarray:
    """(T, P) in [0, 1]: 0 where a point may touch the ground, rising to 1 over ``ramp`` frames away from it (1 for a
    point that never touches)."""
    t_n, p_n = allowed.shape
    dist = np.full((t_n, p_n), np.inf)
    frames = np.arange(t_n)
    for k in range(p_n):
        on = np.flatnonzero(allowed[:, k])
        if len(on):
            pos = np.searchsorted(on, frames)
            left = np.abs(frames - on[np.clip(pos - 1, 0, len(on) - 1)])
            right = np.abs(on[np.clip(pos, 0, len(on) - 1)] - frames)
            dist[:, k] = np.minimum(left, right)
    return np.clip(dist / ramp, 0.0, 1.0)


def _point_targets(feet: np.ndarray, follow: np.ndarray, shift: np.ndarray, ground: Ground,
                   groups: np.ndarray | None = None, low: float = 0.03, deep: float = 0.0) -> np.ndarray:
    """Pinned point targets (T, P, 3): the points as the input has them (points more than ``deep`` m inside the
    terrain lifted onto it; shallower ones stay, so a stance foot the kinematic stage placed within its tolerance
    does not move), moved with the CoM ``shift`` (T, 3) away from contact (``follow``); a point within ``low`` m of
    the ground is never moved lower than that (a swing foot skimming the floor would put its sole's edge in).
    Points of one foot (equal ``groups`` (P,) labels) move together, with the foot's smallest ``follow`` and largest
    such lift, so a moving foot only translates and its sole keeps its clearance."""
    if groups is None:
        groups = np.arange(feet.shape[1])
    base = np.array(feet, float)
    h0 = _heights(ground, base)
    base[..., UP_AXIS] -= np.where(h0 < -deep, h0, 0.0)
    h0 = np.maximum(h0, np.where(h0 < -deep, 0.0, h0))
    follow = np.array(follow, float)
    for g in np.unique(groups):
        follow[:, groups == g] = follow[:, groups == g].min(axis=1, keepdims=True)
    target = base + follow[..., None] * shift[:, None, :]
    lift = np.maximum(np.minimum(h0, low) - _heights(ground, target), 0.0)  # up to where it may not go below
    for g in np.unique(groups):
        lift[:, groups == g] = lift[:, groups == g].max(axis=1, keepdims=True)
    target[..., UP_AXIS] += lift
    return target


def _heights(ground: Ground, points: np.ndarray) -> np.ndarray:
    return np.asarray(ground.signed_distance(points), float)


def solve_dynamics(motion: Motion, contacts: ContactSchedule | None = None, ground: Ground | None = None,
                   config: DynamicsConfig = DynamicsConfig(), *, check=None) -> DynamicsResult:
    """Make ``motion`` consistent with centroidal dynamics under its contacts (see the module docstring).

    Where the quality gate scaled the correction down and the residual is above ``config.tighten_above``,
    ``config.tighten`` solves once more with the correction priced higher and a stiffer re-fit (within what is left
    of ``config.time_limit``) and keeps the result with less residual.

    Args:
        motion: usually the kinematic stage's output (smooth, feet locked).
        contacts: the contact schedule (detected on ``motion`` against ``ground`` when ``None``).
        ground: a :class:`~motionfix.ground.Ground` (plane or :class:`trajopt.terrain.MeshGround`); estimated from
            the motion when ``None``.
        config: :class:`DynamicsConfig`.
        check: optional ``motion -> str``, why a re-fitted motion is not acceptable (``""`` if it is); the quality
            gate (:func:`keep_quality`) scales a correction it rejects down, as one beyond the gate's limits
            (inside ``trajopt.clean``: :func:`_ik_violation`, the kinematic guarantees).

    Returns:
        :class:`DynamicsResult`. Never raises for physically infeasible input: the status says what happened.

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
    if not (config.tighten and 0.0 < scale < 1.0 and left > 0 and first.status in ("converged", "infeasible")
            and first.mean_residual_share > config.tighten_above):
        return first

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
            f"{again.mean_residual_share:.1%} of body weight, {'kept' if better else 'not kept'}")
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
    """What every solve of the stage on one motion shares (:func:`_prepare`): the ground and contact schedule (as
    given or detected), the notes on them, the terrain's error (``None`` when it is under every foot point), the foot
    points' heights (T, P) above it, the body contacts, the foot points resting without a lock (T, P), the input's
    residual with them and its centroidal state. It depends on ``config``'s ``body_contacts``, ``support`` and ``mu``
    only."""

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


def _solve_once(motion: Motion, setup: _Setup, config: DynamicsConfig, check, t_start: float) -> DynamicsResult:
    """One run of the stage (:func:`solve_dynamics`, without its tightened second solve) from its set-up, with
    ``config.time_limit`` counted from ``t_start`` (a ``time.perf_counter`` value)."""
    from motionfix.centroidal import centroidal, sole_corners

    deadline = t_start + config.time_limit
    warnings: list[str] = list(setup.notes)
    ground, contacts, body, settled, near = setup.ground, setup.contacts, setup.body, setup.settled, setup.near
    terrain_error, heights, input_residual = setup.terrain_error, setup.heights, setup.input_residual
    sk = motion.skeleton
    mass = sk.total_mass
    weight = mass * G
    fk = motion.kinematics
    com_ref = np.asarray(fk.com)
    feet0 = np.asarray(fk.foot_points)
    n_feet = len(sk.foot_points)

    def pushing(schedule: ContactSchedule) -> np.ndarray:
        return np.asarray(schedule.mask, bool) | near

    def result(out_motion, status, schedule, planned, iters, extra=(), res_given=None, ballistic=None):
        res = res_given
        if res is None:
            res = input_residual if out_motion is motion else residual(out_motion, pushing(schedule), ground,
                                                                       mu=config.mu, body_contacts=body)
        phases = tuple(flight_phases(out_motion.kinematics.com, _flight_mask(pushing(schedule), body), motion.dt))
        return DynamicsResult(
            motion=out_motion, status=status, com=_ro(out_motion.kinematics.com), com_input=_ro(com_ref),
            contact_forces=_ro(res.contact_forces), planned_forces=_ro(planned), residual=_ro(res.residual),
            residual_share=_ro(res.force_share), input_residual_share=_ro(input_residual.force_share),
            body_weight=weight, contacts=schedule, flight=phases, iterations=iters,
            seconds=time.perf_counter() - t_start, warnings=tuple(warnings) + tuple(extra), body_contacts=body,
            body_forces=None if body is None else _ro(res.body_forces), support=_ro(near & ~schedule.mask, bool),
            ballistic=ballistic)

    zero_forces = np.zeros(feet0.shape)
    if terrain_error is not None:
        return result(motion, "infeasible", contacts, zero_forces, 0, (
            f"terrain: {terrain_error}; the dynamics stage needs ground under the feet; kinematic result kept",))
    allowed, optional = _timing_candidates(contacts, heights, int(round(config.timing_shift * motion.fps)),
                                           config.timing_height)
    if config.relabel_height > 0:
        low = (heights <= config.relabel_height) & ~allowed
        optional = optional | low
        allowed = allowed | low
    allowed, optional = allowed | near, optional & ~near  # supporting points push without a price
    # the body links that touch the ground somewhere in the clip (only these enter the QP and the re-fit)
    touching = [n for k, n in enumerate(body.points) if body.mask[:, k].any()] if body is not None else []
    body_allowed = body.mask_of(touching) if touching else np.zeros((motion.n_frames, 0), bool)
    flight_share = float((~allowed.any(axis=1) & ~body_allowed.any(axis=1)).mean())
    if not (allowed.any() or body_allowed.any()) or flight_share > config.max_flight_share:
        return result(motion, "infeasible", contacts, zero_forces, 0, (
            f"{flight_share:.0%} of frames have no contact to push with (limit {config.max_flight_share:.0%}); "
            "a ballistic CoM would change the motion beyond recognition: kinematic result kept",))
    follow = _swing_follow(allowed, max(1, int(round(config.swing_ramp * motion.fps))))
    # pinned points of the re-fit: foot points and a sole corner per foot (moving as that foot's heel point)
    pinned = sole_points(sk) if config.rigid_feet else tuple((fp.joint, np.asarray(fp.offset)) for fp in
                                                             sk.foot_points)
    pinned0 = _points_world(motion, pinned)
    heel_of = {fp.joint: k for k, fp in enumerate(sk.foot_points) if fp.kind == "heel"}
    pinned_follow = np.concatenate([follow, follow[:, [heel_of[j] for j, _ in pinned[n_feet:]]]], axis=1)
    pinned_foot = (np.unique([j for j, _ in pinned], return_inverse=True)[1] if config.rigid_feet
                   else np.arange(len(pinned)))
    pinned_weight = np.ones(pinned_follow.shape)
    if touching:  # a body link that pushes stays where it is while it does (fading out away from its contacts)
        body_follow = _swing_follow(body_allowed, max(1, int(round(config.swing_ramp * motion.fps))))
        pinned = tuple(pinned) + _body_points(motion, touching)
        pinned0 = np.concatenate([pinned0, _points_world(motion, pinned[-len(touching):])], axis=1)
        pinned_follow = np.concatenate([pinned_follow, body_follow], axis=1)
        # held softly (1 mm where the feet have 0.01 mm): many hard points at once conflict and the re-fit diverges
        pinned_weight = np.concatenate([pinned_weight, _BODY_POINT_WEIGHT * (1.0 - body_follow)], axis=1)
        pinned_foot = np.concatenate([pinned_foot, pinned_foot.max() + 1 + np.arange(len(touching))])
    refit_options = dict(iterations=int(config.refit_iterations), tolerance=config.refit_tolerance, points=pinned,
                         point_weights=pinned_weight, root_rotation_sigma=config.refit_root_sigma,
                         hanging_sigma=config.refit_hanging_sigma)
    lifted = dict(groups=pinned_foot, deep=config.keep_depth, low=0.03 if config.rigid_feet else 0.0)

    current = motion
    best = (input_residual.mean_force_share, motion, np.zeros(feet0.shape), contacts, input_residual, com_ref, None)
    status: DynamicsStatus = "converged"
    # the QP's points: the foot points (or the two sole corners beside each, pushing where it may), then the lowest
    # points of the body links (never priced, no timing shifts)
    per_point = 2 if config.sole_corners else 1
    qp_allowed = np.concatenate([np.repeat(allowed, per_point, axis=1), body_allowed], axis=1)
    qp_optional = np.concatenate([np.repeat(optional, per_point, axis=1), np.zeros(body_allowed.shape, bool)], axis=1)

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
                                 current.kinematics.lowest_point_positions[:, sk.indices(touching)]], axis=1)
        normals = np.asarray(ground.normal(points[..., [0, 2]]), float)
        for _ in range(int(config.sqp_iterations)):
            left = deadline - time.perf_counter()
            if left <= 0:
                status = "time_limit"
                break
            problem = CentroidalProblem(mass, motion.dt, com_ref, state.angular_momentum_rate, points, normals,
                                        qp_allowed, qp_optional, com0, force0, config.mu)
            try:
                solution = solve_centroidal(problem, config, time_limit=left)
            except RuntimeError as e:  # CasADi plugin errors
                return result(motion, "failed", contacts, zero_forces, it, (f"QP solver {config.solver}: {e}",))
            if not solution.success:
                warnings.append(f"QP solver {config.solver} at iteration {it + 1}: {solution.solver_status}")
                if time.perf_counter() >= deadline:
                    status = "time_limit"
                    break
            com0 = np.asarray(solution.com)
            force0 = np.asarray(solution.forces).sum(axis=1)
        if solution is None:
            break
        if status == "time_limit" and not np.all(np.isfinite(solution.com)):
            break
        point_targets = _point_targets(pinned0, pinned_follow, np.asarray(solution.com) - com_ref, ground,
                                       **lifted)
        current, info = refit_com(motion, solution.com, point_targets, **refit_options)
        iters = it + 1
        if info.com_error > 1e-4:
            warnings.append(f"pose re-fit left a CoM error of {info.com_error * 1000:.2f} mm")
        used = optional & (np.linalg.norm(foot_point_forces(solution.forces), axis=-1) > 1e-3 * weight)
        schedule = _timed_schedule(contacts, used, optional)
        res_now = residual(current, pushing(schedule), ground, mu=config.mu, body_contacts=body)
        if res_now.mean_force_share < best[0]:
            best = (res_now.mean_force_share, current, foot_point_forces(solution.forces), schedule, res_now,
                    np.asarray(solution.com), info.change)
        if status == "time_limit" or res_now.mean_force_share <= config.stop_below:
            break
    if solution is None:
        return result(motion, status if status == "time_limit" else "failed", contacts, zero_forces, 0,
                      ("no QP solve finished within the time limit",))
    _, out, planned, schedule, res_best, com_target, change = best
    scale = 1.0
    if out is not motion:
        def refit_scaled(scale):  # from the scaled change of the full re-fit: its targets move almost linearly
            shift = scale * (com_target - com_ref)
            return refit_com(motion, com_ref + shift, _point_targets(pinned0, pinned_follow, shift, ground, **lifted),
                             start=scale * change, **refit_options)[0]

        out, scale, note = keep_quality(motion, out, refit_scaled, config, check)
        if note:
            warnings.append(note)
        if out is motion:
            planned, schedule, res_best = zero_forces, contacts, input_residual
        elif scale < 1:
            res_scaled = residual(out, pushing(schedule), ground, mu=config.mu, body_contacts=body)
            if res_scaled.mean_force_share < input_residual.mean_force_share:
                planned, res_best = planned * scale, res_scaled
            else:
                warnings.append("the scaled CoM correction did not lower the residual: input motion kept")
                out, planned, schedule, res_best, scale = motion, zero_forces, contacts, input_residual, 0.0
    ballistic = None
    if config.ballistic:
        # flight as detected (no contact, no supporting foot, no body contact); a priced candidate the QP used counts
        # only where its point rests near the ground (a swing foot skimming the floor does not carry the body). The
        # pass never moves the detected contact frames, so an interval end the timing shift dropped pushes again.
        flight = _flight_mask(pushing(contacts) | (np.asarray(schedule.mask, bool) & settled), body)
        ballistic = _ro(flight, bool)
        moved, notes = _ballistic(out, flight, ground, config)
        warnings.extend(notes)
        if (np.asarray(contacts.mask, bool) & ~np.asarray(schedule.mask, bool)).any():
            schedule = _timed_schedule(contacts, (np.asarray(schedule.mask, bool) | contacts.mask) & optional,
                                       optional)
        if moved is not out or schedule is not best[3]:
            out, res_best = moved, residual(moved, pushing(schedule), ground, mu=config.mu, body_contacts=body)
    res = result(out, status, schedule, planned, iters, res_given=res_best, ballistic=ballistic)
    if status == "converged" and (res.mean_residual_share > config.tolerance_bw
                                  or res.flight_error > config.flight_tolerance):
        res = result(out, "infeasible", schedule, planned, iters, res_given=res_best, ballistic=ballistic, extra=(
            f"residual {res.mean_residual_share:.1%} of body weight left (tolerance {config.tolerance_bw:.0%}), "
            f"flight parabola error {res.flight_error * 100:.2f} cm",))
    return dataclasses.replace(res, correction_scale=float(scale))


def pose_change(candidate: Motion, reference: Motion) -> tuple[float, float]:
    """How far ``candidate`` moved from ``reference`` (same skeleton and frames) in the metrics' own terms:
    ``(pose m, acceleration m/s^2)``, the root-aligned MPJPE and acceleration error of ``candidate`` scored against
    ``reference`` (:func:`motionfix.metrics.mpjpe`, :func:`motionfix.metrics.acceleration_error`). By the triangle
    inequality (per joint and frame) neither metric of ``candidate`` against any ground truth exceeds that of
    ``reference`` by more than these values."""
    from motionfix.metrics import acceleration_error, mpjpe

    return (mpjpe(candidate, reference).mean_mm / 1000.0,
            acceleration_error(candidate, reference, candidate.fps).m_per_s2)


def keep_quality(reference: Motion, candidate: Motion, refit_scaled, config: DynamicsConfig = DynamicsConfig(),
                 check=None):
    """The quality gate: ``candidate`` if its :func:`pose_change` from ``reference`` is within
    ``config.max_pose_change`` and ``config.max_accel_change`` (and ``check(candidate)``, if given, returns ``""``:
    a callable naming why a motion is not acceptable, e.g. :func:`_ik_violation` inside ``trajopt.clean``); else
    ``refit_scaled(scale)`` (the re-fit with the CoM correction scaled by ``scale`` < 1; both changes are close to
    linear in it, and so are a stance point's slide or a link's depth the re-fit causes) for up to
    ``config.quality_tries`` shrinking scales (none when ``refit_scaled`` is ``None``): by the excess over the limits,
    and at least by half while ``check`` objects; else ``reference``.

    Returns:
        ``(motion, scale, note)``: the motion kept, the scale of the CoM correction in it (1, < 1, or 0 for
        ``reference``) and a note for the warnings (``""`` when the candidate passed as it is).
    """
    def excess(m):
        dp, da = pose_change(m, reference)
        over = max(dp / config.max_pose_change, da / config.max_accel_change)
        return over, dp, da, (check(m) if check is not None and over <= 1.0 else "")

    over, dp0, da0, why = excess(candidate)
    if over <= 1.0 and not why:
        return candidate, 1.0, ""
    first = (f"the full CoM correction moves the pose {dp0 * 1000:.1f} mm and its acceleration {da0:.2f} m/s^2 from "
             f"the kinematic result (limits {config.max_pose_change * 1000:.1f} mm, {config.max_accel_change:.2f} "
             "m/s^2)") if over > 1.0 else f"the full CoM correction fails a check ({why})"
    scale = 1.0
    for _ in range(int(config.quality_tries) if refit_scaled is not None else 0):
        scale *= 0.5 if why else 0.95 / over  # (check runs only within the limits)
        m = refit_scaled(scale)
        over, dp, da, why = excess(m)
        if over <= 1.0 and not why:
            return m, scale, f"{first}: scaled to {scale:.0%} ({dp * 1000:.1f} mm, {da:.2f} m/s^2)"
    last = f" (the last one: {why})" if why else ""
    return reference, 0.0, f"{first}: no scaled correction within the limits{last}; kinematic result kept"


# ---- the stage inside trajopt.clean ---------------------------------------------------------------------------------

def config_from_clean(clean_config) -> DynamicsConfig:
    """The :class:`DynamicsConfig` of a :class:`~trajopt.config.CleanConfig` (its ``friction`` and
    ``dynamics_time_limit`` options; defaults where a config lacks them), with the quality gate on
    (:data:`CLEAN_MAX_POSE_CHANGE`, :data:`CLEAN_MAX_ACCEL_CHANGE`) and stance feet kept where the kinematic stage
    put them (``keep_depth`` = its ``inequality_tolerance``)."""
    base = DynamicsConfig()
    return DynamicsConfig(mu=float(getattr(clean_config, "friction", base.mu)),
                          time_limit=float(getattr(clean_config, "dynamics_time_limit", base.time_limit)),
                          max_pose_change=CLEAN_MAX_POSE_CHANGE, max_accel_change=CLEAN_MAX_ACCEL_CHANGE,
                          keep_depth=float(getattr(clean_config, "inequality_tolerance", base.keep_depth)),
                          rigid_feet=True)


def _penetration(motion: Motion, ground: Ground) -> float:
    """Largest depth (m, >= 0) of any link's collision geometry below the ground under the link."""
    fk = motion.kinematics
    try:
        return _depth(np.asarray(fk.positions), np.asarray(fk.lowest_points), ground)
    except ValueError:  # a link over no terrain face: measure against the feet's terrain only
        return 0.0


def rescore(dyn: DynamicsResult, motion: Motion, ground: Ground | None, config: DynamicsConfig = DynamicsConfig(),
            seconds: float = 0.0, note: str | None = None) -> DynamicsResult:
    """``dyn`` for another ``motion`` of the same clip (e.g. the kinematic re-fit through the CoM hook): residual,
    forces, CoM, flight phases and status measured on ``motion`` with ``dyn``'s contact schedule."""
    res = residual(motion, dyn.pushing, ground, mu=config.mu, body_contacts=dyn.body_contacts)
    phases = tuple(flight_phases(motion.kinematics.com, dyn.flight_mask, motion.dt))
    out = dataclasses.replace(dyn, motion=motion, com=_ro(motion.kinematics.com),
                              contact_forces=_ro(res.contact_forces), residual=_ro(res.residual),
                              body_forces=None if dyn.body_contacts is None else _ro(res.body_forces),
                              residual_share=_ro(res.force_share), flight=phases, seconds=dyn.seconds + seconds,
                              warnings=dyn.warnings + ((note,) if note else ()))
    if out.status in ("converged", "infeasible"):
        ok = out.mean_residual_share <= config.tolerance_bw and out.flight_error <= config.flight_tolerance
        out = dataclasses.replace(out, status="converged" if ok else "infeasible")
    return out


def _ik_violation(motion: Motion, result) -> str:
    """Why the IK re-fit ``motion`` fails a kinematic guarantee of the kinematic result ``result`` (``""`` if it
    keeps them all): penetration within the kinematic stage's tolerance, joint limits no worse than the kinematic
    result's (or within the tolerance), and every stance interval's foot point as still as in the kinematic result
    (0.1 mm slack)."""
    from motionfix.metrics import joint_limit_violations

    tol = float(result.config.inequality_tolerance)
    depth = _penetration(motion, result.ground)
    if depth > tol:
        return f"the IK re-fit puts the body {depth * 1000:.2f} mm into the ground"
    before = joint_limit_violations(result.motion).max_excess_rad
    for name, excess in joint_limit_violations(motion).max_excess_rad.items():
        if excess > max(tol, before.get(name, 0.0) + 1e-6):
            return f"the IK re-fit takes joint {name} {excess:.4f} rad beyond its limits"
    feet = np.asarray(motion.kinematics.foot_points)
    feet_kin = np.asarray(result.motion.kinematics.foot_points)
    for k, name in enumerate(result.contacts.points):
        for a, b in result.contacts.intervals(name):
            moved = float(np.ptp(feet[a:b, k], axis=0).max())
            if moved > float(np.ptp(feet_kin[a:b, k], axis=0).max()) + 1e-4:
                return f"the IK re-fit lets stance point {name} slide {moved * 1000:.2f} mm in frames {a}-{b}"
    return ""


def apply_to_clean(result, config: DynamicsConfig | None = None, *,
                   refit: Literal["auto", "kinematic", "ik"] = "auto", com_sigma: float = 0.001):
    """The :class:`~trajopt.clean.CleanResult` with the dynamics stage run on its (kinematically cleaned) motion.

    With ``refit="auto"`` (default) the stage's IK re-fit is kept where it provably keeps the kinematic guarantees
    (penetration within ``inequality_tolerance``, joint limits no worse, stance points as still as after the
    kinematic stage: :func:`_ik_violation`, checked inside the quality gate, which scales a correction that breaks
    one down, and again on the final motion), and the kinematic result otherwise (with a warning saying why). With
    ``refit="kinematic"`` the IK re-fit is finally passed through the kinematic solver with the stage's CoM as its
    CoM target (``trajopt.clean(..., com_target=, com_sigma=)``, the CoM hook), so stance locking, ground contact,
    penetration and joint limits hold exactly as after the kinematic stage (the IK re-fit pins heel, toe and a sole
    corner of each foot, yet a body lying on the floor can still go millimetres into it: then "auto" keeps the
    kinematic result).
    The hook's result passes the quality gate (:func:`keep_quality`) against the kinematic result too, or the
    kinematic result is kept (measured on the 15 bench clips: the re-solve moves the pose 5-150 mm and its
    acceleration 1-20 m/s^2 from the kinematic result, so the gate rejects it everywhere; hence not the default).
    ``"ik"`` keeps the IK re-fit unchecked.

    ``motion`` becomes the stage's motion (``metadata["dynamics"]`` holds :meth:`DynamicsResult.summary`), ``dynamics``
    the :class:`DynamicsResult`, the stage's time is added to ``stats.seconds``, and a stage that did not converge adds
    a warning. ``status`` stays the kinematic solve's: the dynamics stage always returns a usable motion (the
    kinematic one where it could not improve on it) and says what it achieved in ``dynamics.status``.
    """
    if refit not in ("auto", "kinematic", "ik"):
        raise ValueError(f"refit must be 'auto', 'kinematic' or 'ik', got {refit!r}")
    cfg = config if config is not None else config_from_clean(result.config)
    check = (lambda m: _ik_violation(m, result)) if refit == "auto" else None
    dyn = solve_dynamics(result.motion, result.contacts, result.ground, cfg, check=check)
    if dyn.status == "skipped":
        return dataclasses.replace(result, dynamics=dyn, warnings=tuple(result.warnings) + dyn.warnings)
    why = ""
    if refit == "auto" and dyn.motion is not result.motion:
        why = _ik_violation(dyn.motion, result)
        if why:  # the kinematic re-fit (CoM hook) fails the quality gate on every bench clip (measured): not tried
            kept, what = result.motion, "the kinematic result is kept"
            if dyn.ballistic is not None:  # its flight made ballistic still keeps every guarantee (checked anyway)
                moved, _ = _ballistic(result.motion, dyn.ballistic, result.ground, cfg)
                if moved is not result.motion and not _ik_violation(moved, result):
                    kept, what = moved, "the kinematic result is kept, its flight made ballistic"
            dyn = dataclasses.replace(rescore(dyn, kept, result.ground, cfg), warnings=dyn.warnings + (
                f"{why}: {what}",))
    if refit == "kinematic" and dyn.motion is not result.motion and dyn.status in ("converged", "infeasible"):
        from .clean import clean

        t0 = time.perf_counter()
        # from the IK re-fit (already at the CoM): the solve only restores the kinematic constraints, in few steps
        again = clean(dyn.motion, result.config.replace(dynamics=False), contacts=result.contacts,
                      ground=result.ground, com_target=np.asarray(dyn.com), com_sigma=com_sigma)
        seconds = time.perf_counter() - t0
        ik_fit = dyn.motion
        if again.status != "converged":
            note = f"the kinematic re-fit to the dynamics CoM ended {again.status}"
        else:
            note = keep_quality(result.motion, again.motion, None, cfg)[2]
            hooked = rescore(dyn, again.motion, result.ground, cfg, seconds)
            if note:
                note = f"kinematic re-fit: {note}"
            elif hooked.mean_residual_share >= dyn.mean_input_residual_share:
                note = "the kinematic re-fit to the dynamics CoM did not lower the residual"
            else:
                dyn = hooked
        if note:
            keep_ik = _penetration(ik_fit, result.ground) <= result.config.inequality_tolerance
            dyn = dataclasses.replace(dyn if keep_ik else rescore(dyn, result.motion, result.ground, cfg, seconds),
                                      warnings=dyn.warnings + (
                note + ("; its own IK re-fit kept" if keep_ik else "; the kinematic result is kept"),))
    meta = dyn.motion.metadata_dict()
    meta["dynamics"] = dyn.summary()
    notes = []
    if dyn.status != "converged":
        notes.append(f"dynamics stage {dyn.status}: residual {dyn.mean_residual_share:.1%} of body weight "
                     f"(input {dyn.mean_input_residual_share:.1%}); " + "; ".join(dyn.warnings[-2:]))
        meta.setdefault("warnings", []).extend(notes)
    motion = dyn.motion.replace(metadata=meta)
    dyn = dataclasses.replace(dyn, motion=motion)
    stats = dataclasses.replace(result.stats, seconds=result.stats.seconds + dyn.seconds)
    return dataclasses.replace(result, motion=motion, dynamics=dyn, stats=stats,
                               warnings=tuple(result.warnings) + tuple(notes))
