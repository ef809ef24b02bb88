"""The one derivative module: velocities, accelerations and jerks of sampled signals, built on pysindy.

Every time derivative of a motion signal in motionfix goes through :func:`derivative` (or the helpers below it), so
the whole toolkit shares one documented choice of method.

Methods (``method=``):

* ``"finite_difference"`` (**default**): pysindy's ``FiniteDifference`` (second-order accurate central differences
  inside, one-sided at the ends). Exact for polynomials up to degree 2, 1 ms on a (1000, 45) array. Metrics use it,
  because the field's acceleration error is defined on plain second differences.
* ``"smoothed"``: pysindy's ``SmoothedFiniteDifference`` (a Savitzky-Golay smoother, then finite differences), for
  noisy signals such as raw estimates; the window adapts to short clips.
* ``"spectral"``: pysindy's ``SpectralDerivative`` (FFT), for periodic (looping) signals.

The two finite-difference methods are linear and banded in time: for a uniform grid their operator (a sparse
(T, T) matrix) is read off pysindy once per length, spacing and order (by applying pysindy to a few probe columns,
:func:`_operator`), checked against a direct pysindy call, cached, and then applied as a sparse product. The result
is pysindy's to rounding, at a fraction of its per-call cost (it recomputes its stencils on every call).
"""
from __future__ import annotations

import functools

import numpy as np

from . import rotations as rot

__all__ = ["derivative", "operator", "velocity", "acceleration", "jerk", "angular_velocity", "METHODS",
           "DEFAULT_METHOD"]

METHODS = ("finite_difference", "smoothed", "spectral")
DEFAULT_METHOD = "finite_difference"


def _differentiator(method: str, order: int, n: int):
    import pysindy as ps

    if method == "finite_difference":
        return ps.FiniteDifference(order=2, d=order)
    if method == "smoothed":
        window = min(11, n if n % 2 == 1 else n - 1)
        poly = min(3, window - 1)
        return ps.SmoothedFiniteDifference(d=order, smoother_kws={"window_length": window, "polyorder": poly})
    if method == "spectral":
        return ps.SpectralDerivative(d=order)
    raise ValueError(f"unknown derivative method {method!r}; choose one of {', '.join(METHODS)}")


_PROBE_HALF_WIDTH = 24  # the methods' stencils reach at most ~15 samples (window 11 plus the boundary stencils)


@functools.lru_cache(maxsize=64)
def _operator(method: str, order: int, n: int, dt: float):
    """The sparse (n, n) operator of ``method``'s ``order``-th derivative on ``n`` samples ``dt`` apart, or ``None``
    where it cannot be read off (not banded within :data:`_PROBE_HALF_WIDTH`, or not pysindy's to rounding).

    Column ``j`` of a banded operator only reaches rows ``j - b .. j + b``, so summing the unit columns ``j = k mod
    (2 b + 1)`` into probe ``k`` and differentiating the ``2 b + 1`` probes gives every entry exactly once."""
    import scipy.sparse as sp

    b = _PROBE_HALF_WIDTH
    w = min(2 * b + 1, n)
    t = np.arange(n) * dt
    diff = _differentiator(method, order, n)
    probes = np.zeros((n, w))
    probes[np.arange(n), np.arange(n) % w] = 1.0
    y = np.asarray(diff._differentiate(probes, t), float)
    rows, cols = [], []
    for off in range(-b, b + 1):
        i = np.arange(max(0, -off), min(n, n - off))
        rows.append(i)
        cols.append(i + off)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    vals = y[rows, cols % w]
    op = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
    op.eliminate_zeros()
    check = np.random.default_rng(0).standard_normal((n, 2))
    direct = np.asarray(diff._differentiate(check, t), float)
    if not np.allclose(op @ check, direct, rtol=1e-9, atol=1e-9 * float(np.abs(direct).max(initial=1.0))):
        return None
    return op


def derivative(x: np.ndarray, dt: float, order: int = 1, method: str = DEFAULT_METHOD) -> np.ndarray:
    """The ``order``-th time derivative of ``x`` sampled every ``dt`` seconds along axis 0.

    Args:
        x: (T, ...) samples; any trailing shape.
        dt: sample spacing, seconds (> 0).
        order: 1 (velocity), 2 (acceleration) or 3 (jerk).
        method: see the module docstring.

    Returns:
        (T, ...) array in units of x per second**order. Fewer than ``order + 1`` samples give zeros (no information).
    """
    x = np.asarray(x, dtype=float)
    _check(dt, order)
    n = x.shape[0]
    flat = x.reshape(n, -1)
    if _too_short(n, order, method):
        if n < order + 1:
            return np.zeros_like(x)
        # too short for pysindy's stencils: plain differences, repeated to length
        d = np.diff(flat, n=order, axis=0) / dt ** order
        out = np.concatenate([d, np.repeat(d[-1:], order, axis=0)], axis=0)
        return out.reshape(x.shape)
    if order == 3 and method == "finite_difference":
        # pysindy's FiniteDifference stops at d=2 on short arrays: differentiate the acceleration once more
        acc = derivative(x, dt, 2, method)
        return derivative(acc, dt, 1, method)
    op = _cached_operator(n, dt, order, method)
    if op is not None:
        return np.asarray(op @ flat).reshape(x.shape)
    t = np.arange(n) * dt
    out = _differentiator(method, order, n)._differentiate(flat, t)
    return np.asarray(out).reshape(x.shape)


def operator(n: int, dt: float, order: int = 1, method: str = DEFAULT_METHOD):
    """The sparse (n, n) matrix ``D`` of :func:`derivative` on ``n`` samples ``dt`` apart: ``D @ x`` equals
    ``derivative(x, dt, order, method)`` for any (n, ...) ``x`` (the cached operator :func:`derivative` itself applies,
    as a copy), or ``None`` where :func:`derivative` applies none (the spectral method, third derivatives by finite
    differences, clips too short for pysindy's stencils)."""
    _check(dt, order)
    op = _cached_operator(n, dt, order, method)
    return None if op is None else op.copy()


def _check(dt: float, order: int) -> None:
    if not (dt > 0 and np.isfinite(dt)):
        raise ValueError(f"dt must be positive, got {dt}")
    if order not in (1, 2, 3):
        raise ValueError(f"order must be 1, 2 or 3, got {order}")


def _too_short(n: int, order: int, method: str) -> bool:
    """Too few samples for pysindy's stencils: :func:`derivative` takes plain differences."""
    return n < order + 2 or (method == "smoothed" and n < 5)


def _cached_operator(n: int, dt: float, order: int, method: str):
    """The cached operator :func:`derivative` applies to ``n`` samples, or ``None`` where it differentiates
    otherwise (plain differences on short clips, the finite-difference jerk as a derivative of the acceleration, a
    method that is not banded)."""
    if _too_short(n, order, method) or method not in ("finite_difference", "smoothed") or (
            order == 3 and method == "finite_difference"):
        return None
    return _operator(method, order, int(n), float(dt))


def velocity(x: np.ndarray, dt: float, method: str = DEFAULT_METHOD) -> np.ndarray:
    """First derivative along axis 0 (see :func:`derivative`)."""
    return derivative(x, dt, 1, method)


def acceleration(x: np.ndarray, dt: float, method: str = DEFAULT_METHOD) -> np.ndarray:
    """Second derivative along axis 0 (see :func:`derivative`)."""
    return derivative(x, dt, 2, method)


def jerk(x: np.ndarray, dt: float, method: str = DEFAULT_METHOD) -> np.ndarray:
    """Third derivative along axis 0 (see :func:`derivative`)."""
    return derivative(x, dt, 3, method)


def angular_velocity(q: np.ndarray, dt: float, frame: str = "world", method: str = DEFAULT_METHOD) -> np.ndarray:
    """Angular velocity (T, ..., 3), rad/s, of unit quaternions (T, ..., 4) (x, y, z, w) sampled every ``dt``.

    ``frame="world"`` gives omega in the fixed (parent) frame, ``"body"`` in the rotating (child) frame. The
    quaternions are made hemisphere-continuous first, then differentiated component-wise by :func:`derivative`:
    omega = 2 q' q* (world) or 2 q* q' (body).
    """
    q = rot.continuous(np.asarray(q, float), axis=0)
    qd = derivative(q, dt, 1, method)
    if frame == "world":
        w = 2.0 * rot.multiply(qd, rot.conjugate(q))
    elif frame == "body":
        w = 2.0 * rot.multiply(rot.conjugate(q), qd)
    else:
        raise ValueError(f"frame must be 'world' or 'body', got {frame!r}")
    return w[..., :3]
