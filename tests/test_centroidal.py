"""Centroidal momentum and the inverse-dynamics residual against hand-computed cases (issue 4)."""
from __future__ import annotations

import numpy as np
import pytest

import motionfix as mf
from motionfix import centroidal as cd
from motionfix import rotations as rot
from motionfix.conventions import G, GRAVITY
from motionfix.ground import PlaneGround


def pose(skeleton, root_position, root_rotation=None, fps=30.0):
    n = len(root_position)
    joints = {j.name: (np.tile([0, 0, 0, 1.0], (n, 1)) if j.kind == "spherical" else np.zeros(n))
              for j in skeleton.movable}
    rr = np.tile([0, 0, 0, 1.0], (n, 1)) if root_rotation is None else root_rotation
    return mf.Motion(skeleton, fps, root_position, rr, joints)


def standing_height(skeleton):
    probe = pose(skeleton, np.zeros((1, 3)))
    return -float(probe.kinematics.lowest_points.min())


def test_free_fall_has_zero_residual(skeleton):
    n, fps = 30, 30.0
    t = np.arange(n) / fps
    root = np.stack([0.5 * t, 3.0 - 0.5 * G * t ** 2, 0 * t], axis=1)
    res = cd.dynamics_residual(pose(skeleton, root, fps=fps))
    assert res.force_n.max() == pytest.approx(0.0, abs=1e-6)
    assert res.torque_nm.max() == pytest.approx(0.0, abs=1e-6)


def test_hovering_needs_its_weight(skeleton):
    m = pose(skeleton, np.tile([0.0, 2.0, 0.0], (20, 1)))
    res = cd.dynamics_residual(m)
    assert res.body_weight == pytest.approx(skeleton.total_mass * G)
    np.testing.assert_allclose(res.residual[:, :3], np.tile(-skeleton.total_mass * GRAVITY, (20, 1)), atol=1e-9)
    assert res.mean_force_share == pytest.approx(1.0)


def test_vertical_acceleration_in_flight_is_residual(skeleton):
    n, fps, a = 30, 30.0, -4.0  # falling slower than gravity: something holds it
    t = np.arange(n) / fps
    root = np.stack([0 * t, 3.0 + 0.5 * a * t ** 2, 0 * t], axis=1)
    res = cd.dynamics_residual(pose(skeleton, root, fps=fps))
    np.testing.assert_allclose(res.force_n, skeleton.total_mass * (a + G), rtol=1e-9)


def test_standing_still_is_supported_by_the_feet(skeleton):
    h = standing_height(skeleton)
    m = pose(skeleton, np.tile([0.0, h, 0.0], (20, 1)))
    mask = np.ones((20, len(skeleton.foot_points)), bool)
    res = cd.dynamics_residual(m, mask, PlaneGround.flat(0.0))
    com = m.kinematics.com[0]
    feet = m.kinematics.foot_points[0]
    inside = feet[:, 0].min() <= com[0] <= feet[:, 0].max() and feet[:, 2].min() <= com[2] <= feet[:, 2].max()
    assert inside  # the zero pose stands over its feet
    assert res.force_n.max() < 1e-6 * res.body_weight
    assert res.torque_nm.max() < 1e-6
    # the contact forces carry the weight and push only upwards, inside the friction cone
    f = res.contact_forces
    np.testing.assert_allclose(f.sum(axis=1)[:, 1], res.body_weight, rtol=1e-9)
    assert np.all(f[..., 1] >= -1e-9)
    assert np.all(np.linalg.norm(f[..., [0, 2]], axis=-1) <= 0.8 * f[..., 1] * np.sqrt(2) + 1e-9)
    # without the contacts, the same pose needs its whole weight
    assert cd.dynamics_residual(m).mean_force_share == pytest.approx(1.0)


def test_pushing_sideways_beyond_friction_leaves_a_residual(skeleton):
    n, fps = 30, 30.0
    t = np.arange(n) / fps
    h = standing_height(skeleton)
    a = 2.0 * G  # far beyond mu g
    root = np.stack([0.5 * a * t ** 2, h + 0 * t, 0 * t], axis=1)
    m = pose(skeleton, root, fps=fps)
    mask = np.ones((n, len(skeleton.foot_points)), bool)
    res = cd.dynamics_residual(m, mask, mu=0.8)
    free = cd.dynamics_residual(m, mask, mu=0.0)
    assert res.mean_force_share > 0.3
    assert free.mean_force_share > res.mean_force_share  # friction helps, but only so much
    # with no friction, horizontal force is entirely residual
    np.testing.assert_allclose(free.residual[2:-2, 0], skeleton.total_mass * a, rtol=1e-6)


def test_angular_momentum_of_a_constant_spin_matches_rigid_body_formula(skeleton):
    n, fps, w = 40, 60.0, 1.3
    t = np.arange(n) / fps
    q = rot.from_axis_angle(np.array([0.0, 1.0, 0.0]), w * t)
    m = pose(skeleton, np.tile([0.0, 1.0, 0.0], (n, 1)), q, fps=fps)
    st = cd.centroidal(m)
    fk = m.kinematics
    omega = np.array([0.0, w, 0.0])
    r = fk.link_coms - fk.com[:, None]
    orbit = np.einsum("j,tja->ta", skeleton.masses, np.cross(r, np.cross(omega, r)))
    inertia = np.stack([j.inertia for j in skeleton.joints])
    rw = fk.rotations @ inertia[None] @ np.swapaxes(fk.rotations, -1, -2)
    expect = orbit + (rw @ omega).sum(axis=1)
    assert abs(expect[0, 1]) > 0.5  # a real spin, kg m^2/s
    np.testing.assert_allclose(st.angular_momentum[1:-1], expect[1:-1], rtol=2e-3, atol=1e-4)
    # L rotates with the body (the spin axis is not a principal axis): dL/dt = omega x L
    np.testing.assert_allclose(st.angular_momentum_rate[2:-2], np.cross(omega, expect)[2:-2], rtol=5e-3, atol=2e-3)
    assert abs(st.angular_momentum[5, 1] - st.angular_momentum[-5, 1]) < 1e-6  # the spin component is conserved
    assert st.mass == pytest.approx(skeleton.total_mass)


def test_friction_pyramid_and_bad_input(skeleton):
    e = cd.friction_pyramid(np.array([0.0, 1.0, 0.0]), 0.5)
    assert e.shape == (4, 3)
    np.testing.assert_allclose(e[:, 1], 1.0)
    np.testing.assert_allclose(np.linalg.norm(e[:, [0, 2]], axis=1), 0.5)
    m = pose(skeleton, np.tile([0.0, 1.0, 0.0], (5, 1)))
    with pytest.raises(ValueError, match="mu"):
        cd.dynamics_residual(m, mu=-1)
    with pytest.raises(ValueError, match="shape"):
        cd.dynamics_residual(m, np.ones((4, 4), bool))


def simulate_free_tumble(skeleton, seconds=0.5, fps=120.0, dt=1.0 / 1200.0, seed=0):
    """A limp humanoid thrown and tumbling in PyBullet (no ground, no damping, no motors), sampled at ``fps``."""
    import pybullet as pb

    c = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(mf.skeleton.humanoid_urdf_path()), [0, 2, 0], globalScaling=0.25,
                           flags=pb.URDF_MAINTAIN_LINK_ORDER, physicsClientId=c)
        pb.setGravity(*GRAVITY, physicsClientId=c)
        pb.setTimeStep(dt, physicsClientId=c)
        idx = {pb.getJointInfo(body, i, physicsClientId=c)[12].decode(): i
               for i in range(pb.getNumJoints(body, physicsClientId=c))}
        rng = np.random.default_rng(seed)
        pb.changeDynamics(body, -1, linearDamping=0, angularDamping=0, physicsClientId=c)
        for name, i in idx.items():
            pb.changeDynamics(body, i, linearDamping=0, angularDamping=0, jointDamping=0, physicsClientId=c)
            j = skeleton.joint(name)
            if j.kind == "spherical":
                pb.setJointMotorControlMultiDof(body, i, pb.POSITION_CONTROL, targetPosition=[0, 0, 0, 1],
                                                force=[0, 0, 0], physicsClientId=c)
                pb.resetJointStateMultiDof(body, i, rot.from_rotvec(rng.normal(size=3) * 0.3).tolist(),
                                           rng.normal(size=3).tolist(), physicsClientId=c)
            elif j.kind == "revolute":
                pb.setJointMotorControl2(body, i, pb.VELOCITY_CONTROL, force=0, physicsClientId=c)
                pb.resetJointState(body, i, 0.5 * sum(j.limits), 1.0, physicsClientId=c)
        pb.resetBaseVelocity(body, [0.5, 1.0, 0.0], [1.0, 2.0, -0.5], physicsClientId=c)
        every = int(round(1.0 / (fps * dt)))
        rp, rr, jr = [], [], {j.name: [] for j in skeleton.movable}
        for step in range(int(round(seconds / dt)) + 1):
            if step % every == 0:
                p, q = pb.getBasePositionAndOrientation(body, physicsClientId=c)
                rp.append(p)
                rr.append(q)
                for j in skeleton.movable:
                    s = pb.getJointStateMultiDof(body, idx[j.name], physicsClientId=c)
                    jr[j.name].append(s[0] if j.kind == "spherical" else s[0][0])
            pb.stepSimulation(physicsClientId=c)
    finally:
        pb.disconnect(c)
    return mf.Motion(skeleton, fps, rp, rr, {k: np.array(v) for k, v in jr.items()})


def test_tumbling_ragdoll_in_pybullet_conserves_angular_momentum(skeleton):
    """Oracle: PyBullet's articulated dynamics. In free flight, c'' = g and L about the CoM is constant (internal
    joint forces only), so the residual vanishes; this checks masses, link inertias and angular velocities."""
    m = simulate_free_tumble(skeleton)
    st = cd.centroidal(m)
    inner = slice(2, -2)  # one-sided differences at the ends
    big = np.linalg.norm(st.angular_momentum[inner], axis=1).mean()
    assert big > 1.0  # a real tumble, kg m^2/s
    assert np.ptp(st.angular_momentum[inner], axis=0).max() < 0.01 * big
    np.testing.assert_allclose(st.com_acceleration[inner], np.tile(GRAVITY, (m.n_frames - 4, 1)), atol=0.02)
    res = cd.dynamics_residual(m)
    assert res.force_share[inner].max() < 2e-3
    assert res.torque_nm[inner].max() < 0.05
    # the link inertias' spin part varies (as much as the orbital part, oppositely): without it L is not conserved
    spin = st.angular_momentum - np.einsum("j,tja->ta", skeleton.masses, np.cross(
        m.kinematics.link_coms - st.com[:, None],
        mf.derivatives.velocity(m.kinematics.link_coms, m.dt) - st.com_velocity[:, None]))
    assert np.ptp(spin[inner], axis=0).max() > 10 * np.ptp(st.angular_momentum[inner], axis=0).max()


def test_feet_push_through_the_corners_of_their_soles(skeleton):
    """Each heel and toe point pushes through the two sole corners beside it (the foot box's width), so a foot's
    centre of pressure can move across the sole: the corners lie on the sole, a box width apart, centred on their
    foot point; the forces reported per foot point are the sums over its corners and carry the body's weight."""
    n = 6
    motion = pose(skeleton, np.tile([0.0, standing_height(skeleton), 0.0], (n, 1)))
    corners = cd.sole_corners(motion)
    feet = np.asarray(motion.kinematics.foot_points)
    assert corners.shape == (n, 2 * len(skeleton.foot_points), 3)
    pairs = corners.reshape(n, len(skeleton.foot_points), 2, 3)
    np.testing.assert_allclose(pairs.mean(axis=2), feet, atol=1e-12)
    for k, fp in enumerate(skeleton.foot_points):
        foot = next(s for s in skeleton.joint(fp.joint).shapes if s.kind == "box")
        width = np.linalg.norm(pairs[:, k, 1] - pairs[:, k, 0], axis=-1)
        np.testing.assert_allclose(width, min(foot.size[0], foot.size[2]), atol=1e-12)  # 9 cm across, not 17.7
    np.testing.assert_allclose(pairs[..., 1], feet[..., None, 1].repeat(2, -1), atol=1e-12)  # on the level sole
    pts, mask, n_feet = cd.contact_points(motion, np.ones((n, len(skeleton.foot_points)), bool))
    assert n_feet == corners.shape[1] and mask[:, :n_feet].all() and not mask[:, n_feet:].any()
    res = cd.dynamics_residual(motion, np.ones((n, len(skeleton.foot_points)), bool))
    assert res.contact_forces.shape == feet.shape and res.contact_mask.shape == feet.shape[:2]
    assert res.force_n.max() < 1e-6
    np.testing.assert_allclose(res.contact_forces.sum(axis=1), -skeleton.total_mass * GRAVITY[None].repeat(n, 0),
                               atol=1e-6)
