"""Batched quaternion and rotation helpers, quaternions in ``(x, y, z, w)`` order (see :mod:`motionfix.conventions`).

All functions accept arrays with any leading batch shape ``(..., 4)`` / ``(..., 3)`` and never modify their inputs.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "normalize", "multiply", "conjugate", "rotate", "to_matrix", "from_matrix", "from_rotvec", "to_rotvec",
    "from_axis_angle", "from_euler", "to_euler", "continuous", "slerp", "geodesic_angle", "swing_twist",
    "identity",
]


def identity(shape: tuple[int, ...] = ()) -> np.ndarray:
    """Identity quaternions of the given batch shape, shape ``(*shape, 4)``."""
    q = np.zeros(tuple(shape) + (4,))
    q[..., 3] = 1.0
    return q


def normalize(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit quaternions and the original norms: ``(q / |q|, |q|)``. Zero-norm rows are returned as NaN."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return q / n[..., None], n


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


def conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4)."""
    q = np.asarray(q, dtype=float)
    x, y, z, w = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.stack([
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    ], axis=-1)
    return m.reshape(q.shape[:-1] + (3, 3))


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) of rotation matrices (..., 3, 3)."""
    m = np.asarray(m, dtype=float)
    flat = m.reshape(-1, 3, 3)
    q = Rotation.from_matrix(flat).as_quat()
    return q.reshape(m.shape[:-2] + (4,))


def from_rotvec(r: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) of rotation vectors (..., 3) (axis times angle, radians)."""
    r = np.asarray(r, dtype=float)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle, with its limit 1/2 at zero
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle ** 2 / 48.0)
    return np.concatenate([r * k, np.cos(half)], axis=-1)


def to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of unit quaternions, angle in [0, pi] (the shorter of q and -q)."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., 3:4] < 0, -q, q)
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., 3:4])
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(s > 1e-8, angle / np.where(s > 1e-8, s, 1.0), 2.0 + s ** 2 / 3.0)
    return v * k


def from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternions for rotations by ``angle`` (...) radians about unit ``axis`` (3,) or (..., 3)."""
    axis = np.asarray(axis, dtype=float)
    angle = np.asarray(angle, dtype=float)
    half = 0.5 * angle[..., None]
    return np.concatenate([np.broadcast_to(axis, half.shape[:-1] + (3,)) * np.sin(half), np.cos(half)], axis=-1)


def from_euler(seq: str, angles: np.ndarray, degrees: bool = False) -> np.ndarray:
    """Quaternions from Euler angles (SciPy's ``seq`` semantics: upper case intrinsic, lower case extrinsic)."""
    angles = np.asarray(angles, dtype=float)
    flat = angles.reshape(-1, angles.shape[-1])
    q = Rotation.from_euler(seq, flat, degrees=degrees).as_quat()
    return q.reshape(angles.shape[:-1] + (4,))


def to_euler(seq: str, q: np.ndarray, degrees: bool = False) -> np.ndarray:
    """Euler angles (..., 3) of unit quaternions (SciPy's ``seq`` semantics)."""
    q = np.asarray(q, dtype=float)
    e = Rotation.from_quat(q.reshape(-1, 4)).as_euler(seq, degrees=degrees)
    return e.reshape(q.shape[:-1] + (3,))


def continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` (time) so consecutive quaternions lie in the same hemisphere (dot product >= 0)."""
    q = np.array(q, dtype=float)
    q = np.moveaxis(q, axis, 0)
    if q.shape[0] > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
        q[1:] *= flips[..., None]
    return np.moveaxis(q, 0, axis)


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions, ``t`` in [0, 1] (broadcasts)."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    t = np.asarray(t, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-6
    safe = np.where(small, 1.0, sin_theta)
    w0 = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(small, t, np.sin(t * theta) / safe)
    out = w0 * q0 + w1 * q1
    return normalize(out)[0]


def geodesic_angle(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Angle (radians, in [0, pi]) of the rotation taking ``q0`` to ``q1``."""
    d = multiply(conjugate(q0), q1)  # relative rotation; atan2 stays accurate near zero, unlike arccos
    return 2.0 * np.arctan2(np.linalg.norm(d[..., :3], axis=-1), np.abs(d[..., 3]))


def swing_twist(q: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Decompose ``q = swing * twist`` with ``twist`` about unit ``axis`` (3,).

    Returns ``(swing, twist_angle)``: swing quaternions (..., 4) and signed twist angles (...) in (-pi, pi].
    """
    q = np.asarray(q, dtype=float)
    axis = np.asarray(axis, dtype=float)
    proj = np.sum(q[..., :3] * axis, axis=-1)
    twist_angle = 2.0 * np.arctan2(proj, q[..., 3])
    twist_angle = (twist_angle + np.pi) % (2 * np.pi) - np.pi
    twist = from_axis_angle(axis, twist_angle)
    swing = multiply(q, conjugate(twist))
    return swing, twist_angle
