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
   position *and* orientation) and swing feet translate rigidly, never lower than they were near the floor. Frames
   are independent unless ``refit_smooth_hz`` is set: then, where the CoM and the pins leave the pose change free
   (arms, trunk), three final Gauss-Newton steps price the change's second difference too (one banded solve each),
   so the free limbs do not swing within a frame or two where the legs reach their stretch (off by default:
   ``benchmarks/bench_stage_jerk.md`` has what it gains and costs). The pose changes, so ``dL/dt`` changes: steps
   1-3 repeat up to ``iterations`` times (``stop_below``: no further once the re-fitted motion's residual is that
   low).
4. **Quality gate** (:func:`keep_quality`, on inside ``trajopt.clean``): the result may move the pose at most
   ``max_pose_change`` (root-aligned MPJPE against the kinematic result) and its accelerations at most
   ``max_accel_change``; beyond that the CoM correction is scaled down and re-fitted, or the input kept. A
   ``check`` callable may reject a re-fit as well (scaled down the same way, at least halved per try): inside
   ``trajopt.clean`` (:func:`trajopt.pipeline.apply_to_clean`) it is the kinematic guarantees (penetration, stance
   locks, joint limits: :func:`trajopt.pipeline.ik_violation`).
5. **Ballistic flight** (:func:`ballistic_flight`, ``ballistic``, on by default): every detected flight run (no foot
   contact, no supporting foot, no body contact) is finally translated as a whole onto the parabola through the CoM
   at its take-off and landing frames, so its CoM accelerates with exactly ``g`` and needs no force. Only the root
   moves, so root-aligned poses and accelerations, the gate's measures, are untouched: the gate's scaling of step 4
   does not hold flight back (``benchmarks/bench_dynamics.md``, section 6, compares with and without it). A run
   whose parabola lies farther than ``max_com_shift`` from the CoM (a "flight" of a kick whose stance was missed
   would become a hop of tens of centimetres) or would push the body into the ground is left as it is, with a note;
   a run whose own CoM falls freely already (a real jump, its apex or timing estimated wrong) may move up to
   ``flight_shift``.

The result (:class:`DynamicsResult`) reports the residual of the final motion as the metric computes it
(:func:`motionfix.centroidal.dynamics_residual`: N and N m per frame, and share of body weight), the contact forces,
the CoM, the contact schedule after timing shifts, and how far each flight phase's CoM is from a ballistic parabola.
Infeasible input (no contacts, mostly flying, terrain without faces under the feet) gives status ``"infeasible"`` and
the input motion; the time limit gives ``"time_limit"`` and the best motion so far; nothing hangs.

Modules (none imports the kinematic stage or the pipeline, :mod:`trajopt.pipeline`, which runs this stage after
the kinematic one):

* :mod:`trajopt.dynamics.config`: :class:`DynamicsConfig` and the stage's constants;
* :mod:`trajopt.dynamics.problem`: :class:`CentroidalProblem` (the specification), :func:`difference_operator`,
  :func:`residual`;
* :mod:`trajopt.dynamics.transcription`: :func:`transcribe` into the box QP;
* :mod:`trajopt.dynamics.qp`: :func:`box_qp`, the frame-wise Schur solver, :func:`solve_centroidal`;
* :mod:`trajopt.dynamics.refit`: :func:`refit_com` and the pinned points;
* :mod:`trajopt.dynamics.flight`: :func:`flight_phases`, :func:`ballistic_flight`;
* :mod:`trajopt.dynamics.schedule`: contact timing candidates;
* :mod:`trajopt.dynamics.quality`: :func:`pose_change`, :func:`keep_quality`;
* :mod:`trajopt.dynamics.result`: :class:`DynamicsResult`, :func:`rescore`;
* :mod:`trajopt.dynamics.stage`: :func:`solve_dynamics`, which ties them together.
"""

from __future__ import annotations

from .config import (CLEAN_MAX_ACCEL_CHANGE, CLEAN_MAX_POSE_CHANGE, MIN_FRAMES, QP_SOLVERS, TIGHT_REFIT_SIGMA,
                     DynamicsConfig, DynamicsStatus)
from .flight import FlightPhase, ballistic_flight, ballistic_within_limits, flight_phases, penetration
from .problem import CentroidalProblem, difference_operator, residual
from .qp import CentroidalSolution, _FrameSchur, box_qp, solve_centroidal
from .quality import keep_quality, pose_change
from .refit import (RefitInfo, _apply_step, _body_points, _dof_layout, _points_world, _refit_jacobian, refit_com,
                    sole_points)
from .result import DynamicsResult, rescore
from .stage import solve_dynamics
from .transcription import transcribe

__all__ = ["DynamicsConfig", "DynamicsResult", "FlightPhase", "CentroidalProblem", "CentroidalSolution", "RefitInfo",
           "solve_dynamics", "rescore", "transcribe", "solve_centroidal", "box_qp", "residual", "refit_com",
           "flight_phases", "difference_operator", "DynamicsStatus", "QP_SOLVERS", "MIN_FRAMES", "pose_change",
           "ballistic_flight", "ballistic_within_limits", "keep_quality", "penetration", "sole_points",
           "CLEAN_MAX_POSE_CHANGE", "CLEAN_MAX_ACCEL_CHANGE", "TIGHT_REFIT_SIGMA"]
