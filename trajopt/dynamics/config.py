"""The dynamics stage's settings (:class:`DynamicsConfig`) and constants."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from motionfix.options import option

__all__ = ["DynamicsConfig", "DynamicsStatus", "QP_SOLVERS", "MIN_FRAMES", "CLEAN_MAX_POSE_CHANGE",
           "CLEAN_MAX_ACCEL_CHANGE", "TIGHT_REFIT_SIGMA"]

#: What :attr:`DynamicsResult.status` can be.
DynamicsStatus = Literal["converged", "infeasible", "time_limit", "failed", "skipped"]

#: Clips shorter than this (frames) are passed through (``"skipped"``): too short for accelerations.
MIN_FRAMES = 8
#: The quality gate inside ``trajopt.clean`` (the default of ``CleanConfig.dynamics_options``): the dynamics result
#: may move the pose at most this far from the kinematic result (root-aligned mean joint displacement, m) ...
CLEAN_MAX_POSE_CHANGE = 0.015
#: ... and its root-aligned joint accelerations at most this much on average (m/s^2; 2 mm/frame^2 at 30 fps).
#: (The trade-off against other limits is measured in ``benchmarks/bench_dynamics.md``, section 6.)
CLEAN_MAX_ACCEL_CHANGE = 1.8
#: Rotation scale (rad) of the root and of the joints carrying no pinned point in the re-fit of the tightened second
#: solve (:attr:`DynamicsConfig.tighten`).
TIGHT_REFIT_SIGMA = 0.03
#: QP solvers of this stage (``DynamicsConfig.solver``): ``"ipm"`` (:func:`box_qp`, default), or the CasADi
#: plugins ``"osqp"`` and ``"piqp"`` (kept for comparison: on this problem's conditioning OSQP's first-order
#: iterations stall and PIQP misreports some instances as infeasible).
QP_SOLVERS = ("ipm", "osqp", "piqp")


@dataclass(frozen=True)
class DynamicsConfig:
    """Settings of the dynamics stage (SI units unless stated; ``bw`` = share of body weight); each field's help is
    its :func:`~motionfix.options.option` declaration (:func:`motionfix.options.describe`). Inside
    ``trajopt.clean`` it is ``CleanConfig.dynamics_options``.

    Raises:
        ValueError: a field out of its range, named with its value.
    """

    # ---- the centroidal problem ----
    mu: float = option(0.8, "friction coefficient of the contact pyramids")
    com_sigma: float = option(0.02, "CoM deviation from the kinematic CoM that costs as much as residual_sigma of "
                                    "residual", unit="m")
    max_com_shift: float = option(0.10, "hard bound on the CoM's deviation from the kinematic CoM, per axis", unit="m")
    residual_sigma: float = option(0.002, "residual force scale (small: the residual is driven to zero where "
                                          "feasible)", unit="bw")
    torque_sigma: float = option(0.01, "residual torque scale", unit="bw m")
    force_regularization: float = option(1e-2, "weight of |f|^2, keeping the force split well posed and the force "
                                               "blocks well conditioned for their elimination", unit="bw^-2")
    force_smoothness: float = option(0.0, "weight of frame-to-frame changes of the pyramid weights; 0 keeps each "
                                          "frame's forces separate, so the QP eliminates them frame by frame (fast)",
                                     unit="bw^-2")
    shift_accel_sigma: float = option(3.0, "acceleration scale of the CoM's deviation from the kinematic CoM (keeps "
                                           "the change smooth)", unit="m/s^2")
    # ---- where forces may act ----
    timing_shift: float = option(0.1, "contact intervals may grow by up to this long at each end (0 disables)",
                                 unit="s")
    timing_height: float = option(0.06, "a timing candidate frame's foot point must be within this height of the "
                                        "ground", unit="m")
    timing_price: float = option(0.02, "price of force at candidate frames (forces appear there only to remove "
                                       "residual)", unit="1/bw")
    relabel_height: float = option(0.03, "any frame where a foot point is within this height of the ground is a "
                                         "priced contact candidate too, so a missed contact does not become a flight "
                                         "phase (0 disables)", unit="m")
    support: bool = option(True, "foot points outside the contact schedule push too where they are near the ground "
                                 "and not fast (motionfix.contacts.detect_support, unpriced); off, only the schedule "
                                 "and the priced candidates push")
    body_contacts: bool = option(True, "links other than the feet push where they touch the ground (hands, knees, "
                                       "back: motionfix.contacts.detect_body_contacts), in the QP and the residual")
    swing_ramp: float = option(0.15, "foot points farther than this from their contacts move with the CoM correction "
                                     "instead of staying put (a ramp in between)", unit="s")
    # ---- iterations ----
    iterations: int = option(2, "outer iterations (QP, then pose re-fit)")
    stop_below: float = option(0.01, "the outer iterations stop once the re-fitted motion's mean residual is at or "
                                     "below this (0: always run all iterations)", unit="bw")
    sqp_iterations: int = option(1, "QP solves per outer iteration (re-linearising c x f)")
    refit_iterations: int = option(6, "Gauss-Newton steps of the pose re-fit, at most")
    refit_tolerance: float = option(1e-5, "the re-fit stops once every frame's CoM is within this of its target and "
                                          "every pinned point within 10 times it", unit="m")
    refit_root_sigma: float | None = option(None, "the re-fit's rotation scale of the root; smaller keeps the pelvis "
                                                  "from tilting to move the CoM (unset: refit_com's rotation_sigma, "
                                                  "0.3)", unit="rad")
    refit_hanging_sigma: float | None = option(None, "the re-fit's rotation scale of the joints that carry no pinned "
                                                     "point (arms, neck, trunk while only the feet touch; unset: "
                                                     "rotation_sigma)", unit="rad")
    refit_smooth_hz: float | None = option(None, "the re-fit couples the frames: where the CoM and the pins leave the "
                                                 "pose change free, it has no content much above this (unset: each "
                                                 "frame on its own; 2 Hz lowers the arms' jerk on real estimates, and "
                                                 "the quality gate then keeps more of the CoM correction: "
                                                 "benchmarks/bench_stage_jerk.md)", unit="Hz")
    time_limit: float = option(30.0, "wall-clock limit of the whole stage; the best motion so far is returned when "
                                     "it is hit", unit="s")
    # ---- the QP solver ----
    solver: str = option("ipm", "QP solver: ipm (the interior-point box QP), osqp or piqp (CasADi plugins)")
    max_qp_iterations: int = option(20000, "iteration limit handed to the QP solver (the interior-point method "
                                           "takes at most 200)")
    # ---- status ----
    tolerance_bw: float = option(0.05, "mean residual force at or below which the stage reports converged",
                                 unit="bw")
    flight_tolerance: float = option(0.01, "largest CoM deviation from a ballistic parabola in flight for "
                                           "converged", unit="m")
    max_flight_share: float = option(0.8, "clips with a larger share of frames without any allowed contact are "
                                          "infeasible")
    # ---- ballistic flight ----
    flight_shift: float = option(0.25, "the ballistic pass may move a flight run this far per axis, instead of "
                                       "max_com_shift, where the run's own CoM falls freely already (at least "
                                       "flight_fall x g: a real jump whose apex or timing the estimate got wrong)",
                                 unit="m")
    flight_fall: float = option(0.5, "the share of g above which a flight run's CoM falls freely (0: every run has "
                                     "the max_com_shift limit)")
    keep_depth: float = option(0.0, "pinned points at most this deep inside the terrain stay where they are (deeper "
                                    "ones are lifted onto it); inside trajopt.clean the kinematic "
                                    "inequality_tolerance", unit="m")
    rigid_feet: bool = option(False, "the re-fit pins a sole corner of each foot besides heel and toe and moves each "
                                     "foot as one, so a stance foot cannot roll a sole edge into the ground and a "
                                     "swing foot cannot dip below its height near the floor (on inside "
                                     "trajopt.clean)")
    # ---- the quality gate ----
    max_pose_change: float = option(float("inf"), "quality gate: largest root-aligned mean joint displacement from "
                                                  "the input motion (inf disables; inside trajopt.clean "
                                                  "CLEAN_MAX_POSE_CHANGE)", unit="m")
    max_accel_change: float = option(float("inf"), "quality gate: largest mean root-aligned joint acceleration "
                                                   "change from the input motion (inf disables; inside trajopt.clean "
                                                   "CLEAN_MAX_ACCEL_CHANGE)", unit="m/s^2")
    quality_tries: int = option(3, "re-fits with a smaller CoM correction before the gate gives up and keeps the "
                                   "input")
    tighten: bool = option(True, "where the gate scaled the correction down to s < 1 and the residual is above "
                                 "tighten_above, solve once more with the correction priced 1/s^2 higher and a "
                                 "stiffer re-fit (TIGHT_REFIT_SIGMA where unset), keeping the result with less "
                                 "residual")
    tighten_above: float = option(0.02, "the second solve of tighten runs only where the first result's mean "
                                        "residual is above this", unit="bw")
    sole_corners: bool = option(False, "the QP's feet push at the two sole corners beside each heel and toe point, "
                                       "as the residual metric's do; off, at the heel and toe points (a stricter "
                                       "model with half the force variables)")
    ballistic: bool = option(True, "finally translate the whole body in every flight run so its CoM follows a "
                                   "parabola exactly (root translation only; see ballistic_flight)")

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
        for name in ("refit_root_sigma", "refit_hanging_sigma", "refit_smooth_hz"):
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
