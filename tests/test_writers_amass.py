"""SMPL / AMASS ``.npz`` writer: round trip SMPL -> humanoid -> SMPL keeps the input's joint positions (the SMPL
rest skeleton as data), cleaning changes only what it changed, other motions get a neutral body."""
from __future__ import annotations

import numpy as np
import pytest

import motionfix as mf
from data_formats import smpl
from motionfix import rotations as rot


def smpl_joint_positions(poses: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(T, 24, 3) SMPL joint positions of the neutral rest skeleton, metres, in the parameters' own world."""
    src = smpl.source_skeleton()
    g = src.global_rotations(smpl.pose_matrices(poses))
    return src.positions(g, trans + src.rest_positions[0])


def synthetic_amass(path, n=40, fps=60.0, seed=0):
    """An AMASS-style clip: a z-up walk-like motion that turns every SMPL joint, collars, spine and hands too."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    poses = 0.15 * np.sin(2 * np.pi * 1.3 * t[:, None] + rng.uniform(0, 6, 72)) * rng.uniform(0.3, 1, 72)
    # AMASS's z-up world: the pelvis turned from SMPL's y-up rest to stand on z, facing -y turned by 30 degrees
    up = rot.from_euler("xyz", np.tile([np.pi / 2, 0, 0], (n, 1)))
    yaw = rot.from_axis_angle(np.array([0.0, 0, 1]), 0.5 + 0.2 * np.sin(t))
    poses[:, 0:3] = rot.to_rotvec(rot.multiply(yaw, rot.multiply(up, rot.from_rotvec(poses[:, 0:3] * 0.3))))
    # knees and elbows bend about their hinges' side
    for j, axis, base in [(4, 0, 0.4), (5, 0, 0.4), (18, 1, -0.5), (19, 1, 0.5)]:
        poses[:, 3 * j + axis] += base
    trans = np.stack([0.8 * t, 0.1 * t, 0.93 + 0.02 * np.sin(6 * t)], axis=1)
    betas = rng.normal(size=16)
    np.savez(path, poses=poses, trans=trans, betas=betas, gender=np.array("female"),
             mocap_framerate=np.array(fps))
    return poses, trans, betas


def test_smpl_round_trip_gives_back_the_input_joint_positions(tmp_path):
    poses, trans, betas = synthetic_amass(tmp_path / "in.npz")
    motion = mf.load(tmp_path / "in.npz")
    out = mf.save(motion, tmp_path / "out.npz")  # .npz means AMASS
    with np.load(out) as z:
        assert z["poses"].shape == (40, 72) and z["trans"].shape == (40, 3)
        assert str(z["gender"]) == "female" and float(z["mocap_framerate"]) == 60.0
        np.testing.assert_allclose(z["betas"], betas)
        err = np.linalg.norm(smpl_joint_positions(z["poses"], z["trans"]) - smpl_joint_positions(poses, trans), axis=-1)
    print(f"SMPL round trip joint position error: max {1e3 * err.max():.2e} mm")
    assert err.max() < 1e-3


def test_smpl_out_changes_only_what_cleaning_changed(tmp_path):
    poses, trans, _ = synthetic_amass(tmp_path / "in.npz")
    motion = mf.load(tmp_path / "in.npz")
    joints = dict(motion.joint_rotations)
    joints["left_knee"] = joints["left_knee"] - 0.2  # "cleaning" bends the left knee and lifts the body 2 cm
    changed = motion.replace(joint_rotations=joints, root_position=motion.root_position + [0, 0.02, 0])
    out = mf.save(changed, tmp_path / "out.npz", format="amass")
    with np.load(out) as z:
        p_out = smpl_joint_positions(z["poses"], z["trans"])
    p_in = smpl_joint_positions(poses, trans)
    d = p_out - p_in
    left_leg_below_knee = [smpl.JOINTS.index(n) for n in ("left_ankle", "left_foot")]
    others = [i for i in range(24) if i not in left_leg_below_knee]
    scale = smpl.humanoid_leg_length(motion.skeleton) / smpl.source_leg_length(smpl.source_skeleton(), smpl.joint_map())
    lift = 0.02 / scale  # the humanoid's 2 cm in SMPL's proportions, along AMASS's z
    np.testing.assert_allclose(d[:, others, 2], lift, atol=1e-6)
    assert np.abs(d[:, others, :2]).max() < 1e-6
    assert np.linalg.norm(d[:, left_leg_below_knee] - [0, 0, lift], axis=-1).min() > 0.01  # the knee did bend
    # the humanoid read back from the written file is the changed motion
    back = mf.load(out)
    err = np.linalg.norm(back.kinematics.positions - changed.kinematics.positions, axis=-1)
    assert err.max() < 1e-3


def test_motion_from_elsewhere_gets_a_neutral_body(tmp_path):
    walk = mf.load("example:walk").slice(0, 30)
    out = mf.save(walk, tmp_path / "walk.npz")
    with np.load(out) as z:
        assert str(z["gender"]) == "neutral" and not np.any(z["betas"])
        assert z["poses"].shape == (30, 72)
    back = mf.load(out)
    err = np.linalg.norm(back.kinematics.positions - walk.kinematics.positions, axis=-1)
    print(f"humanoid -> AMASS -> humanoid joint position error: max {1e3 * err.max():.2e} mm")
    assert err.max() < 1e-3


def test_no_root_trajectory_is_refused_naming_the_file(tmp_path):
    walk = mf.load("example:walk").slice(0, 5)
    rootless = walk.replace(metadata={**walk.metadata_dict(), "root": "absent"})
    with pytest.raises(mf.FormatError, match=r"rootless\.npz.*no root trajectory"):
        mf.save(rootless, tmp_path / "rootless.npz")
    assert not (tmp_path / "rootless.npz").exists()


def test_smpl_pickle_y_up_comes_out_z_up_on_the_floor(tmp_path):
    """A y-up SMPL pickle (floor not stated: the reader puts the lowest foot on the floor) is written in AMASS's z-up
    world where the humanoid stands: the input's joints turned to z up and moved by the reader's floor shift."""
    import pickle

    poses, trans, _ = synthetic_amass(tmp_path / "tmp.npz")
    # the same body in a y-up world: turn the pelvis and the translation from z-up to y-up
    z_to_y = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    p_y = poses.copy()
    p_y[:, :3] = rot.to_rotvec(rot.from_matrix(z_to_y @ rot.to_matrix(rot.from_rotvec(poses[:, :3]))))
    t_y = (trans + smpl.REST_POSITIONS[0]) @ z_to_y.T - smpl.REST_POSITIONS[0]
    (tmp_path / "in.pkl").write_bytes(pickle.dumps({"smpl_poses": p_y, "smpl_trans": t_y}))
    motion = mf.load(tmp_path / "in.pkl", fps=60)
    out = mf.save(motion, tmp_path / "out.npz")
    with np.load(out) as z:
        p_out = smpl_joint_positions(z["poses"], z["trans"])
        assert str(z["gender"]) == "neutral"  # the pickle had none
    shift = motion.metadata["smpl"]["ground_shift"] / motion.metadata["smpl"]["scale"]
    err = np.linalg.norm(p_out - (smpl_joint_positions(poses, trans) - [0, 0, shift]), axis=-1)
    print(f"SMPL y-up pickle -> AMASS joint position error: max {1e3 * err.max():.2e} mm")
    assert err.max() < 1e-3
    back = mf.load(out)
    assert np.abs(back.kinematics.positions - motion.kinematics.positions).max() < 1e-3


def test_cleaned_smpl_written_as_amass_reads_back_as_the_cleaned_motion(tmp_path):
    """The real workflow: AMASS in, ``trajopt.clean``, AMASS out: the file retargets to exactly the cleaned humanoid
    and keeps the input's body (betas, gender)."""
    import trajopt

    _, _, betas = synthetic_amass(tmp_path / "in.npz", n=60, fps=30.0)
    cleaned = trajopt.clean(mf.load(tmp_path / "in.npz")).motion
    out = mf.save(cleaned, tmp_path / "out.npz")
    with np.load(out) as z:
        np.testing.assert_allclose(z["betas"], betas)
        assert str(z["gender"]) == "female"
    err = np.linalg.norm(mf.load(out).kinematics.positions - cleaned.kinematics.positions, axis=-1)
    print(f"cleaned SMPL -> AMASS -> humanoid joint position error: max {1e3 * err.max():.2e} mm")
    assert err.max() < 1e-3
