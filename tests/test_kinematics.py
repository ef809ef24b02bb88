"""Forward kinematics against PyBullet's own (the oracle), and the skeleton against the URDF PyBullet loads."""
import numpy as np
import pytest

import motionfix as mf
from motionfix import rotations as rot


def test_fk_matches_pybullet_on_every_frame_of_every_clip(all_clips, bullet):
    assert len(all_clips) == 15
    worst = 0.0
    for name, motion in all_clips.items():
        fk = motion.kinematics
        for t in range(motion.n_frames):
            bullet.reset(motion, t)
            for j in motion.skeleton.joints[1:]:
                p, q = bullet.link_frame(j.name)
                err = np.abs(fk.positions[t, j.index] - p).max()
                worst = max(worst, err)
                assert err < 1e-6, (name, t, j.name, err)
                assert rot.geodesic_angle(rot.from_matrix(fk.rotations[t, j.index]), q) < 1e-5, (name, t, j.name)
    assert worst < 1e-6


def test_link_coms_match_pybullet(walk, bullet):
    fk = walk.kinematics
    for t in (0, 10, 20):
        bullet.reset(walk, t)
        for j in walk.skeleton.joints[1:]:
            np.testing.assert_allclose(fk.link_coms[t, j.index], bullet.link_com(j.name), atol=1e-6)


def test_skeleton_masses_and_inertias_match_pybullet(skeleton, bullet):
    pb = bullet.pb
    for j in skeleton.joints[1:]:
        info = pb.getDynamicsInfo(bullet.body, bullet.link_index[j.name], physicsClientId=bullet.client)
        assert info[0] == pytest.approx(j.mass)
        # PyBullet reports the principal moments in the inertial frame; compare eigenvalues
        np.testing.assert_allclose(np.sort(np.linalg.eigvalsh(j.inertia)), np.sort(info[2]), rtol=1e-5, atol=1e-9)
    assert skeleton.total_mass == pytest.approx(45.0)


def test_skeleton_structure(skeleton):
    assert skeleton.joint("right_knee").kind == "revolute"
    assert skeleton.joint("right_knee").limits == (-3.14, 0.0)
    assert skeleton.joint("left_elbow").limits == (0.0, 3.14)
    np.testing.assert_allclose(skeleton.joint("left_knee").axis, [0, 0, 1])
    assert skeleton.joint("right_wrist").kind == "fixed"
    assert set(skeleton.spherical) == {"chest", "neck", "right_hip", "left_hip", "right_ankle", "left_ankle",
                                       "right_shoulder", "left_shoulder"}
    assert skeleton.pose_size == 43
    for j in skeleton.joints[1:]:
        assert skeleton.joints[j.parent_index].name == j.parent
        assert j.parent_index < j.index
    with pytest.raises(KeyError, match="unknown joint"):
        skeleton.index("tail")
    # subtree: joint j moves link i exactly when j lies on i's chain of parents (or is i)
    sub = skeleton.subtree
    for i in skeleton.joints:
        chain, j = set(), i
        while j is not None:
            chain.add(j.name)
            j = skeleton.joint(j.parent) if j.parent is not None else None
        assert {n for n in skeleton.names if sub[skeleton.index(n), i.index]} == chain
    assert {n for n in skeleton.names if sub[skeleton.index("chest"), skeleton.index(n)]} == {
        "chest", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow", "left_wrist"}
    assert not sub.flags.writeable


def test_zero_pose_stands_on_its_soles(skeleton):
    """In the zero pose the feet's sole points are the lowest points of the body, level with each other."""
    n = 1
    joints = {j.name: (rot.identity((n,)) if j.kind == "spherical" else np.zeros(n)) for j in skeleton.movable}
    m = mf.Motion(skeleton, 30, np.zeros((n, 3)), rot.identity((n,)), joints)
    fk = m.kinematics
    soles = fk.foot_points[0, :, 1]
    np.testing.assert_allclose(soles, soles[0], atol=1e-12)
    assert fk.lowest_points[0].min() == pytest.approx(soles.min(), abs=1e-9)
    # the leg: hip offset + thigh + shin + ankle-to-sole is the root height of a standing humanoid (~0.88 m)
    assert -soles[0] == pytest.approx(0.8815, abs=1e-3)


def test_lowest_points_of_a_tilted_box_and_capsule(skeleton):
    """Analytic case: pitch the whole body by 90 degrees about z; shapes' lowest points follow their extents."""
    n = 1
    joints = {j.name: (rot.identity((n,)) if j.kind == "spherical" else np.zeros(n)) for j in skeleton.movable}
    q = rot.from_axis_angle(np.array([0, 0, 1.0]), np.array([np.pi / 2]))
    m = mf.Motion(skeleton, 30, np.zeros((n, 3)), q, joints)
    fk = m.kinematics
    hip = skeleton.joint("right_hip")
    cap = hip.shapes[0]
    # body rotated so the thigh (capsule along link -y) lies horizontal: lowest point is centre height minus radius
    centre = fk.positions[0, hip.index] + fk.rotations[0, hip.index] @ cap.origin
    assert fk.lowest_points[0, hip.index] == pytest.approx(centre[1] - cap.radius, abs=1e-12)


def _surface_samples(shape):
    """Dense surface points (N, 3) of a collision primitive in its own frame, from trimesh's meshes."""
    import trimesh

    if shape.kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=5, radius=shape.radius)
    elif shape.kind == "capsule":  # axis along z, cap centres length apart (as URDF and trimesh both have it)
        mesh = trimesh.creation.capsule(height=shape.length, radius=shape.radius, count=[64, 64])
    else:
        mesh = trimesh.creation.box(extents=shape.size)
        return np.concatenate([mesh.vertices, trimesh.sample.sample_surface_even(mesh, 4000, seed=0)[0]])
    return np.asarray(mesh.vertices)


def test_lowest_point_positions_match_the_lowest_surface_point(skeleton):
    """Oracle: the lowest of many surface points of each link's shape (trimesh meshes placed by FK) on a roll, where
    links take every orientation; the box corners are mesh vertices, so they match exactly."""
    roll = mf.load("example:roll")
    fk = roll.kinematics
    ours = fk.lowest_point_positions
    assert ours.shape == (roll.n_frames, len(skeleton.joints), 3)
    for t in range(0, roll.n_frames, 10):
        for j in skeleton.joints:
            if not j.shapes:
                assert np.isnan(ours[t, j.index]).all()
                continue
            (s,) = j.shapes
            local = s.origin + _surface_samples(s) @ rot.to_matrix(s.rotation).T
            world = fk.positions[t, j.index] + local @ fk.rotations[t, j.index].T
            low = world[np.argmin(world[:, 1])]
            tol = 2e-3 if s.kind != "box" else 1e-9
            assert ours[t, j.index, 1] == pytest.approx(low[1], abs=tol), (t, j.name)
            assert ours[t, j.index, 1] <= low[1] + 1e-9  # never above the lowest sample
            # horizontally the lowest point is unique unless a face or an edge (box) or the axis (capsule) lies
            # level: compare where the relevant axes tilt by more than ~3 degrees
            up = (fk.rotations[t, j.index] @ rot.to_matrix(s.rotation))[1]  # height change along the shape's axes
            tilted = {"sphere": True, "capsule": abs(up[2]) > 0.05, "box": np.abs(up).min() > 0.05}[s.kind]
            if tilted:
                np.testing.assert_allclose(ours[t, j.index], low, atol=3e-3 if s.kind != "box" else 1e-9)
    np.testing.assert_allclose(fk.lowest_points, np.where(np.isnan(ours[..., 1]), np.inf, ours[..., 1]))
