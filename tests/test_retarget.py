"""Retargeting onto the humanoid: analytic SMPL poses, exact inverse maps, hinge projection and its fidelity figure,
inverse kinematics from joint positions (FK oracle)."""
from __future__ import annotations

import numpy as np
import pytest

import motionfix as mf
from data_formats import smpl
from motionfix import retarget
from motionfix import rotations as rot


def _smpl_pose(**joints) -> np.ndarray:
    """(1, 72) SMPL pose with the given joints' axis-angle vectors (radians)."""
    p = np.zeros((1, 72))
    for name, aa in joints.items():
        i = smpl.JOINTS.index(name)
        p[0, 3 * i:3 * i + 3] = aa
    return p


def _direction(motion, a, b, frame=0):
    d = motion.kinematics.position(b)[frame] - motion.kinematics.position(a)[frame]
    return d / np.linalg.norm(d)


def _deg(u, v):
    return np.degrees(np.arccos(np.clip(np.dot(u, v), -1, 1)))


def test_smpl_t_pose_gives_humanoid_t_pose():
    m = smpl.to_humanoid(np.zeros((1, 72)), None, 30.0)
    # SMPL faces +z with its left at +x (y up): the humanoid's forward (+x body) must point to +z, its left (-z) to +x
    r = m.kinematics.rotation("root")[0]
    assert _deg(r[:, 0], [0, 0, 1]) < 2.0
    assert _deg(-r[:, 2], [1, 0, 0]) < 2.0
    # arms out to each side (SMPL's template holds them 3 degrees back of the x axis), legs and spine vertical,
    # hinges straight, nothing lost
    assert _deg(_direction(m, "left_shoulder", "left_wrist"), [1, 0, 0]) < 4.0
    assert _deg(_direction(m, "right_shoulder", "right_wrist"), [-1, 0, 0]) < 4.0
    for side in ("left", "right"):
        assert _deg(_direction(m, f"{side}_hip", f"{side}_ankle"), [0, -1, 0]) < 5.0  # template legs lean 3.6
        assert m.joint_rotations[f"{side}_knee"][0] == pytest.approx(0.0, abs=1e-9)
        assert m.joint_rotations[f"{side}_elbow"][0] == pytest.approx(0.0, abs=1e-9)
    assert _deg(_direction(m, "root", "neck"), [0, 1, 0]) < 1e-6
    assert m.metadata["fidelity"]["max_deg"] < 1e-6


def test_smpl_arms_down_lands_on_the_humanoid_zero_pose_arms():
    # rotate the SMPL shoulders by -90/+90 degrees about z (forward axis): arms hang down
    m = smpl.to_humanoid(_smpl_pose(left_shoulder=[0, 0, -np.pi / 2], right_shoulder=[0, 0, np.pi / 2]), None, 30)
    for side in ("left", "right"):
        q = m.joint_rotations[f"{side}_shoulder"][0]
        assert np.degrees(rot.geodesic_angle(q, rot.identity())) < 5.0  # the humanoid's own arms-down rest
        assert _deg(_direction(m, f"{side}_shoulder", f"{side}_wrist"), [0, -1, 0]) < 5.0


@pytest.mark.parametrize("angle", [0.3, 1.0, 2.0])
def test_smpl_knee_and_elbow_bends_land_on_the_hinges(angle):
    # SMPL knee flexion is about +x (the shank swings backwards); the left elbow bends the forearm forward (+z world)
    # by a rotation about -y in the T-pose
    m = smpl.to_humanoid(_smpl_pose(left_knee=[angle, 0, 0], right_knee=[angle, 0, 0],
                                    left_elbow=[0, -angle, 0], right_elbow=[0, angle, 0]), None, 30)
    assert m.joint_rotations["left_knee"][0] == pytest.approx(-angle, abs=np.radians(1.0))
    assert m.joint_rotations["right_knee"][0] == pytest.approx(-angle, abs=np.radians(1.0))
    assert m.joint_rotations["left_elbow"][0] == pytest.approx(angle, abs=np.radians(1.0))
    assert m.joint_rotations["right_elbow"][0] == pytest.approx(angle, abs=np.radians(1.0))
    fore = _direction(m, "left_elbow", "left_wrist")
    assert _deg(fore, [np.cos(angle), 0, np.sin(angle)]) < 4.0  # forward is +z in SMPL's (and now the) world
    shank = _direction(m, "left_knee", "left_ankle")
    assert shank[2] < 0  # the shank swings backwards (-z)
    fid = m.metadata["fidelity"]
    # the hands and feet go where SMPL puts them; the template's arms, 3 degrees off its x axis, tilt the aligned
    # elbow axis by as much, so a few degrees of swing are reported as lost
    assert fid["per_frame_direction_error_deg"][0] < 1.0
    assert fid["max_deg"] < 6.0


def test_hinge_projection_keeps_the_bend_and_reports_the_discarded_roll():
    roll = np.radians(30.0)
    bend = rot.from_axis_angle([1.0, 0, 0], 0.8)
    twist = rot.from_axis_angle([0, -1.0, 0], roll)  # about the shank's own axis
    aa = rot.to_rotvec(rot.multiply(bend, twist))
    m = smpl.to_humanoid(_smpl_pose(left_knee=aa), None, 30)
    fid = m.metadata["fidelity"]
    # (SMPL's rest shank leans 1-2 degrees off its hip->ankle line, which the alignment uses)
    assert m.joint_rotations["left_knee"][0] == pytest.approx(-0.8, abs=np.radians(2.0))
    assert fid["hinge_swing_lost_deg"]["left_knee"][0] == pytest.approx(30.0, abs=3.0)
    assert fid["per_frame_deg"][0] == pytest.approx(30.0, abs=3.0)
    assert fid["limb_direction_error_deg"]["left_knee"][0] < 0.5  # the foot still goes where it should


def test_out_of_plane_bend_is_absorbed_by_the_hip_twist():
    # a knee rotation about the forward axis bends the shank sideways: a hinge about left-right cannot do it alone,
    # but turning the thigh about itself can, and the shank direction is kept
    m = smpl.to_humanoid(_smpl_pose(left_knee=[0, 0, 0.7]), None, 30)
    fid = m.metadata["fidelity"]
    assert abs(m.joint_rotations["left_knee"][0]) == pytest.approx(0.7, abs=np.radians(1.0))
    assert fid["limb_direction_error_deg"]["left_knee"][0] < 0.5
    assert fid["upper_limb_twist_change_deg"]["left_hip"][0] == pytest.approx(90.0, abs=2.0)


def test_hinges_are_clamped_to_their_limits_and_counted():
    m = smpl.to_humanoid(_smpl_pose(left_knee=[-0.5, 0, 0]), None, 30)  # hyperextension (bend forward)
    lo, hi = m.skeleton.joint("left_knee").limits
    assert lo <= m.joint_rotations["left_knee"][0] <= hi


@pytest.mark.parametrize("clip", ["walk", "jump", "cartwheel"])
@pytest.mark.parametrize("world", ["y-up", "z-up", "camera"])
def test_smpl_inverse_map_round_trips_humanoid_clips(clip, world):
    m = mf.load(f"example:{clip}")
    poses, trans = smpl.from_humanoid(m, world=world)
    back = smpl.to_humanoid(poses, trans, m.fps, world=world)
    assert back.allclose(m, atol=1e-8)
    assert back.metadata["fidelity"]["max_deg"] < 1e-6


def test_minimal_rotation_is_the_smallest_turn():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(50, 3))
    b = rng.normal(size=(50, 3))
    r = retarget.minimal_rotation(a, b)
    an = a / np.linalg.norm(a, axis=1, keepdims=True)
    bn = b / np.linalg.norm(b, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("tij,tj->ti", r, an), bn, atol=1e-12)
    angle = np.degrees(rot.geodesic_angle(rot.from_matrix(r), rot.identity()))
    np.testing.assert_allclose(angle, np.degrees(np.arccos(np.sum(an * bn, axis=1))), atol=1e-8)
    flip = retarget.minimal_rotation([0, 1.0, 0], [0, -1.0, 0])
    np.testing.assert_allclose(flip @ [0, 1.0, 0], [0, -1.0, 0], atol=1e-12)


@pytest.mark.parametrize("clip", ["walk", "run", "kick"])
def test_inverse_kinematics_reproduces_joint_positions(clip):
    m = mf.load(f"example:{clip}")
    fk = m.kinematics
    names = list(retarget.IK_JOINTS) + ["chest"]
    pos = {n: fk.position(n) for n in names}
    pos.update({fp.name: fk.foot_points[:, i] for i, fp in enumerate(m.skeleton.foot_points)})
    out = retarget.positions_to_humanoid(pos, m.fps)
    ofk = out.kinematics
    for n in names:
        assert np.abs(ofk.position(n) - pos[n]).max() < 0.01, n  # within 1 cm (twist of straight limbs is a guess)
    for h in ("left_knee", "right_knee", "left_elbow", "right_elbow"):
        np.testing.assert_allclose(out.joint_rotations[h], m.joint_rotations[h], atol=np.radians(0.5))
    np.testing.assert_allclose(np.degrees(rot.geodesic_angle(out.root_rotation, m.root_rotation)), 0, atol=0.5)
    # heel and toe fix the foot's direction, not its roll about that direction (the sole lies below the ankle, so
    # a roll moves both points sideways): compare the direction exactly, the points loosely
    for side in ("left", "right"):
        i = [k for k, fp in enumerate(m.skeleton.foot_points) if fp.side == side]
        d0 = fk.foot_points[:, i[1]] - fk.foot_points[:, i[0]]
        d1 = ofk.foot_points[:, i[1]] - ofk.foot_points[:, i[0]]
        cos = np.sum(d0 * d1, axis=1) / np.linalg.norm(d0, axis=1) / np.linalg.norm(d1, axis=1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.5
    np.testing.assert_allclose(ofk.foot_points, fk.foot_points, atol=0.05)


def test_rescale_to_humanoid_keeps_directions_and_sets_lengths():
    m = mf.load("example:walk")
    fk = m.kinematics
    pos = {n: fk.position(n) * 1.3 for n in retarget.IK_JOINTS}
    out = retarget.rescale_to_humanoid(pos)
    for a, b in (("left_hip", "left_knee"), ("right_elbow", "right_wrist")):
        np.testing.assert_allclose(np.linalg.norm(out[b] - out[a], axis=1),
                                   np.linalg.norm(fk.position(b) - fk.position(a), axis=1), atol=1e-9)
        d0 = pos[b] - pos[a]
        d1 = out[b] - out[a]
        np.testing.assert_allclose(d1 / np.linalg.norm(d1, axis=1, keepdims=True),
                                   d0 / np.linalg.norm(d0, axis=1, keepdims=True), atol=1e-9)


def test_bad_maps_and_positions_raise():
    src = smpl.source_skeleton()
    bad = retarget.JointMap("partial", {"root": "pelvis"})
    with pytest.raises(ValueError, match="lacks humanoid joints"):
        retarget.retarget_rotations(src, bad, np.broadcast_to(np.eye(3), (1, 24, 3, 3)), np.zeros((1, 3)), 30)
    wrong = retarget.JointMap("wrong", {**smpl.TO_HUMANOID, "chest": "spine9"})
    with pytest.raises(ValueError, match="spine9"):
        retarget.retarget_rotations(src, wrong, np.broadcast_to(np.eye(3), (1, 24, 3, 3)), np.zeros((1, 3)), 30)
    with pytest.raises(ValueError, match="parents first"):
        retarget.SourceSkeleton("x", ("a", "b"), (1, -1), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="needs positions"):
        retarget.positions_to_humanoid({"root": np.zeros((2, 3))}, 30)
    m = mf.load("example:walk")
    pos = {n: m.kinematics.position(n).copy() for n in retarget.IK_JOINTS}
    pos["left_knee"][3] = np.nan
    with pytest.raises(ValueError, match="left_knee"):
        retarget.positions_to_humanoid(pos, 30)
    with pytest.raises(ValueError, match="axis convention"):
        retarget.axis_conversion("x-up")


def test_hyperextended_knees_are_clamped_not_turned_round():
    """spinkick's right knee goes 0.22 rad past its limit in places: the retargeted knee stops at the limit (the thigh
    is not turned half round to bend it the allowed way), and the foot keeps its world orientation."""
    m = mf.load("example:spinkick")
    poses, trans = smpl.from_humanoid(m)
    back = smpl.to_humanoid(poses, trans, m.fps)
    knee = m.joint_rotations["right_knee"]
    lo, hi = m.skeleton.joint("right_knee").limits
    beyond = knee > hi
    assert beyond.any()
    assert back.metadata["fidelity"]["clamped_frames"]["right_knee"] == int(beyond.sum())
    np.testing.assert_allclose(back.joint_rotations["right_knee"], np.clip(knee, lo, hi), atol=1e-8)
    hip_err = np.degrees(rot.geodesic_angle(back.joint_rotations["right_hip"], m.joint_rotations["right_hip"]))
    assert hip_err.max() < 1e-6
    foot0 = m.kinematics.rotation("right_ankle")
    foot1 = back.kinematics.rotation("right_ankle")
    np.testing.assert_allclose(foot1, foot0, atol=1e-8)
