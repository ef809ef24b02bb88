"""The centroidal problem of one clip (:class:`CentroidalProblem`, the specification the QP is transcribed from), the
derivative stencil as a matrix, and the residual metric it is measured by."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motionfix import derivatives
from motionfix.arrays import read_only as _ro
from motionfix.conventions import G
from motionfix.ground import Ground
from motionfix.motion import Motion

__all__ = ["CentroidalProblem", "difference_operator", "residual"]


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


def residual(motion: Motion, contacts, ground: Ground | None = None, mu: float = 0.8, state=None,
             body_contacts=None):
    """:func:`motionfix.centroidal.dynamics_residual` of ``motion`` (the metric itself, so a zero residual here is a
    zero residual there) with the stage's argument order. ``contacts``: schedule or (T, P) bool mask;
    ``body_contacts``: schedule or (T, L) mask over :attr:`Skeleton.body_contact_links`."""
    from motionfix.centroidal import dynamics_residual

    return dynamics_residual(motion, contacts, ground, body_contacts=body_contacts, mu=mu, state=state)
