"""The Motion container: immutability, validation, flat pose round trip, slicing, resampling."""
import numpy as np
import pytest

import motionfix as mf
from motionfix import rotations as rot
from motionfix.resample import resample


def test_arrays_are_read_only_copies(walk):
    with pytest.raises(ValueError):
        walk.root_position[0, 0] = 1.0
    with pytest.raises(ValueError):
        walk.joint_rotations["chest"][0, 0] = 1.0
    with pytest.raises(TypeError):
        walk.joint_rotations["chest"] = None
    with pytest.raises(TypeError):
        walk.metadata["source"] = "x"
    src = np.zeros((3, 3))
    m = walk.slice(0, 3).replace(root_position=src)
    src[0, 0] = 5.0
    assert m.root_position[0, 0] == 0.0


def test_flat_pose_round_trip(walk):
    arr = walk.to_array()
    assert arr.shape == (39, 43)
    back = mf.Motion.from_array(walk.skeleton, walk.fps, arr, loop=walk.loop)
    assert back.allclose(walk, atol=0)


@pytest.mark.parametrize("change, message", [
    (dict(fps=0), "fps must be positive"),
    (dict(fps=float("nan")), "fps must be positive"),
    (dict(root_position=np.zeros((39, 2))), r"shape \(T, 3\)"),
    (dict(root_rotation=np.zeros((39, 4))), "zero-norm quaternion at frame 0"),
    (dict(loop="forever"), "loop must be"),
    (dict(confidence=np.full(39, 2.0)), r"confidence must lie in \[0, 1\]"),
])
def test_invalid_motions_are_refused(walk, change, message):
    with pytest.raises(ValueError, match=message):
        walk.replace(**change)


def test_unknown_and_missing_joints(walk):
    joints = dict(walk.joint_rotations)
    joints["tail"] = np.zeros(39)
    with pytest.raises(ValueError, match="unknown joints"):
        walk.replace(joint_rotations=joints)
    joints = dict(walk.joint_rotations)
    del joints["neck"]
    with pytest.raises(ValueError, match="missing rotations"):
        walk.replace(joint_rotations=joints)


def test_nan_frame_is_named(walk):
    rp = walk.root_position.copy()
    rp[12, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite value at frame 12"):
        walk.replace(root_position=rp)


def test_slice_and_notes(walk):
    s = walk.slice(5, 15)
    assert s.n_frames == 10 and s.loop == "none"
    np.testing.assert_array_equal(s.root_position, walk.root_position[5:15])
    n = s.with_note("assumptions", "test")
    assert n.metadata["assumptions"][-1] == "test" and "test" not in s.metadata["assumptions"]
    with pytest.raises(ValueError, match="empty"):
        walk.slice(10, 10)


def test_resample_keeps_poses_at_shared_times(walk):
    up = resample(walk, walk.fps * 2)
    assert up.n_frames == 2 * walk.n_frames - 1
    np.testing.assert_allclose(up.root_position[::2], walk.root_position, atol=1e-9)
    assert rot.geodesic_angle(up.joint_rotations["chest"][::2], walk.joint_rotations["chest"]).max() < 1e-6
    # slerp midpoints are halfway in angle
    q0, q1 = walk.joint_rotations["right_hip"][3], walk.joint_rotations["right_hip"][4]
    mid = up.joint_rotations["right_hip"][7]
    assert rot.geodesic_angle(q0, mid) == pytest.approx(rot.geodesic_angle(mid, q1), abs=1e-9)
    with pytest.raises(ValueError, match="target fps"):
        resample(walk, 0)


def test_core_import_does_not_load_torch_or_pybullet():
    import subprocess
    import sys

    code = "import sys, motionfix, data_formats; m = motionfix.load('example:walk'); m.kinematics; " \
           "print('torch' in sys.modules, 'pybullet' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def test_tile_carries_the_root_forward_cycle_after_cycle(walk):
    from motionfix.resample import tile

    c = walk.n_frames - 1
    t = tile(walk, 3 * c + 1)
    assert t.n_frames == 3 * c + 1 and t.loop == "none"
    step = walk.root_position[-1] - walk.root_position[0]
    np.testing.assert_allclose(t.root_position[c:2 * c] - walk.root_position[:c], np.broadcast_to(
        [step[0], 0.0, step[2]], (c, 3)), atol=1e-12)
    np.testing.assert_array_equal(t.joint_rotations["chest"][2 * c:3 * c], walk.joint_rotations["chest"][:c])
    # a looping clip's last frame is the next cycle's first: the seam is as continuous as the clip itself
    jump = np.linalg.norm(t.root_position[c] - t.root_position[c - 1])
    assert jump < 3 * np.linalg.norm(np.diff(walk.root_position, axis=0), axis=1).max()
    with pytest.raises(ValueError, match="at least 2 frames"):
        tile(walk.slice(0, 1), 10)
