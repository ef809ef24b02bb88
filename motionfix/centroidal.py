"""Centroidal quantities of a motion and its inverse-dynamics residual.

The humanoid's links carry masses and inertias (:attr:`Joint.mass`, :attr:`Joint.inertia` about the link centre of
mass in the link frame). From a motion's forward kinematics this module computes

* the whole-body centre of mass ``c`` (T, 3), m, and its velocity / acceleration (m/s, m/s^2);
* the centroidal linear momentum ``p = m c'`` (T, 3), kg m/s, and angular momentum about the CoM
  ``L = sum_i m_i (c_i - c) x (c_i' - c') + R_i I_i R_i^T w_i`` (T, 3), kg m^2/s, with link angular velocities ``w_i``
  from :func:`motionfix.derivatives.angular_velocity`;
* the **required external wrench** about the CoM, ``F = m (c'' - g)`` (N) and ``tau = dL/dt`` (N m): what the
  environment must push with for the motion to happen;
* the **dynamics residual**: the part of that wrench the contacts cannot supply. Every foot point in contact (at the
  two corners of the sole at its end, :func:`sole_corners`: a foot's centre of pressure may move across the sole as
  well as along it), and the lowest point of every other link touching the ground (``body_contacts``, from
  :func:`motionfix.contacts.detect_body_contacts`: hands, knees, back), may push with any non-negative combination
  of the four edges ``n +- mu t1``, ``n +- mu t2`` of a friction pyramid (inscribed in the friction cone of
  coefficient ``mu``, default 0.8) around the ground normal ``n``. Per frame the best contact forces solve the
  non-negative least-squares problem ``min_{lambda >= 0} |W (A lambda - w_req)|`` (SciPy's ``nnls``), with
  ``W = diag(1, 1, 1, 1/l, 1/l, 1/l)`` and ``l = 1 m`` (newtons and newton-metres weigh alike). The residual
  ``w_req - A lambda`` is reported in N and N m per frame and as a share of body weight ``m |g|``.

Consequences, tested: a rigid body in free fall has zero residual; one hovering in the air (no contacts, no
acceleration) has a residual force equal to its weight; any vertical acceleration other than ``-g`` during flight is
residual; a body standing still over its feet has (close to) none.

All time derivatives come from :mod:`motionfix.derivatives` (default: second-order finite differences).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import derivatives
from . import rotations as rot
from .conventions import GRAVITY, G
from .motion import Motion
from .arrays import read_only as _ro

__all__ = ["Centroidal", "DynamicsResidual", "centroidal", "required_wrench", "dynamics_residual",
           "contact_points", "sole_corners", "friction_pyramid", "friction_pyramids", "DEFAULT_MU",
           "TORQUE_LENGTH_SCALE"]

#: Default friction coefficient of the contact pyramid.
DEFAULT_MU: float = 0.8
#: Length (m) that converts residual torque to force units in the least-squares weighting (``W`` above).
TORQUE_LENGTH_SCALE: float = 1.0


@dataclass(frozen=True, eq=False)
class Centroidal:
    """Centroidal state of a motion (read-only arrays).

    Attributes:
        mass: total mass, kg.
        com: (T, 3) centre of mass, m.
        com_velocity: (T, 3) m/s.
        com_acceleration: (T, 3) m/s^2.
        linear_momentum: (T, 3) ``m c'``, kg m/s.
        angular_momentum: (T, 3) about the CoM, world axes, kg m^2/s.
        angular_momentum_rate: (T, 3) ``dL/dt``, N m.
    """

    mass: float
    com: np.ndarray
    com_velocity: np.ndarray
    com_acceleration: np.ndarray
    linear_momentum: np.ndarray
    angular_momentum: np.ndarray
    angular_momentum_rate: np.ndarray


def centroidal(motion: Motion, method: str = derivatives.DEFAULT_METHOD) -> Centroidal:
    """CoM, centroidal linear and angular momentum of ``motion`` (see the module docstring)."""
    sk = motion.skeleton
    fk = motion.kinematics
    dt = motion.dt
    m_i = sk.masses  # (J,)
    mass = float(m_i.sum())
    if mass <= 0:
        raise ValueError(f"skeleton {sk.name!r} has no mass; centroidal dynamics need link masses")
    c_i = np.asarray(fk.link_coms)  # (T, J, 3)
    c = np.asarray(fk.com)  # (T, 3)
    v_i = derivatives.velocity(c_i, dt, method)
    v = derivatives.velocity(c, dt, method)
    a = derivatives.acceleration(c, dt, method)
    # world angular velocity of every link
    q_world = rot.continuous(fk.quaternions(), axis=0)  # (T, J, 4)
    w_i = derivatives.angular_velocity(q_world, dt, frame="world", method=method)  # (T, J, 3)
    inertia_local = np.stack([j.inertia for j in sk.joints])  # (J, 3, 3)
    r = np.asarray(fk.rotations)  # (T, J, 3, 3)
    inertia_world = r @ inertia_local[None] @ np.swapaxes(r, -1, -2)
    spin = np.einsum("tjab,tjb->ta", inertia_world, w_i)
    orbit = np.einsum("j,tja->ta", m_i, np.cross(c_i - c[:, None], v_i - v[:, None]))
    ang = orbit + spin
    ang_rate = derivatives.velocity(ang, dt, method)
    return Centroidal(mass, _ro(c), _ro(v), _ro(a), _ro(mass * v), _ro(ang), _ro(ang_rate))


def required_wrench(motion: Motion, method: str = derivatives.DEFAULT_METHOD,
                    state: Centroidal | None = None) -> np.ndarray:
    """(T, 6) external wrench about the CoM the motion needs: force ``m (c'' - g)`` (N) then torque ``dL/dt`` (N m)."""
    s = state if state is not None else centroidal(motion, method)
    force = s.mass * (s.com_acceleration - GRAVITY)
    return np.concatenate([force, s.angular_momentum_rate], axis=1)


def friction_pyramids(normals: np.ndarray, mu: float = DEFAULT_MU) -> np.ndarray:
    """(..., 4, 3) edge directions ``n +- mu t1``, ``n +- mu t2`` of the friction pyramids around normals (..., 3)
    (normalised here); the tangent ``t1`` is ``n x e_x`` (``n x e_z`` where ``n`` is close to ``e_x``), and
    ``t2 = n x t1``."""
    n = np.asarray(normals, float)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    helper = np.where((np.abs(n[..., 0]) < 0.9)[..., None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(n, t1)
    return np.stack([n + mu * t1, n - mu * t1, n + mu * t2, n - mu * t2], axis=-2)


def friction_pyramid(normal: np.ndarray, mu: float = DEFAULT_MU) -> np.ndarray:
    """(4, 3) edge directions of the friction pyramid around one ``normal`` (3,) (:func:`friction_pyramids`)."""
    return friction_pyramids(np.asarray(normal, float)[None], mu)[0]


@dataclass(frozen=True, eq=False)
class DynamicsResidual:
    """Inverse-dynamics residual of a motion (read-only arrays; ``T`` frames, ``P`` foot points, ``L`` body links).

    Attributes:
        required: (T, 6) required external wrench about the CoM: force (N), torque (N m).
        supplied: (T, 6) the part the contacts supply (best non-negative pyramid forces).
        residual: (T, 6) ``required - supplied``: force (N), torque (N m).
        contact_forces: (T, P, 3) the foot contact forces found, N (zero for points not in contact).
        contact_mask: (T, P) bool, the foot contacts used.
        body_weight: ``m |g|``, N.
        mu: friction coefficient used.
        body_forces: (T, L, 3) forces at the lowest points of :attr:`Skeleton.body_contact_links`, N.
        body_mask: (T, L) bool, the body contacts used (all False without ``body_contacts``).
    """

    required: np.ndarray
    supplied: np.ndarray
    residual: np.ndarray
    contact_forces: np.ndarray
    contact_mask: np.ndarray
    body_weight: float
    mu: float
    body_forces: np.ndarray = None  # type: ignore[assignment]
    body_mask: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self):
        n = self.required.shape[0]
        if self.body_mask is None:
            object.__setattr__(self, "body_mask", _ro(np.zeros((n, 0), bool)))
        if self.body_forces is None:
            object.__setattr__(self, "body_forces", _ro(np.zeros(self.body_mask.shape + (3,))))

    @property
    def force_n(self) -> np.ndarray:
        """(T,) norm of the residual force, N."""
        return np.linalg.norm(self.residual[:, :3], axis=1)

    @property
    def torque_nm(self) -> np.ndarray:
        """(T,) norm of the residual torque about the CoM, N m."""
        return np.linalg.norm(self.residual[:, 3:], axis=1)

    @property
    def force_share(self) -> np.ndarray:
        """(T,) residual force as a share of body weight (1.0 = the whole weight unsupported)."""
        return self.force_n / self.body_weight

    @property
    def mean_force_share(self) -> float:
        """Mean over frames of :attr:`force_share` (the ``dynamics_residual_bw`` metric)."""
        return float(self.force_share.mean())

    @property
    def mean_force_n(self) -> float:
        return float(self.force_n.mean())

    @property
    def mean_torque_nm(self) -> float:
        return float(self.torque_nm.mean())


def _mask(contacts, shape: tuple[int, int], what: str) -> np.ndarray:
    if contacts is None:
        return np.zeros(shape, bool)
    mask = np.asarray(getattr(contacts, "mask", contacts), dtype=bool)
    if mask.shape != shape:
        raise ValueError(f"{what} contact mask must have shape {shape} (frames, {what} points), got {mask.shape}")
    return mask


def sole_corners(motion: Motion) -> np.ndarray:
    """(T, 2 P, 3) world positions of the sole corners of every foot point (:attr:`FootPoint.offset` -/+
    :attr:`FootPoint.half_width`: the two corners of the foot box's sole at the heel, then at the toe), in
    :attr:`Skeleton.foot_points` order, m. A foot pushes through these: its centre of pressure may lie anywhere on
    the sole, across the foot as well as along it."""
    fk = motion.kinematics
    sides = np.array([-1.0, 1.0])[:, None]
    return np.concatenate([fk.transform_points(fp.joint, np.asarray(fp.offset) + sides * np.asarray(fp.half_width))
                           for fp in motion.skeleton.foot_points], axis=1)


def contact_points(motion: Motion, contacts=None, body_contacts=None) -> tuple[np.ndarray, np.ndarray, int]:
    """Where contact forces may act: ``(points (T, 2 P + L, 3) m, mask (T, 2 P + L) bool, 2 P)``, the two sole
    corners of every foot point (:func:`sole_corners`, both in contact where the foot point is), then the lowest
    points of :attr:`Skeleton.body_contact_links`; ``contacts`` / ``body_contacts`` are schedules or bool masks over
    the foot points (T, P) and those links (``None``: none in contact)."""
    sk = motion.skeleton
    fk = motion.kinematics
    n, p = motion.n_frames, len(sk.foot_points)
    links = sk.body_contact_links
    if body_contacts is not None and getattr(body_contacts, "points", links) != links:
        raise ValueError(f"body contacts are over {body_contacts.points}; the skeleton's body contact links are "
                         f"{links}")
    foot = np.repeat(_mask(contacts, (n, p), "foot"), 2, axis=1)
    body = _mask(body_contacts, (n, len(links)), "body")
    idx = [sk.index(name) for name in links]
    pts = np.concatenate([sole_corners(motion), np.asarray(fk.lowest_point_positions)[:, idx]], axis=1)
    return pts, np.concatenate([foot, body], axis=1), 2 * p


def dynamics_residual(motion: Motion, contacts=None, ground=None, *, body_contacts=None, mu: float = DEFAULT_MU,
                      method: str = derivatives.DEFAULT_METHOD, state: Centroidal | None = None) -> DynamicsResidual:
    """The external wrench ``motion`` needs beyond what unilateral friction-pyramid contacts can supply.

    Args:
        motion: the motion.
        contacts: a :class:`~motionfix.contacts.ContactSchedule` or a (T, P) bool mask over
            :attr:`Skeleton.foot_points`; ``None`` means no foot contacts.
        ground: a :class:`~motionfix.ground.Ground` for the contact normals (default: level floor, normal +y).
        body_contacts: a schedule from :func:`motionfix.contacts.detect_body_contacts` or a (T, L) bool mask over
            :attr:`Skeleton.body_contact_links`; ``None``: only the feet push (without any contact, everything is
            residual).
        mu: friction coefficient (>= 0).
        method: derivative method (:mod:`motionfix.derivatives`).
        state: the motion's :func:`centroidal` state, if already computed (with ``method``).
    """
    from scipy.optimize import nnls

    if not (mu >= 0 and np.isfinite(mu)):
        raise ValueError(f"friction coefficient mu must be finite and >= 0, got {mu}")
    pts, mask, n_feet = contact_points(motion, contacts, body_contacts)
    state = centroidal(motion, method) if state is None else state
    req = required_wrench(motion, method, state)
    normals = (np.broadcast_to(np.array([0.0, 1.0, 0.0]), pts.shape) if ground is None
               else np.asarray(ground.normal(pts[..., [0, 2]]), float))
    edges = friction_pyramids(normals, mu)  # (T, P, 4, 3)
    lever = pts - np.asarray(state.com)[:, None]
    cols = np.concatenate([edges, np.cross(lever[:, :, None, :], edges)], axis=-1)  # (T, P, 4, 6) wrench per edge
    weight = np.array([1.0] * 3 + [1.0 / TORQUE_LENGTH_SCALE] * 3)
    weighted, target = cols * weight, req * weight
    lam = np.zeros(edges.shape[:3])  # (T, P, 4) force along each pyramid edge, N
    for t in np.flatnonzero(mask.any(axis=1)):
        active = np.flatnonzero(mask[t])
        lam[t, active] = nnls(weighted[t, active].reshape(-1, 6).T, target[t])[0].reshape(-1, 4)
    supplied = np.einsum("tpe,tpei->ti", lam, cols)
    forces = np.einsum("tpe,tpei->tpi", lam, edges)
    n = motion.n_frames
    foot_forces = forces[:, :n_feet].reshape(n, n_feet // 2, 2, 3).sum(axis=2)  # per foot point: its two corners
    return DynamicsResidual(_ro(req), _ro(supplied), _ro(req - supplied), _ro(foot_forces),
                            _ro(mask[:, :n_feet:2]), float(state.mass * G), float(mu), _ro(forces[:, n_feet:]),
                            _ro(mask[:, n_feet:]))
