"""The ground: where contacts happen and what nothing may go below.

:class:`Ground` is the interface every ground model implements (a plane here; a terrain mesh in
:mod:`trajopt.terrain`). Heights are along the world y axis (:mod:`motionfix.conventions`).
"""
from __future__ import annotations

import numpy as np

from .conventions import UP, UP_AXIS

__all__ = ["Ground", "PlaneGround", "fit_ground"]


class Ground:
    """Interface of a ground model."""

    def height(self, xz: np.ndarray) -> np.ndarray:
        """Ground height y (...) under horizontal positions ``xz`` (..., 2) = (x, z), metres."""
        raise NotImplementedError

    def normal(self, xz: np.ndarray) -> np.ndarray:
        """Unit upward surface normal (..., 3) under horizontal positions (..., 2)."""
        raise NotImplementedError

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Height (...) of points (..., 3) above the ground, metres (negative below)."""
        p = np.asarray(points, float)
        return p[..., UP_AXIS] - self.height(p[..., [0, 2]])

    def describe(self) -> dict:
        """A JSON-ready description (kind and parameters)."""
        raise NotImplementedError


class PlaneGround(Ground):
    """A plane through ``point`` (3,) with upward unit ``normal`` (3,) (its y component must be positive)."""

    def __init__(self, point=(0.0, 0.0, 0.0), normal=(0.0, 1.0, 0.0)):
        p = np.array(point, float)
        n = np.array(normal, float)
        if p.shape != (3,) or n.shape != (3,) or not np.all(np.isfinite(p)) or not np.all(np.isfinite(n)):
            raise ValueError(f"ground plane needs finite 3-vectors, got point {point} and normal {normal}")
        norm = np.linalg.norm(n)
        if norm < 1e-12 or n[UP_AXIS] / norm < 0.1:
            raise ValueError(f"ground normal must point upwards (positive y), got {normal}")
        self.point = p
        self.normal_vector = n / norm
        self.point.setflags(write=False)
        self.normal_vector.setflags(write=False)

    @classmethod
    def flat(cls, height: float = 0.0) -> "PlaneGround":
        """The level floor ``y = height``."""
        return cls((0.0, float(height), 0.0), UP)

    @property
    def is_level(self) -> bool:
        return bool(np.allclose(self.normal_vector, UP, atol=1e-12))

    @property
    def level_height(self) -> float:
        """Height at the world origin's (x, z) = (0, 0)."""
        return float(self.height(np.zeros(2)))

    def height(self, xz):
        xz = np.asarray(xz, float)
        n, p = self.normal_vector, self.point
        return p[1] - (n[0] * (xz[..., 0] - p[0]) + n[2] * (xz[..., 1] - p[2])) / n[1]

    def normal(self, xz):
        xz = np.asarray(xz, float)
        return np.broadcast_to(self.normal_vector, xz.shape[:-1] + (3,)).copy()

    def signed_distance(self, points):
        """Distance along the normal (the perpendicular distance, signed), metres."""
        return (np.asarray(points, float) - self.point) @ self.normal_vector

    def describe(self) -> dict:
        return {"kind": "plane", "point": self.point.tolist(), "normal": self.normal_vector.tolist()}

    def __repr__(self) -> str:
        return f"PlaneGround(point={self.point.round(4).tolist()}, normal={self.normal_vector.round(4).tolist()})"


def fit_ground(points: np.ndarray, weights: np.ndarray | None = None, *, scale: float = 0.01,
               level: bool | None = None, min_tilt: float = np.deg2rad(2.0)) -> PlaneGround:
    """Robust plane fit to stance points: Huber regression of ``y = a x + b z + c``.

    Args:
        points: (N, 3) points believed to be on the ground (e.g. foot points during detected contacts), metres.
        weights: (N,) non-negative weights (e.g. contact confidence); default 1.
        scale: Huber transition, metres: residuals beyond it count linearly (outlier contacts lose influence).
        level: force a level plane (fit ``c`` only) or a tilted one; default: level when the points span less than
            0.5 m horizontally (a tilt is not observable then) or the fitted tilt is below ``min_tilt``.
        min_tilt: tilts smaller than this (radians, default 2 degrees) are taken as noise on a level floor.

    Raises:
        ValueError: no points, or non-finite points.
    """
    from scipy.optimize import least_squares

    pts = np.asarray(points, float).reshape(-1, 3)
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, float).reshape(-1)
    if w.shape != (len(pts),):
        raise ValueError(f"weights must have shape ({len(pts)},), got {w.shape}")
    keep = (w > 0) & np.all(np.isfinite(pts), axis=1)
    pts, w = pts[keep], w[keep]
    if len(pts) == 0:
        raise ValueError("cannot fit a ground plane to no points (no stance points were found)")
    sw = np.sqrt(w / w.max())
    spread = np.ptp(pts[:, [0, 2]], axis=0).max() if len(pts) > 1 else 0.0
    if level is None:
        level = len(pts) < 10 or spread < 0.5
    y0 = float(np.median(pts[:, 1]))

    def fit_level() -> PlaneGround:
        res = least_squares(lambda c: sw * (pts[:, 1] - c[0]), [y0], loss="huber", f_scale=scale)
        return PlaneGround.flat(float(res.x[0]))

    auto = level is None
    if level or (auto and (len(pts) < 10 or spread < 0.5)):
        return fit_level()
    x, z = pts[:, 0], pts[:, 2]

    def resid(v):
        return sw * (pts[:, 1] - (v[0] * x + v[1] * z + v[2]))

    res = least_squares(resid, [0.0, 0.0, y0], loss="huber", f_scale=scale)
    a, b, c = res.x
    if auto and np.arctan(np.hypot(a, b)) < min_tilt:
        return fit_level()
    return PlaneGround((0.0, c, 0.0), (-a, 1.0, -b))
