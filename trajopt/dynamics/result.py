"""What the dynamics stage returns (:class:`DynamicsResult`) and :func:`rescore`, which measures it on another motion
of the same clip."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from motionfix.arrays import read_only as _ro
from motionfix.contacts import ContactSchedule
from motionfix.ground import Ground
from motionfix.motion import Motion

from .config import DynamicsConfig, DynamicsStatus
from .flight import FlightPhase, flight_phases
from .problem import residual

__all__ = ["DynamicsResult", "rescore"]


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
