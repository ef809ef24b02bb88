"""trajopt.dynamics: the physically consistent stage (centroidal QP, contact forces, ballistic flight, pose re-fit).

Oracles: motionfix.derivatives (stencil matrix), motionfix.centroidal (residual metric, friction pyramids), SciPy's
bounded least squares (the interior-point QP), free-fit parabolas (flight must fall with g), and analytic cases.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

import motionfix as mf
from motionfix import derivatives
from motionfix.centroidal import dynamics_residual, friction_pyramid
from motionfix.contacts import ContactSchedule, detect_contacts
from motionfix.conventions import G
from motionfix.ground import PlaneGround
from trajopt import dynamics as dyn
from trajopt import pipeline
from trajopt.dynamics import (CLEAN_MAX_ACCEL_CHANGE, CLEAN_MAX_POSE_CHANGE, DynamicsConfig, box_qp,
                              difference_operator, pose_change, refit_com, solve_dynamics)


@pytest.fixture(scope="module")
def jump():
    return mf.load("example:jump")


@pytest.fixture(scope="module")
def jump_result(jump):
    return solve_dynamics(jump)


# ---- building blocks -----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [5, 20, 33, 34, 120])
@pytest.mark.parametrize("order", [1, 2])
def test_difference_operator_is_the_derivative_module(n, order):
    x = np.random.default_rng(n).normal(size=(n, 3))
    d = difference_operator(n, 0.02, order)
    np.testing.assert_allclose(d @ x, derivatives.derivative(x, 0.02, order), atol=1e-9, rtol=1e-12)


def test_difference_operator_rejects_nonlocal_method():
    with pytest.raises(ValueError, match="finite_difference"):
        difference_operator(10, 0.1, 2, method="spectral")


def test_pyramid_edges_lie_on_the_friction_cone():
    from motionfix.centroidal import friction_pyramids

    rng = np.random.default_rng(1)
    normals = rng.normal(size=(20, 3))
    normals[:, 1] = np.abs(normals[:, 1]) + 0.2
    normals[0] = [0.95, 0.3, 0.0]  # the helper-axis switch
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    edges = friction_pyramids(normals, 0.7)  # (20, 4, 3)
    for n, e in zip(normals, edges):
        np.testing.assert_allclose(e, friction_pyramid(n, 0.7), atol=1e-12)
        # each edge: unit normal part, tangential part of length mu; opposite edges cancel tangentially
        np.testing.assert_allclose(e @ n, 1.0, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(e - n[None], axis=1), 0.7, atol=1e-12)
        np.testing.assert_allclose(e[0] + e[1], 2 * n, atol=1e-12)
        np.testing.assert_allclose(e[2] + e[3], 2 * n, atol=1e-12)
        assert abs((e[0] - n) @ (e[2] - n)) < 1e-12  # the two tangents are orthogonal


def _loop_residual(motion, foot_mask, body_mask, ground, mu):
    """A plain oracle of the residual metric: every frame, every point in contact (a foot point at the two corners of
    the sole beside it), one NNLS over its pyramid edges."""
    from scipy.optimize import nnls

    from motionfix.centroidal import centroidal, required_wrench

    sk = motion.skeleton
    state = centroidal(motion)
    req = required_wrench(motion, state=state)
    fk = motion.kinematics
    corners = [[fk.positions[:, sk.index(fp.joint)]
                + fk.rotations[:, sk.index(fp.joint)] @ (fp.offset + side * fp.half_width) for side in (-1.0, 1.0)]
               for fp in sk.foot_points]
    low = np.asarray(motion.kinematics.lowest_point_positions)[:, [sk.index(n) for n in sk.body_contact_links]]
    out = np.zeros_like(req)
    for t in range(motion.n_frames):
        cols = []
        for p, on in [(c[t], foot_mask[t, k]) for k, pair in enumerate(corners) for c in pair] + \
                     [(low[t, k], body_mask[t, k]) for k in range(low.shape[1])]:
            if on:
                n = ground.normal(p[[0, 2]][None])[0]
                cols += [np.concatenate([e, np.cross(p - state.com[t], e)]) for e in friction_pyramid(n, mu)]
        if cols:
            a = np.stack(cols, axis=1)
            lam, _ = nnls(a, req[t])
            out[t] = req[t] - a @ lam
        else:
            out[t] = req[t]
    return out


def test_residual_metric_equals_a_plain_loop_with_body_contacts():
    from motionfix.contacts import detect_body_contacts

    crawl = mf.load("example:crawl").slice(0, 40)
    ground = PlaneGround((0.0, 0.01, 0.0), (0.05, 1.0, -0.03))
    contacts = detect_contacts(crawl, ground)
    body = detect_body_contacts(crawl, ground)
    assert body.mask.any() and body.points == crawl.skeleton.body_contact_links  # hands and knees do touch
    res = dynamics_residual(crawl, contacts, ground, body_contacts=body, mu=0.6)
    np.testing.assert_allclose(res.residual, _loop_residual(crawl, contacts.mask, body.mask, ground, 0.6), atol=1e-7)
    assert np.array_equal(res.body_mask, body.mask) and np.array_equal(res.contact_mask, contacts.mask)
    # the forces found add up to the supplied force, and each pushes into the ground
    f = np.concatenate([res.contact_forces, res.body_forces], axis=1)
    np.testing.assert_allclose(f.sum(axis=1), res.supplied[:, :3], atol=1e-7)
    assert np.all(np.einsum("tpi,i->tp", f, ground.normal(np.zeros((1, 2)))[0]) >= -1e-9)
    # the stage's entry point is the metric
    ours = dyn.residual(crawl, contacts, ground, mu=0.6, body_contacts=body)
    np.testing.assert_allclose(ours.residual, res.residual, atol=1e-12)
    # with the hands and knees pushing, a crawl needs far less help than with the feet alone
    feet_only = dynamics_residual(crawl, contacts, ground, mu=0.6)
    assert res.mean_force_share < 0.5 * feet_only.mean_force_share


def test_box_qp_matches_scipy_bounded_least_squares():
    import scipy.sparse as sp
    from scipy.optimize import lsq_linear

    rng = np.random.default_rng(3)
    a = rng.normal(size=(60, 25))
    b = rng.normal(size=60) * 3
    lb = np.where(rng.random(25) < 0.5, 0.0, -np.inf)
    ub = np.where(rng.random(25) < 0.3, 0.2, np.inf)
    x, status, iters = box_qp(sp.csc_matrix(a.T @ a), -(a.T @ b), lb, ub)
    ref = lsq_linear(a, b, bounds=(lb, ub), tol=1e-12, lsmr_tol="auto", method="bvls")
    assert status == "solved" and 0 < iters < 60
    np.testing.assert_allclose(x, ref.x, atol=1e-6)
    assert np.sum(ref.x <= lb + 1e-9) > 0 and np.sum(ref.x >= ub - 1e-9) > 0  # bounds active on both sides


def test_frame_wise_elimination_solves_the_centroidal_normal_equations(jump):
    """The QP's linear algebra (each frame's force block of the sole corners eliminated, then a banded Cholesky in
    the CoM) solves (H + diag(d)) x = r as SciPy's sparse LU does, for barrier diagonals of 1 to 1000."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    from motionfix.centroidal import centroidal, sole_corners

    clip = jump.slice(0, 40)
    points = sole_corners(clip)
    allowed = np.repeat(detect_contacts(clip, PlaneGround.flat(0.0)).mask, 2, axis=1)
    allowed[5:9] = True  # double support, all corners
    com = np.asarray(clip.kinematics.com)
    weight = clip.skeleton.total_mass * G
    problem = dyn.CentroidalProblem(clip.skeleton.total_mass, clip.dt, com, centroidal(clip).angular_momentum_rate,
                                    points, np.tile([0.0, 1.0, 0.0], points.shape[:2] + (1,)), allowed,
                                    np.zeros(allowed.shape, bool), com, np.tile([0.0, weight, 0.0], (40, 1)), 0.8)
    qp = dyn.transcribe(problem, DynamicsConfig())
    rng = np.random.default_rng(1)
    n = qp.h.shape[0]
    for d in (10.0 ** rng.uniform(0, 3, n), np.full(n, 1.0)):
        r = rng.normal(size=n)
        ref = spsolve((qp.h + sp.diags(d)).tocsc(), r)
        x = dyn._FrameSchur(qp, 40, points.shape[1]).factor(d)(r)
        assert np.linalg.norm(x - ref) <= 1e-6 * np.linalg.norm(ref)


def test_box_qp_respects_deadline():
    import scipy.sparse as sp

    x, status, _ = box_qp(sp.eye(3, format="csc"), np.ones(3), np.zeros(3), np.full(3, np.inf),
                          deadline=time.perf_counter() - 1.0)
    assert status == "time_limit" and np.all(np.isfinite(x))


def test_refit_reaches_com_target_and_keeps_feet(walk):
    t = walk.times
    com = np.asarray(walk.kinematics.com)
    target = com + np.stack([0.02 * np.sin(2 * np.pi * t), -0.01 * np.ones_like(t), 0.01 * np.cos(3 * t)], axis=1)
    out, info = refit_com(walk, target)
    assert info.com_error < 1e-6 and info.point_error < 1e-5
    np.testing.assert_allclose(out.kinematics.com, target, atol=1e-6)
    np.testing.assert_allclose(out.kinematics.foot_points, walk.kinematics.foot_points, atol=1e-5)
    # a smooth change: joint angles move by a few degrees at most, and frame-to-frame changes stay small
    change = out.to_array() - walk.to_array()
    assert 0 < np.abs(change).max() < 0.2
    # a looser tolerance stops as soon as it is met, with fewer steps
    loose, info_loose = refit_com(walk, target, tolerance=1e-5)
    assert info_loose.iterations < info.iterations
    assert info_loose.com_error < 1e-5 and info_loose.point_error < 1e-4
    with pytest.raises(ValueError, match="com_target"):
        refit_com(walk, target[:-1])


def test_refit_from_a_scaled_change_reaches_the_scaled_target_in_fewer_steps(walk):
    """The quality gate re-fits to a scaled CoM correction starting from the scaled change of the full re-fit: the
    same targets are met (within the tolerance) with fewer steps than from the input, and a start of the wrong
    shape is refused."""
    t = walk.times
    com = np.asarray(walk.kinematics.com)
    wiggle = np.stack([0.03 * np.sin(2 * np.pi * t), -0.015 * np.ones_like(t), 0.01 * np.cos(3 * t)], axis=1)
    full, info = refit_com(walk, com + wiggle, tolerance=1e-6)
    assert info.change.shape == (walk.n_frames, info.change.shape[1]) and not info.change.flags.writeable
    cold, info_cold = refit_com(walk, com + 0.7 * wiggle, tolerance=1e-6)
    warm, info_warm = refit_com(walk, com + 0.7 * wiggle, tolerance=1e-6, start=0.7 * info.change)
    assert info_warm.com_error < 1e-6 and info_warm.point_error < 1e-5
    assert info_warm.iterations < info_cold.iterations
    np.testing.assert_allclose(warm.kinematics.com, com + 0.7 * wiggle, atol=1e-6)
    np.testing.assert_allclose(warm.kinematics.foot_points, walk.kinematics.foot_points, atol=1e-5)
    # the re-fit's answer depends a little on its path (the regularisation prices the summed steps): the two poses
    # agree to a few millimetres where the targets moved the body by centimetres
    gap = np.linalg.norm(warm.kinematics.positions - cold.kinematics.positions, axis=-1)
    assert gap.max() < 6e-3 and gap.mean() < 1e-3, (gap.max(), gap.mean())
    with pytest.raises(ValueError, match="start must have shape"):
        refit_com(walk, com, start=info.change[:-1])


def test_coupled_refit_step_solves_the_dense_normal_equations():
    """The banded solve of the frame-coupled Gauss-Newton step equals the dense solve of the same system: the
    frames' own blocks plus ``k D2^T D2 (x) diag(reg)``, with the price's pull on the change so far."""
    from trajopt.dynamics.refit import _coupled_step

    rng = np.random.default_rng(3)
    t_n, n = 9, 5
    m = rng.normal(size=(t_n, n, n))
    lhs = m @ np.swapaxes(m, 1, 2) + np.eye(n)
    rhs, total = rng.normal(size=(t_n, n)), rng.normal(size=(t_n, n))
    reg, k = rng.uniform(1.0, 3.0, n), 2.5
    d2 = np.zeros((t_n - 2, t_n))
    for r in range(t_n - 2):
        d2[r, r:r + 3] = (1.0, -2.0, 1.0)
    price = k * np.kron(d2.T @ d2, np.diag(reg))
    dense = np.zeros((t_n * n, t_n * n))
    for t in range(t_n):
        dense[t * n:(t + 1) * n, t * n:(t + 1) * n] = lhs[t]
    want = np.linalg.solve(dense + price, rhs.reshape(-1) - price @ total.reshape(-1))
    np.testing.assert_allclose(_coupled_step(lhs, rhs, reg, k, total).reshape(-1), want, atol=1e-12)


def test_smoothed_refit_meets_the_same_targets_with_a_smoother_change(walk):
    """``smooth_hz`` prices the change's second difference where the CoM and the feet leave it free: the targets are
    met within the stage's tolerance (the price pulls a little: a few micrometres of CoM), and the change's
    (regularisation-weighted) second difference is smaller; a bad cut-off is refused."""
    t = walk.times
    com = np.asarray(walk.kinematics.com)
    fast = 0.01 * np.tanh((t - t.mean()) / 0.03)  # a 2 cm sway within a tenth of a second
    target = com + np.stack([0.02 * np.sin(2 * np.pi * t) + fast, -0.01 * np.ones_like(t), 0.01 * np.cos(3 * t)],
                            axis=1)
    free, info_free = refit_com(walk, target, tolerance=1e-6)
    smooth, info = refit_com(walk, target, tolerance=1e-6, smooth_hz=2.0)
    assert info_free.com_error < 1e-6 and info.com_error < 5e-6 and info.point_error < 1e-5
    np.testing.assert_allclose(smooth.kinematics.com, target, atol=1e-5)
    np.testing.assert_allclose(smooth.kinematics.foot_points, walk.kinematics.foot_points, atol=1e-5)
    scale = np.full(info.change.shape[1], 0.3)
    scale[:3] = 0.1  # refit_com's translation_sigma and rotation_sigma

    def roughness(change):
        return float(np.sum((np.diff(change / scale, 2, axis=0)) ** 2))

    assert roughness(info.change) < 0.2 * roughness(info_free.change), (roughness(info.change),
                                                                          roughness(info_free.change))
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="smooth_hz"):
            refit_com(walk, target, smooth_hz=bad)


def test_refit_holds_a_weighted_body_point_and_frees_an_unweighted_one(walk):
    """A hand's lowest point (a per-frame offset, as the stage pins touching body links) is held where its weight is
    1 and left free where it is 0, while the CoM moves and the feet stay."""
    walk = walk.slice(0, 12)
    feet = tuple((fp.joint, np.asarray(fp.offset)) for fp in walk.skeleton.foot_points)
    points = feet + dyn._body_points(walk, ["right_wrist"])
    hand0 = dyn._points_world(walk, points)[:, -1]
    np.testing.assert_allclose(hand0, walk.kinematics.lowest_point_positions[:, walk.skeleton.index("right_wrist")],
                               atol=1e-12)
    target = np.asarray(walk.kinematics.com) + [0.015, -0.01, 0.0]
    weights = np.ones((walk.n_frames, len(points)))
    held, info = refit_com(walk, target, points=points, point_weights=weights)
    assert info.com_error < 1e-5 and info.point_error < 1e-4
    np.testing.assert_allclose(dyn._points_world(held, points)[:, -1], hand0, atol=1e-4)
    weights[:, -1] = 0.0
    free, info = refit_com(walk, target, points=points, point_weights=weights)
    assert info.com_error < 1e-5 and info.point_error < 1e-4  # the free hand's error is not counted
    assert np.abs(dyn._points_world(free, points)[:, -1] - hand0).max() > 2e-3
    np.testing.assert_allclose(free.kinematics.foot_points, walk.kinematics.foot_points, atol=1e-4)
    with pytest.raises(ValueError, match="point_weights"):
        refit_com(walk, target, points=points, point_weights=weights[:, :-1])


def test_refit_jacobian_matches_finite_differences_of_the_pose_step(walk):
    """The re-fit's analytic Jacobian (CoM, then every pinned point: sole points and a hand's lowest point) equals
    central differences of :func:`trajopt.dynamics._apply_step` along every DoF, root translation and rotation,
    ball joints and hinges alike."""
    walk = walk.slice(0, 6)
    sk = walk.skeleton
    points = dyn.sole_points(sk) + dyn._body_points(walk, ["right_wrist"])
    layout = dyn._dof_layout(sk)
    n_dof = layout[-1].columns.stop
    assert {d.kind for d in layout} == {"translation", "rotation", "angle"}
    foot_link = sk.indices([j for j, _ in points])
    jac = dyn._refit_jacobian(walk, layout, sk.subtree, foot_link, dyn._points_world(walk, points))
    assert jac.shape == (walk.n_frames, 3 + 3 * len(points), n_dof)

    def rows(m):  # (T, 3 + 3 P): the CoM, then the points
        return np.concatenate([np.asarray(m.kinematics.com), dyn._points_world(m, points).reshape(m.n_frames, -1)],
                              axis=1)

    eps = 1e-6
    for c in range(n_dof):
        step = np.zeros((walk.n_frames, n_dof))
        step[:, c] = eps
        numeric = (rows(dyn._apply_step(walk, layout, step)) - rows(dyn._apply_step(walk, layout, -step))) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, c], numeric, atol=1e-6, err_msg=f"DoF column {c}")


def test_refit_toward_an_unreachable_com_stays_bounded(walk):
    """A CoM target a metre off: the feet cannot let it get there; each Gauss-Newton step is capped, so the pose moves
    at most iterations x max_step per degree of freedom and stays finite."""
    walk = walk.slice(0, 6)
    target = np.asarray(walk.kinematics.com) + [1.0, 0.5, 0.0]
    out, info = refit_com(walk, target, iterations=4, max_step=0.1)
    assert np.all(np.isfinite(out.to_array())) and info.com_error > 0.1
    assert np.abs(out.root_position - walk.root_position).max() <= 4 * 0.1 + 1e-9


def test_refit_analytic_root_translation(skeleton):
    # feet moved with the CoM and root translation (nearly) free: the cheapest exact answer is a pure translation
    walk = mf.load("example:walk").slice(0, 8)
    shift = np.array([0.03, -0.02, 0.01])
    target = np.asarray(walk.kinematics.com) + shift
    feet = np.asarray(walk.kinematics.foot_points) + shift
    out, info = refit_com(walk, target, feet, translation_sigma=1e3)
    np.testing.assert_allclose(out.root_position, walk.root_position + shift, atol=1e-6)
    for k, v in walk.joint_rotations.items():
        np.testing.assert_allclose(np.abs(np.sum(out.joint_rotations[k] * v, axis=-1)) if v.ndim == 2
                                   else out.joint_rotations[k] - v + 1, 1.0, atol=1e-6)


def test_flight_phase_fit_is_exact_for_a_parabola():
    dt = 1 / 60
    t = np.arange(40) * dt
    com = np.stack([0.5 + 1.2 * t, 1.0 + 2.0 * t - 0.5 * G * t ** 2, -0.3 * t], axis=1)
    flight = np.zeros(40, bool)
    flight[10:30] = True
    (phase,) = dyn.flight_phases(com, flight, dt)
    assert (phase.start, phase.stop) == (10, 30) and phase.error < 1e-12
    com[20, 1] += 0.02
    assert dyn.flight_phases(com, flight, dt)[0].error > 0.015


def _airborne(motion, ground, clearance=0.03):
    """(T,) frames where every link is higher than ``clearance`` above ``ground`` (a plane)."""
    low = np.asarray(motion.kinematics.lowest_points).min(axis=1)
    return low > ground.level_height + clearance


def test_ballistic_flight_moves_only_the_root_and_falls_with_gravity(jump):
    from motionfix.contacts import estimate_ground, true_runs
    from motionfix.conventions import GRAVITY

    ground, _ = estimate_ground(jump)
    flight = _airborne(jump, ground)
    (a, b), = [r for r in true_runs(flight) if r[1] - r[0] > 5]
    com0 = np.asarray(jump.kinematics.com)
    acc0 = derivatives.acceleration(com0, jump.dt)
    assert np.abs(acc0[a:b] - GRAVITY).max() > 0.5  # the mocap flight is not exactly ballistic
    moved, notes = dyn.ballistic_flight(jump, flight, ground)
    assert notes == ()
    # only the root translation changes, and only in flight frames
    assert moved.joint_rotations.keys() == jump.joint_rotations.keys()
    for k, v in jump.joint_rotations.items():
        np.testing.assert_array_equal(moved.joint_rotations[k], v)
    np.testing.assert_array_equal(moved.root_rotation, jump.root_rotation)
    diff = np.abs(np.asarray(moved.root_position) - np.asarray(jump.root_position)).max(axis=1)
    assert np.all(diff[~flight] == 0) and diff[a:b].max() > 1e-3
    # so the root-aligned metrics (the quality gate's measures) do not move at all
    assert pose_change(moved, jump) == pytest.approx((0.0, 0.0), abs=1e-9)
    # every flight frame now accelerates with exactly g, so it needs no force: zero residual without contacts there
    com = np.asarray(moved.kinematics.com)
    falling = np.broadcast_to(GRAVITY, (int(flight.sum()), 3))
    np.testing.assert_allclose(derivatives.acceleration(com, jump.dt)[flight], falling, atol=1e-6)
    np.testing.assert_allclose(com[[a - 1, b]], com0[[a - 1, b]], atol=1e-12)  # take-off and landing stay
    res = dynamics_residual(moved, np.repeat(~flight[:, None], 4, axis=1), ground)
    assert res.force_share[flight].max() < 1e-6
    assert dyn.flight_phases(com, flight, jump.dt)[0].error < 1e-9


def test_ballistic_flight_at_a_clip_end_fits_the_velocity_from_its_one_anchor(jump):
    from motionfix.contacts import estimate_ground, true_runs
    from motionfix.conventions import GRAVITY

    ground, _ = estimate_ground(jump)
    (a, b), = [r for r in true_runs(_airborne(jump, ground)) if r[1] - r[0] > 5]
    cut = jump.slice(0, (a + b) // 2)  # the clip ends in mid-air
    flight = np.zeros(cut.n_frames, bool)
    flight[a:] = True
    moved, notes = dyn.ballistic_flight(cut, flight, ground)
    assert notes == ()
    com = np.asarray(moved.kinematics.com)
    assert np.abs(derivatives.acceleration(com, cut.dt)[a:-1] - GRAVITY).max() < 1e-6
    # the free velocity is the least-squares one: the CoM stays close to the mocap's (which is nearly ballistic)
    assert np.abs(com - np.asarray(cut.kinematics.com)).max() < 0.01
    np.testing.assert_allclose(com[a - 1], np.asarray(cut.kinematics.com)[a - 1], atol=1e-12)


def test_a_flight_that_falls_freely_may_move_farther_onto_its_parabola(jump):
    """A real jump whose estimated apex is too low (flight vertical excursion scaled by 0.6: its CoM still falls with
    0.6 g) is farther from its parabola than ``max_shift``; with ``falling_shift`` it is made ballistic, unless
    ``min_fall`` asks for more than its 0.6 g. A float that does not fall gets the plain limit all the same."""
    from motionfix.contacts import com_fall, estimate_ground, true_runs
    from motionfix.conventions import G, GRAVITY, UP_AXIS

    ground, _ = estimate_ground(jump)
    flight = _airborne(jump, ground)
    (a, b), = [r for r in true_runs(flight) if r[1] - r[0] > 5]
    com = np.asarray(jump.kinematics.com)
    chord = com[a - 1, UP_AXIS] + (com[b, UP_AXIS] - com[a - 1, UP_AXIS]) * (np.arange(a, b) - (a - 1)) / (b - a + 1)
    lower = np.zeros((jump.n_frames, 3))
    lower[a:b, UP_AXIS] = -0.4 * (com[a:b, UP_AXIS] - chord)
    low = jump.replace(root_position=np.asarray(jump.root_position) + lower)
    fall = com_fall(np.asarray(low.kinematics.com)[a:b, UP_AXIS], jump.dt) / G
    assert 0.5 < fall < 0.7
    refused, notes = dyn.ballistic_flight(low, flight, ground, max_shift=0.10)
    assert refused is low and "limit 10.0 cm" in notes[0]
    moved, notes = dyn.ballistic_flight(low, flight, ground, max_shift=0.10, falling_shift=0.25, min_fall=0.5)
    assert notes == ()
    acc = derivatives.acceleration(np.asarray(moved.kinematics.com), jump.dt)
    np.testing.assert_allclose(acc[flight], np.broadcast_to(GRAVITY, (int(flight.sum()), 3)), atol=1e-6)
    assert dyn.ballistic_flight(low, flight, ground, max_shift=0.10, falling_shift=0.25, min_fall=0.7)[0] is low


def test_com_fall_of_a_parabola_is_its_gravity():
    from motionfix.contacts import com_fall

    t = np.arange(12) / 30.0
    assert com_fall(1.0 + 2.0 * t - 0.5 * 9.81 * t ** 2, 1 / 30.0) == pytest.approx(9.81)
    assert com_fall(np.full(12, 0.9), 1 / 30.0) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="n >= 3"):
        com_fall(np.ones(2), 1 / 30.0)


def test_ballistic_flight_never_pushes_the_body_into_the_ground(walk):
    ground = PlaneGround.flat(0.0)
    flight = np.zeros(walk.n_frames, bool)
    flight[:12] = True  # a "flight" of 0.4 s while the feet are on the floor: the parabola drops 0.8 m
    moved, notes = dyn.ballistic_flight(walk, flight, ground)
    assert moved is walk
    assert len(notes) == 1 and "frames 0-11" in notes[0] and "into the ground" in notes[0]
    # a flight of 0.4 s in the air needs a 20 cm rise over the chord: beyond max_shift it is not a flight to trust
    lifted = walk.translated([0.0, 0.5, 0.0])
    moved, notes = dyn.ballistic_flight(lifted, flight, ground, max_shift=0.10)
    assert moved is lifted and len(notes) == 1 and "limit 10.0 cm" in notes[0]
    # its CoM does not fall (a float, not a jump): a larger limit for falling flights does not apply
    assert dyn.ballistic_flight(lifted, flight, ground, max_shift=0.10, falling_shift=1.0)[0] is lifted
    assert dyn.ballistic_flight(lifted, flight, ground)[0] is not lifted
    # no contact anywhere: nothing to anchor to, nothing moves; a mask of the wrong length is refused
    assert dyn.ballistic_flight(walk, np.ones(walk.n_frames, bool), ground) == (walk, ())
    with pytest.raises(ValueError, match="flight mask must have shape"):
        dyn.ballistic_flight(walk, flight[:-1], ground)


# ---- the stage on real clips --------------------------------------------------------------------------------------

def test_jump_becomes_consistent_and_ballistic(jump, jump_result):
    r = jump_result
    assert r.status == "converged", r.warnings
    assert r.mean_input_residual_share > 0.05  # the mocap clip itself is not consistent
    assert r.mean_residual_share < 0.02
    # the metric agrees, on the motion the stage returned (its schedule's and the supporting foot points)
    metric = dynamics_residual(r.motion, r.pushing, mu=0.8, body_contacts=r.body_contacts)
    assert metric.mean_force_share == pytest.approx(r.mean_residual_share, abs=1e-9)
    # flight: a free quadratic fit to the CoM height falls with gravity, and the ballistic fit is within 1 cm
    assert len(r.flight) == 1 and r.flight_error < 0.01
    f = r.flight[0]
    t = np.arange(f.stop - f.start) * jump.dt
    curvature = np.polyfit(t, r.com[f.start:f.stop, 1], 2)[0]
    assert curvature == pytest.approx(-G / 2, rel=0.01)
    # no force in flight, unilateral forces in stance, the motion stays close (CoM within the configured bound)
    assert np.all(r.contact_forces[r.flight_mask] == 0)
    assert np.all(r.contact_forces[..., 1] >= -1e-9)
    assert np.abs(r.com - r.com_input).max() <= DynamicsConfig().max_com_shift + 1e-6
    assert r.motion.n_frames == jump.n_frames and r.motion.fps == jump.fps
    # body weight is carried on average: total vertical force ~ m g over the clip (momentum is roughly periodic)
    assert r.body_weight == pytest.approx(jump.skeleton.total_mass * G)


def test_jump_feet_stay_where_they_stood(jump, jump_result):
    # stance points keep their place, except that points inside the ground are lifted onto it
    from motionfix.contacts import estimate_ground

    r = jump_result
    ground, _ = estimate_ground(jump)
    stance = r.contacts.mask & np.asarray(detect_contacts(jump).mask)
    before = np.asarray(jump.kinematics.foot_points)
    after = np.asarray(r.motion.kinematics.foot_points)
    expected = before.copy()
    expected[..., 1] = np.maximum(before[..., 1], ground.level_height)
    err = np.linalg.norm(after - expected, axis=-1)[stance]
    # (exact where the CoM target is within the legs' reach; at full extension the feet give way by a millimetre)
    assert np.median(err) < 1e-4 and err.max() < 2e-3
    assert np.any(before[stance][:, 1] < ground.level_height - 1e-3)  # the lift was exercised


def test_outer_iterations_stop_once_the_residual_is_low(jump):
    """``stop_below``: the stage stops after the first QP and re-fit whose motion is within it (the same result as
    one iteration), and runs every iteration with 0."""
    one = solve_dynamics(jump, config=DynamicsConfig(iterations=1, tighten=False))
    early = solve_dynamics(jump, config=DynamicsConfig(iterations=3, stop_below=1.0, tighten=False))
    assert one.iterations == early.iterations == 1
    np.testing.assert_array_equal(early.motion.to_array(), one.motion.to_array())
    full = solve_dynamics(jump, config=DynamicsConfig(iterations=2, stop_below=0.0, tighten=False))
    assert full.iterations == 2
    with pytest.raises(ValueError, match="stop_below"):
        DynamicsConfig(stop_below=-0.1)


def test_a_floating_clip_with_no_contacts_is_infeasible_and_returned_unchanged(walk):
    floating = walk.translated([0.0, 1.0, 0.0])  # a walk a metre above the floor: nothing to push against
    none = ContactSchedule(tuple(p.name for p in walk.skeleton.foot_points), np.zeros((walk.n_frames, 4), bool))
    t0 = time.perf_counter()
    r = solve_dynamics(floating, none, PlaneGround.flat(0.0))
    assert time.perf_counter() - t0 < 10
    assert r.status == "infeasible" and r.motion is floating
    assert "no contact" in " ".join(r.warnings)
    # everything is residual: the body weight, on average, is unsupported
    assert r.mean_residual_share == pytest.approx(r.mean_input_residual_share)
    assert 0.8 < r.mean_residual_share < 1.3


def test_time_limit_is_honoured(jump):
    t0 = time.perf_counter()
    r = solve_dynamics(jump, config=DynamicsConfig(time_limit=1e-3))
    assert time.perf_counter() - t0 < 5
    assert r.status in ("time_limit", "failed")
    assert r.motion.n_frames == jump.n_frames


def test_contact_timing_shifts_when_landing_is_labelled_late(jump):
    ground = PlaneGround.flat(0.0107)
    contacts = detect_contacts(jump, ground)
    mask = np.array(contacts.mask)
    landing = np.flatnonzero(~mask.any(axis=1)).max() + 1
    mask[landing:landing + 2] = False  # the landing labelled two frames late
    late = ContactSchedule(contacts.points, mask)
    # (the timing shift alone: the ballistic flight pass would carry the body through the two frames either way)
    only = dict(relabel_height=0.0, support=False, ballistic=False)
    fixed = solve_dynamics(jump, late, ground, DynamicsConfig(timing_shift=0.0, **only))
    shifted = solve_dynamics(jump, late, ground, DynamicsConfig(**only))
    assert shifted.contacts.mask.sum() > late.mask.sum()
    assert "timing" in shifted.contacts.source
    assert shifted.mean_residual_share < fixed.mean_residual_share


def test_bad_configs_and_schedules(walk):
    for bad in (dict(mu=-0.1), dict(com_sigma=0.0), dict(iterations=0), dict(solver="cplex"),
                dict(timing_shift=-1.0), dict(max_flight_share=0.0), dict(time_limit=float("nan")),
                dict(flight_shift=-0.1), dict(flight_shift=float("inf")), dict(flight_fall=1.5),
                dict(refit_root_sigma=0.0), dict(refit_hanging_sigma=float("nan")), dict(refit_smooth_hz=0.0),
                dict(refit_smooth_hz=-2.0)):
        with pytest.raises(ValueError):
            DynamicsConfig(**bad)
    short = ContactSchedule(tuple(p.name for p in walk.skeleton.foot_points), np.zeros((3, 4), bool))
    with pytest.raises(ValueError, match="frames"):
        solve_dynamics(walk, short, PlaneGround.flat(0.0))


def test_terrain_without_faces_under_the_feet_is_reported(walk):
    from trajopt.terrain import MeshGround, slope

    far = MeshGround(slope(0.0, size=1.0).apply_translation([50.0, 0.0, 0.0]))
    none = ContactSchedule(tuple(p.name for p in walk.skeleton.foot_points), np.zeros((walk.n_frames, 4), bool))
    r = solve_dynamics(walk, none, far)
    assert r.status == "infeasible" and r.motion is walk
    assert "no terrain face" in " ".join(r.warnings)


def test_mesh_slope_gives_the_same_result_as_the_equivalent_plane(walk):
    from motionfix import rotations as rot
    from trajopt.terrain import MeshGround, slope

    angle = np.deg2rad(8.0)
    tilt = rot.from_axis_angle(np.array([0.0, 0.0, 1.0]), angle)  # rises along +x
    motion = walk.slice(0, 24).replace(root_position=rot.rotate(tilt, walk.root_position[:24]),
                                       root_rotation=rot.multiply(tilt, walk.root_rotation[:24]))
    mesh = MeshGround(slope(angle, size=8.0))
    plane = PlaneGround((0.0, 0.0, 0.0), (-np.sin(angle), np.cos(angle), 0.0))
    contacts = detect_contacts(motion, mesh)
    a = solve_dynamics(motion, contacts, mesh)
    b = solve_dynamics(motion, contacts, plane)
    assert a.status == b.status == "converged"
    # (the plane measures heights along its normal, the mesh vertically: the same contacts, nearly the same targets)
    np.testing.assert_allclose(a.com, b.com, atol=1e-5)
    # per-point forces are not unique where several points can push; the wrench they supply is
    # (to 0.5 N of 441 N: the first frame's one-sided stencil amplifies the 1e-5 m CoM difference)
    np.testing.assert_allclose(a.contact_forces.sum(axis=1), b.contact_forces.sum(axis=1), atol=0.5)
    np.testing.assert_allclose(a.residual, b.residual, atol=0.5)
    # the friction cones follow the slope: forces have a tangential component along the incline
    f = a.contact_forces[a.contacts.mask]
    assert np.abs(f[:, 0]).max() > 1.0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["backflip", "cartwheel", "run", "spinkick"])
def test_flight_clips(name):
    motion = mf.load(f"example:{name}")
    r = solve_dynamics(motion)
    assert r.mean_residual_share < r.mean_input_residual_share
    if r.status == "converged":
        assert r.flight_error < 0.01 and r.mean_residual_share <= 0.05
    else:
        assert r.status == "infeasible" and r.warnings


def test_quality_gate_scales_a_correction_that_would_move_the_pose_too_much():
    """On the noisy run the full CoM correction would change the accelerations by more than the gate allows
    (measured 5.5 m/s^2): inside ``trajopt.clean`` it is scaled down to the bounds, and says so."""
    import trajopt
    from motionfix.noise import corrupt
    from motionfix.resample import resample

    noisy = corrupt(resample(mf.load("example:run"), 30.0), seed=0)
    kin = trajopt.clean(noisy, trajopt.CleanConfig(dynamics=False))
    full = trajopt.clean(noisy)
    ungated = solve_dynamics(kin.motion, kin.contacts, kin.ground)
    assert pose_change(ungated.motion, kin.motion)[1] > CLEAN_MAX_ACCEL_CHANGE
    moved, accel = pose_change(full.motion, kin.motion)
    assert 0 < moved <= CLEAN_MAX_POSE_CHANGE and 0 < accel <= CLEAN_MAX_ACCEL_CHANGE
    assert any("scaled to" in w for w in full.dynamics.warnings)
    assert ungated.mean_residual_share < full.dynamics.mean_residual_share


def test_clean_runs_the_stage_by_default_and_keeps_kinematic_guarantees():
    import trajopt
    from motionfix.noise import corrupt
    from motionfix.resample import resample

    gt = resample(mf.load("example:jump"), 30.0)
    noisy = corrupt(gt, seed=0)
    kin = trajopt.clean(noisy, trajopt.CleanConfig(dynamics=False))
    full = trajopt.clean(noisy)
    assert kin.dynamics is None and full.status == kin.status == "converged"
    d = full.dynamics
    assert d is not None and d.motion is full.motion
    assert full.motion.metadata["dynamics"]["status"] == d.status
    assert full.summary()["dynamics"]["residual_bw"] == pytest.approx(d.mean_residual_share)
    # physics: the residual drops (measured by the metric, with the stage's contacts) and flight is ballistic
    before = dynamics_residual(kin.motion, d.pushing, kin.ground, body_contacts=d.body_contacts).mean_force_share
    after = dynamics_residual(full.motion, d.pushing, full.ground, body_contacts=d.body_contacts).mean_force_share
    assert after == pytest.approx(d.mean_residual_share, abs=1e-9)
    assert after < 0.8 * before
    assert d.flight_error < 0.02
    # the detected flight frames were made ballistic (the take-off and landing frames take the velocity change)
    from motionfix.conventions import GRAVITY

    assert d.ballistic is not None and d.ballistic.sum() >= 5
    acc = derivatives.acceleration(np.asarray(full.motion.kinematics.com), full.motion.dt)
    np.testing.assert_allclose(acc[d.ballistic], np.broadcast_to(GRAVITY, (int(d.ballistic.sum()), 3)), atol=1e-6)
    # the pose and its accelerations stay within the quality gate's bounds of the kinematic result (here the full
    # correction fits inside them: measured 6 mm and 1.4 m/s^2)
    moved, accel = pose_change(full.motion, kin.motion)
    assert 0 < moved <= CLEAN_MAX_POSE_CHANGE and 0 < accel <= CLEAN_MAX_ACCEL_CHANGE
    # the kinematic guarantees still hold: nothing below the ground, stance points keep still, knees within limits
    assert np.asarray(full.motion.kinematics.lowest_points).min() > -full.config.inequality_tolerance
    feet = np.asarray(full.motion.kinematics.foot_points)
    for k, name in enumerate(full.contacts.points):
        for a, b in full.contacts.intervals(name):
            assert np.ptp(feet[a:b, k], axis=0).max() < 2e-3
    for name in full.motion.skeleton.revolute:
        lo, hi = full.motion.skeleton.joint(name).limits
        assert full.motion.joint_rotations[name].min() >= lo - 1e-3
        assert full.motion.joint_rotations[name].max() <= hi + 1e-3
    # --no-dynamics / CleanConfig(dynamics=False) is the kinematic result itself
    np.testing.assert_array_equal(kin.motion.to_array(),
                                  trajopt.clean(noisy, trajopt.CleanConfig(dynamics=False)).motion.to_array())


def test_a_refused_ik_refit_keeps_the_kinematic_result_with_its_flight_made_ballistic(monkeypatch):
    import trajopt
    from motionfix.conventions import GRAVITY
    from motionfix.noise import corrupt
    from motionfix.resample import resample

    kin = trajopt.clean(corrupt(resample(mf.load("example:jump"), 30.0), seed=0), trajopt.CleanConfig(dynamics=False))
    real, solve, seen = pipeline.ik_violation, pipeline.solve_dynamics, []

    def solved(*args, **kwargs):  # the stage's own checks (inside its quality gate) are real ones
        out = solve(*args, **kwargs)
        seen.append("solved")
        return out

    def refuse_the_refit(motion, result):  # the stage's final motion is refused; the fallback is checked for real
        if seen and seen[-1] == "solved":
            seen.append(motion)
            return "the IK re-fit (refused by this test)"
        seen.append(motion)
        return real(motion, result)

    monkeypatch.setattr(pipeline, "ik_violation", refuse_the_refit)
    monkeypatch.setattr(pipeline, "solve_dynamics", solved)
    d = pipeline.apply_to_clean(kin).dynamics
    assert len(seen[seen.index("solved"):]) == 3 and "the kinematic result is kept, its flight made ballistic" in \
        d.warnings[-1]
    # the kinematic result, its root moved in the flight frames only
    for k, v in kin.motion.joint_rotations.items():
        np.testing.assert_array_equal(d.motion.joint_rotations[k], v)
    moved = np.abs(np.asarray(d.motion.root_position) - np.asarray(kin.motion.root_position)).max(axis=1)
    assert np.all(moved[~d.ballistic] == 0) and moved.max() > 1e-4
    acc = derivatives.acceleration(np.asarray(d.motion.kinematics.com), kin.motion.dt)
    np.testing.assert_allclose(acc[d.ballistic], np.broadcast_to(GRAVITY, (int(d.ballistic.sum()), 3)), atol=1e-6)
    assert d.mean_residual_share == pytest.approx(
        dynamics_residual(d.motion, d.pushing, kin.ground, body_contacts=d.body_contacts).mean_force_share)


def test_short_clips_are_skipped(walk):
    r = solve_dynamics(walk.slice(0, 5))
    assert r.status == "skipped" and r.motion.n_frames == 5 and "too short" in r.warnings[0]


def test_missed_contacts_in_the_middle_of_a_stance_are_relabelled(walk):
    ground = PlaneGround.flat(0.0084)
    contacts = detect_contacts(walk, ground)
    mask = np.array(contacts.mask)
    mask[10:20] = False  # ten frames of stance missed: without relabelling they are a flight of 0.33 s
    holed = ContactSchedule(contacts.points, mask)
    off = solve_dynamics(walk, holed, ground, DynamicsConfig(relabel_height=0.0, timing_shift=0.0, support=False))
    on = solve_dynamics(walk, holed, ground, DynamicsConfig(support=False))
    assert on.status == "converged" and on.mean_residual_share < 0.02
    assert on.contacts.mask[10:20].any() and not on.contacts.flight[10:20].all()
    # relabelled, the walk goes on within a centimetre of its path; taken for a flight, the body must hop over it
    assert np.abs(on.com - on.com_input).max() < 0.015
    assert np.abs(off.com - off.com_input).max() > 0.05


# ---- keeping the kinematic quality (quality gate, IK re-fit checks) -------------------------------------------------

def test_sole_points_pin_each_foot_with_three_points_on_its_sole(walk):
    sk = walk.skeleton
    pts = dyn.sole_points(sk)
    assert len(pts) == len(sk.foot_points) + len({fp.joint for fp in sk.foot_points})
    world = dyn._points_world(walk, pts)
    np.testing.assert_allclose(world[:, :len(sk.foot_points)], walk.kinematics.foot_points, atol=1e-12)
    low = np.asarray(walk.kinematics.lowest_points)
    for joint in {fp.joint for fp in sk.foot_points}:
        rows = [k for k, (j, _) in enumerate(pts) if j == joint]
        a, b, c = (world[:, k] for k in rows)
        # not collinear (the foot's orientation is fixed), and the corner is on the sole: as low as the foot box
        assert np.linalg.norm(np.cross(b - a, c - a), axis=-1).min() > 1e-4
        corner_offset = pts[rows[-1]][1]
        box = next(s for s in sk.joint(joint).shapes if s.kind == "box")
        assert np.abs(np.abs(corner_offset - box.origin) - 0.5 * np.asarray(box.size)).min() < 1e-9
        assert np.all(c[:, 1] >= low[:, sk.index(joint)] - 1e-9)


def test_refit_with_a_sole_corner_keeps_a_stance_foot_rigid(walk):
    # heel and toe alone leave the foot free to roll about its centre line; the third point removes that freedom
    pts = dyn.sole_points(walk.skeleton)
    com = np.asarray(walk.kinematics.com) + np.array([0.01, -0.01, 0.02])
    out, info = refit_com(walk, com, points=pts)
    free, _ = refit_com(walk, com)
    assert info.point_error < 1e-4 and info.com_error < 1e-4
    for joint in {j for j, _ in pts}:
        i = walk.skeleton.index(joint)
        before = walk.kinematics.rotations[:, i]
        pinned = np.abs(out.kinematics.rotations[:, i] - before).max()
        rolled = np.abs(free.kinematics.rotations[:, i] - before).max()
        assert pinned < 1e-3 < rolled


def test_refit_with_stiff_free_limbs_moves_the_com_with_pelvis_and_legs(walk):
    """The CoM 2 cm lower with the feet pinned: with the root's tilt and the joints that carry no pinned point (arms,
    neck, trunk) held stiff, the CoM still gets there, the free limbs move far less relative to the root and the
    legs take the change."""
    com = np.asarray(walk.kinematics.com) + np.array([0.0, -0.02, 0.0])
    sk = walk.skeleton
    free_limbs = [j.index for j in sk.joints if "wrist" in j.name or "elbow" in j.name or j.name == "neck"]
    legs = [j.index for j in sk.joints if "knee" in j.name or "ankle" in j.name]

    def moved(m, idx):
        rel = lambda x: np.asarray(x.kinematics.positions)[:, idx] - np.asarray(x.kinematics.positions)[:, :1]
        return float(np.linalg.norm(rel(m) - rel(walk), axis=-1).mean())

    loose, info = refit_com(walk, com)
    stiff, info_stiff = refit_com(walk, com, root_rotation_sigma=0.01, hanging_sigma=0.01)
    assert info.com_error < 1e-3 and info_stiff.com_error < 1e-3
    assert info_stiff.point_error < 1e-4
    assert moved(stiff, free_limbs) < 0.3 * moved(loose, free_limbs)
    assert moved(stiff, legs) > moved(loose, legs)


def test_quality_gate_scales_the_correction_into_its_bounds(walk):
    config = DynamicsConfig(max_pose_change=0.004, max_accel_change=10.0)
    wiggle = 0.03 * np.sin(np.linspace(0, 6 * np.pi, walk.n_frames))[:, None] * np.array([1.0, 0.0, 0.0])
    com = np.asarray(walk.kinematics.com)

    def refit(scale):
        return refit_com(walk, com + scale * wiggle)[0]

    full = refit(1.0)
    assert pose_change(full, walk)[0] > config.max_pose_change
    kept, scale, note = dyn.keep_quality(walk, full, refit, config)
    moved = pose_change(kept, walk)[0]
    assert 0 < scale < 1 and 0 < moved <= config.max_pose_change and "scaled to" in note
    # within the bounds the candidate passes as it is; with nothing to scale it is dropped for the reference
    assert dyn.keep_quality(walk, full, refit, DynamicsConfig())[:2] == (full, 1.0)
    dropped, scale, note = dyn.keep_quality(walk, full, None, config)
    assert dropped is walk and scale == 0 and "kinematic result kept" in note
    with pytest.raises(ValueError, match="max_pose_change"):
        DynamicsConfig(max_pose_change=0.0)
    with pytest.raises(ValueError, match="max_accel_change"):
        DynamicsConfig(max_accel_change=float("nan"))


def test_quality_gate_scales_a_correction_its_check_rejects(walk):
    """A check (inside trajopt.clean: the kinematic guarantees) rejects the full correction: the gate halves it until
    the check passes, or keeps the reference and says why."""
    wiggle = 0.03 * np.sin(np.linspace(0, 6 * np.pi, walk.n_frames))[:, None] * np.array([1.0, 0.0, 0.0])
    com = np.asarray(walk.kinematics.com)
    tried = []

    def refit(scale):
        tried.append(scale)
        return refit_com(walk, com + scale * wiggle)[0]

    def com_moved(m):  # a real criterion on the motion: its CoM stays within 12 mm of the reference's
        far = float(np.abs(np.asarray(m.kinematics.com) - com).max())
        return f"the CoM moves {far * 1000:.1f} mm" if far > 0.012 else ""

    full = refit(1.0)
    assert com_moved(full)
    kept, scale, note = dyn.keep_quality(walk, full, refit, DynamicsConfig(), check=com_moved)
    assert tried[1:] == [0.5, 0.25] and scale == 0.25  # 15 mm still fails, 7.5 mm passes
    assert com_moved(kept) == "" and np.abs(np.asarray(kept.kinematics.com) - com).max() > 0.005
    assert "fails a check (the CoM moves" in note and "scaled to 25%" in note
    # a check that nothing passes: the reference, with the last reason
    dropped, scale, note = dyn.keep_quality(walk, full, refit, DynamicsConfig(), check=lambda m: "never")
    assert dropped is walk and scale == 0 and "(the last one: never)" in note and "kinematic result kept" in note
    # without a check, or one that passes, the full correction stays
    assert dyn.keep_quality(walk, full, refit, DynamicsConfig(), check=lambda m: "")[:2] == (full, 1.0)


def test_a_correction_the_gate_shrinks_is_solved_again_priced_higher():
    """With a tight gate the full correction is scaled down; solving again with the correction priced 1/s^2 higher
    and a stiffer re-fit leaves less residual than the shrunk copy (kept, with a note), within the same gate;
    tighten=False does not solve again."""
    import dataclasses

    import trajopt
    from motionfix.noise import corrupt
    from motionfix.resample import resample

    kin = trajopt.clean(corrupt(resample(mf.load("example:kick"), 30.0), seed=0), trajopt.CleanConfig(dynamics=False))
    gated = dataclasses.replace(kin.config.dynamics_options, max_accel_change=1.0)
    plain = dyn.solve_dynamics(kin.motion, kin.contacts, kin.ground, dataclasses.replace(gated, tighten=False))
    assert 0 < plain.correction_scale < 1 and not any("solved again" in w for w in plain.warnings)
    tight = dyn.solve_dynamics(kin.motion, kin.contacts, kin.ground, gated)
    assert "solved again with the correction priced" in tight.warnings[-1] and tight.warnings[-1].endswith(", kept")
    assert tight.mean_residual_share < plain.mean_residual_share < tight.mean_input_residual_share
    moved, accel = pose_change(tight.motion, kin.motion)
    assert moved <= gated.max_pose_change and accel <= gated.max_accel_change
    assert tight.summary()["correction_scale"] == tight.correction_scale


def test_a_second_solve_skipped_for_time_is_reported(monkeypatch):
    """Where the first solve used up the time limit, the tightened second solve is skipped and the result says so
    (the result then depends on the machine's speed); the clock is advanced past the limit right after the first
    solve."""
    import dataclasses
    import types

    import trajopt
    import trajopt.dynamics.stage as stage
    from motionfix.noise import corrupt
    from motionfix.resample import resample

    kin = trajopt.clean(corrupt(resample(mf.load("example:kick"), 30.0), seed=0), trajopt.CleanConfig(dynamics=False))
    gated = dataclasses.replace(kin.config.dynamics_options, max_accel_change=1.0)
    late = [0.0]
    clock = types.SimpleNamespace(perf_counter=lambda: time.perf_counter() + late[0])
    real_once = stage._solve_once

    def once_then_late(*args):
        out = real_once(*args)
        late[0] = 1e6
        return out

    monkeypatch.setattr(stage, "time", clock)
    monkeypatch.setattr(stage, "_solve_once", once_then_late)
    res = dyn.solve_dynamics(kin.motion, kin.contacts, kin.ground, gated)
    assert 0 < res.correction_scale < 1
    assert not any("solved again" in w for w in res.warnings)
    assert res.warnings[-1] == ("the second, tightened solve was skipped: the time limit "
                                f"({gated.time_limit:g} s) was used up")


def test_ik_refit_check_catches_penetration_sliding_and_limits():
    import dataclasses

    import trajopt
    from motionfix.noise import corrupt
    from motionfix.resample import resample

    gt = resample(mf.load("example:walk"), 30.0)
    kin = trajopt.clean(corrupt(gt, seed=0), trajopt.CleanConfig(dynamics=False))
    assert pipeline.ik_violation(kin.motion, kin) == ""
    sunk = kin.motion.replace(root_position=np.asarray(kin.motion.root_position) - np.array([0.0, 0.01, 0.0]))
    assert "into the ground" in pipeline.ik_violation(sunk, kin)
    name = kin.contacts.points[0]
    a, b = kin.contacts.intervals(name)[0]
    drift = np.zeros((kin.motion.n_frames, 3))
    drift[a:b, 0] = np.linspace(0.0, 0.005, b - a)
    slid = kin.motion.replace(root_position=np.asarray(kin.motion.root_position) + drift + [0.0, 0.002, 0.0])
    assert "slide" in pipeline.ik_violation(slid, kin)
    knee = next(j for j in kin.motion.skeleton.revolute if kin.motion.skeleton.joint(j).limits is not None)
    lo, hi = kin.motion.skeleton.joint(knee).limits
    bent = kin.motion.replace(joint_rotations={**kin.motion.joint_rotations,
                                               knee: np.full(kin.motion.n_frames, hi + 0.1)})
    assert "beyond its limits" in pipeline.ik_violation(bent, kin) or "ground" in pipeline.ik_violation(bent, kin)
    # the default stage inside trajopt.clean keeps the kinematic guarantees (or the kinematic result itself)
    full = pipeline.apply_to_clean(dataclasses.replace(kin))
    assert pipeline.ik_violation(full.motion, kin) == ""
    # the kinematic re-solve to the dynamics CoM (refit="kinematic") passes the same gate or keeps the kinematic result
    hooked = pipeline.apply_to_clean(kin, refit="kinematic")
    moved, accel = pose_change(hooked.motion, kin.motion)
    assert moved <= CLEAN_MAX_POSE_CHANGE and accel <= CLEAN_MAX_ACCEL_CHANGE
    assert dyn.penetration(hooked.motion, kin.ground) <= kin.config.inequality_tolerance
    with pytest.raises(ValueError, match="refit"):
        pipeline.apply_to_clean(kin, refit="none")


def test_a_body_lying_still_is_held_up_by_its_body_contacts(skeleton):
    """No foot touches the ground, so with the feet alone the whole weight is residual; the back, arms and legs on the
    floor carry it: converged, no residual, the body forces sum to the weight, nothing is a flight phase."""
    from motionfix import rotations as rot

    n = 20
    joints = {j.name: (rot.identity((n,)) if j.kind == "spherical" else np.zeros(n)) for j in skeleton.movable}
    q = np.tile(rot.from_axis_angle(np.array([1.0, 0, 0]), np.array([np.pi / 2]))[0], (n, 1))
    probe = mf.Motion(skeleton, 30.0, np.zeros((n, 3)), q, joints)
    root = np.zeros((n, 3))
    root[:, 1] = -probe.kinematics.lowest_points[0].min()
    lying = mf.Motion(skeleton, 30.0, root, q, joints)
    flat = PlaneGround.flat(0.0)
    feet = ContactSchedule(tuple(p.name for p in skeleton.foot_points), np.zeros((n, 4), bool))
    r = dyn.solve_dynamics(lying, feet, flat)
    assert r.status == "converged", r.warnings
    assert r.mean_residual_share < 1e-3 and r.mean_input_residual_share < 0.01  # (single-point supports)
    assert r.body_contacts is not None and r.body_contacts.mask.any(axis=1).all()
    np.testing.assert_allclose(np.asarray(r.body_forces)[..., 1].sum(axis=1), r.body_weight, rtol=0.03)
    assert not np.asarray(r.contact_forces).any()  # the feet carry nothing
    assert not r.flight and not r.flight_mask.any()
    off = dyn.solve_dynamics(lying, feet, flat, DynamicsConfig(body_contacts=False))
    assert off.status == "infeasible" and off.motion is lying  # nothing to push with


def test_a_gliding_body_is_carried_by_its_sliding_feet_in_the_stage(skeleton):
    """Standing and gliding at 1 m/s: no foot lock (too fast), but the soles on the floor support it
    (DynamicsResult.support), so the stage converges with no residual, no flight phase and the motion unchanged."""
    from test_metrics import standing

    flat = PlaneGround.flat(0.0)
    glide = standing(skeleton, 20, root_velocity=(1.0 / 30.0, 0.0, 0.0))
    r = dyn.solve_dynamics(glide, detect_contacts(glide, flat), flat)
    assert not r.contacts.mask.any() and r.support.all() and r.pushing.all()
    assert r.status == "converged", r.warnings
    assert r.mean_input_residual_share < 1e-6 and r.mean_residual_share < 1e-6
    assert not r.flight and not r.flight_mask.any()
    np.testing.assert_allclose(np.asarray(r.contact_forces)[..., 1].sum(axis=1), r.body_weight, rtol=1e-3)
    np.testing.assert_allclose(r.com, r.com_input, atol=1e-4)  # (tens of micrometres: the QP's regularisation)
