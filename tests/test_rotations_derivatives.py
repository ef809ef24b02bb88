"""Quaternion helpers and the derivative module on analytic cases."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from motionfix import derivatives as d
from motionfix import rotations as rot


def test_quaternion_ops_agree_with_scipy():
    rng = np.random.default_rng(0)
    a = Rotation.random(50, random_state=1)
    b = Rotation.random(50, random_state=2)
    qa, qb = a.as_quat(), b.as_quat()
    np.testing.assert_allclose(rot.to_matrix(qa), a.as_matrix(), atol=1e-12)
    prod = rot.multiply(qa, qb)
    np.testing.assert_allclose(rot.to_matrix(prod), (a * b).as_matrix(), atol=1e-12)
    v = rng.normal(size=(50, 3))
    np.testing.assert_allclose(rot.rotate(qa, v), a.apply(v), atol=1e-12)
    np.testing.assert_allclose(rot.to_rotvec(rot.from_rotvec(a.as_rotvec())), a.as_rotvec(), atol=1e-9)
    np.testing.assert_allclose(rot.geodesic_angle(qa, qb), (a.inv() * b).magnitude(), atol=1e-9)


def test_swing_twist_recomposes_and_isolates_the_axis():
    q = Rotation.from_euler("xyz", [0.3, -0.2, 0.9]).as_quat()
    axis = np.array([0, 0, 1.0])
    swing, twist = rot.swing_twist(q, axis)
    np.testing.assert_allclose(rot.multiply(swing, rot.from_axis_angle(axis, twist)), q, atol=1e-12)
    assert abs(np.dot(swing[:3], axis)) < 1e-12  # the swing has no component about the axis
    _, pure = rot.swing_twist(rot.from_axis_angle(axis, np.array(0.7)), axis)
    assert pure == pytest.approx(0.7)


def test_continuous_removes_sign_flips():
    q = rot.from_axis_angle(np.array([0, 1.0, 0]), np.linspace(0, 3, 30))
    flipped = q * np.where(np.arange(30) % 3 == 1, -1, 1)[:, None]  # first frame kept
    np.testing.assert_allclose(rot.continuous(flipped), q, atol=1e-12)


def test_derivatives_are_exact_on_polynomials():
    dt = 1 / 30
    t = np.arange(60) * dt
    x = np.stack([3 * t + 1, t ** 2, -0.5 * t ** 2 + t], axis=1)
    np.testing.assert_allclose(d.velocity(x, dt)[:, 0], 3, atol=1e-9)
    np.testing.assert_allclose(d.acceleration(x, dt), np.broadcast_to([0, 2, -1], x.shape), atol=1e-6)
    np.testing.assert_allclose(d.jerk(t[:, None] ** 3, dt), 6, atol=1e-4)
    assert d.acceleration(x[:2], dt).shape == (2, 3)
    with pytest.raises(ValueError, match="unknown derivative method"):
        d.velocity(x, dt, method="magic")


def test_angular_velocity_of_a_constant_spin():
    dt = 1 / 60
    t = np.arange(40) * dt
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    q = rot.from_axis_angle(axis, 1.5 * t)
    np.testing.assert_allclose(d.angular_velocity(q, dt), np.broadcast_to(1.5 * axis, (40, 3)), atol=2e-3)
    np.testing.assert_allclose(d.angular_velocity(q, dt, frame="body"), np.broadcast_to(1.5 * axis, (40, 3)),
                               atol=2e-3)


@pytest.mark.parametrize("method", ["finite_difference", "smoothed"])
@pytest.mark.parametrize("n", [5, 12, 49, 50, 301])
def test_cached_operator_is_pysindys_derivative(method, n):
    """The sparse operator read off pysindy with probe columns gives what a direct pysindy call gives, for every
    order, at the lengths around the probe width (49) and on short clips."""
    import pysindy as ps

    x = np.random.default_rng(n).standard_normal((n, 4, 3))
    dt = 1 / 30
    t = np.arange(n) * dt
    for order in (1, 2):
        assert d._operator(method, order, n, dt) is not None
        direct = (ps.FiniteDifference(order=2, d=order) if method == "finite_difference" else
                  d._differentiator(method, order, n))._differentiate(x.reshape(n, -1), t).reshape(x.shape)
        np.testing.assert_allclose(d.derivative(x, dt, order, method), direct, rtol=1e-10, atol=1e-9)
    # the operator only reaches a few samples: an impulse's derivative is zero far from it
    impulse = np.zeros(n)
    impulse[n // 2] = 1.0
    far = np.abs(np.arange(n) - n // 2) > 16
    assert np.all(d.derivative(impulse, dt, 2, method)[far] == 0.0)
    # the public operator is the one derivative() applies, as a copy the caller may change
    op = d.operator(n, dt, 2, method)
    np.testing.assert_array_equal(op @ x.reshape(n, -1), d.derivative(x, dt, 2, method).reshape(n, -1))
    op.data[:] = 0.0
    assert np.abs(d.derivative(x, dt, 2, method)).max() > 0


def test_public_operator_is_none_where_derivative_applies_none():
    assert d.operator(300, 1 / 30, 1, "spectral") is None
    assert d.operator(300, 1 / 30, 3, "finite_difference") is None  # composed of two operators in derivative()
    assert d.operator(3, 1 / 30, 2, "finite_difference") is None and d.operator(4, 1 / 30, 1, "smoothed") is None
    with pytest.raises(ValueError, match="dt"):
        d.operator(10, 0.0)
    with pytest.raises(ValueError, match="order"):
        d.operator(10, 0.1, 4)
    # the smoothed jerk is one banded operator, and derivative() applies it
    x = np.random.default_rng(3).standard_normal((300, 2))
    np.testing.assert_array_equal(d.operator(300, 1 / 30, 3, "smoothed") @ x, d.jerk(x, 1 / 30, "smoothed"))
