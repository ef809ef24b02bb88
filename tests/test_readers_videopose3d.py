"""VideoPose3D: 3D exports onto the humanoid by inverse kinematics (against the FK of shipped clips), gaps, the 2D
inputs (data_2d_custom and Detectron2 files), and bad input."""
from __future__ import annotations

import numpy as np
import pytest

import motionfix as mf
from data_formats import videopose3d as vp
from motionfix import rotations as rot
from motionfix.errors import FormatError, UnsafePickleError

def h36m_from_motion(motion: mf.Motion) -> np.ndarray:
    return vp.export_from_motion(motion)


@pytest.mark.parametrize("clip", ["walk", "jump"])
def test_3d_export_reads_back_by_inverse_kinematics(tmp_path, clip):
    m = mf.load(f"example:{clip}")
    x = h36m_from_motion(m)
    gap = 5
    x[gap] = 0.0  # no detection in this frame
    p = tmp_path / "out.npy"
    np.save(p, x)
    out = mf.load(p, fps=m.fps)
    assert out.metadata["format"] == "videopose3d" and out.n_frames == m.n_frames
    assert out.confidence[gap] == 0 and out.confidence.sum() == m.n_frames - 1
    ok = np.arange(m.n_frames) != gap
    for h in m.skeleton.revolute:
        np.testing.assert_allclose(out.joint_rotations[h][ok], m.joint_rotations[h][ok], atol=np.radians(0.5))
    for j in ("root", "chest"):
        q0 = m.root_rotation if j == "root" else m.joint_rotations[j]
        q1 = out.root_rotation if j == "root" else out.joint_rotations[j]
        assert np.degrees(rot.geodesic_angle(q0[ok], q1[ok])).max() < 0.5
    # joint positions relative to the root match the clip's (same bone lengths, within a few mm)
    rel0 = m.kinematics.positions - m.kinematics.positions[:, :1]
    rel1 = out.kinematics.positions - out.kinematics.positions[:, :1]
    idx = m.skeleton.indices([n for n in m.skeleton.names if "ankle" not in n and "wrist" not in n])
    assert np.abs(rel1[ok][:, idx] - rel0[ok][:, idx]).max() < 0.005
    assert out.kinematics.foot_points[..., 1].min() == pytest.approx(0.0, abs=0.02)
    np.testing.assert_allclose(out.root_position[:, [0, 2]], 0.0)
    obs = out.observations
    assert np.isnan(obs.points3d["left_knee"][gap]).all() and obs.points3d_confidence["left_knee"][gap] == 0
    np.testing.assert_allclose(obs.points3d["left_knee"][ok], out.kinematics.position("left_knee")[ok], atol=1e-9)


def test_bone_lengths_are_scaled_to_the_humanoid(tmp_path, walk):
    p = tmp_path / "big.npy"
    np.save(p, h36m_from_motion(walk) * 1.25)  # a taller person
    out = mf.load(p, fps=walk.fps)
    assert any("1.25" in a or "0.800" in a for a in out.metadata["assumptions"])
    for h in walk.skeleton.revolute:
        np.testing.assert_allclose(out.joint_rotations[h], walk.joint_rotations[h], atol=np.radians(0.5))


@pytest.mark.parametrize("array, message", [
    (np.zeros((10, 16, 3)), "wrong shape"),
    (np.zeros((10, 17, 3)), "no frame"),
    (np.zeros((10, 17)), "wrong shape"),
])
def test_bad_3d_files(tmp_path, array, message):
    p = tmp_path / "bad.npy"
    np.save(p, array)
    with pytest.raises(FormatError, match=message) as e:
        mf.load(p)
    assert str(p) in str(e.value)
    q = tmp_path / "trunc.npy"
    good = tmp_path / "good.npy"
    np.save(good, np.ones((50, 17, 3)))
    q.write_bytes(good.read_bytes()[:200])
    with pytest.raises(FormatError, match="truncated|unreadable|not a numeric"):
        mf.load(q)


def test_2d_custom_and_detectron_files(tmp_path):
    rng = np.random.default_rng(0)
    kp = rng.uniform(0, 600, size=(30, 17, 2))
    np.savez_compressed(tmp_path / "data_2d_custom_demo.npz",
                        positions_2d={"demo.mp4": {"custom": [kp]}},
                        metadata={"layout_name": "coco", "num_joints": 17,
                                  "video_metadata": {"demo.mp4": {"w": 640, "h": 480}}})
    k = vp.load_2d(tmp_path / "data_2d_custom_demo.npz", fps=25)
    assert k.model == "COCO" and k.image_size == (640, 480) and k.fps == 25
    np.testing.assert_array_equal(k.points, kp)
    np.testing.assert_array_equal(k.point("left_ankle"), kp[:, 15])
    boxes, kps = [], []
    for t in range(6):
        if t == 3:
            boxes.append(np.zeros((0, 5)))
            kps.append(np.zeros((0, 4, 17)))
            continue
        boxes.append(np.array([[0, 0, 50, 50, 0.4], [0, 0, 90, 90, 0.95]]))
        kps.append(rng.uniform(0, 1, size=(2, 4, 17)))
    np.savez_compressed(tmp_path / "d2.npz", boxes=np.array(boxes, dtype=object),
                        segments=np.array([None] * 6, dtype=object), keypoints=np.array(kps, dtype=object),
                        metadata={"w": 1920, "h": 1080})
    d = vp.load_2d(tmp_path / "d2.npz")
    assert d.image_size == (1920, 1080)
    np.testing.assert_allclose(d.points[0], kps[0][1, :2].T)  # the most confident box
    np.testing.assert_allclose(d.confidence[0], kps[0][1, 3])
    assert np.isnan(d.points[3]).all() and (d.confidence[3] == 0).all()
    for f in ("data_2d_custom_demo.npz", "d2.npz"):
        with pytest.raises(FormatError, match="load_2d"):
            mf.load(tmp_path / f)


def test_2d_files_with_code_in_their_pickles_are_refused(tmp_path):
    import os

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    np.savez(tmp_path / "evil.npz", positions_2d=np.array({"v": Evil()}, dtype=object))
    with pytest.raises(UnsafePickleError, match="system"):
        vp.load_2d(tmp_path / "evil.npz")


def test_z_up_joints_as_video2bvh_saves_them_read_upright():
    """video2bvh's ``3d_pose.npy`` holds z-up joints in millimetres, not camera axes: read as such, not on its back."""
    from pathlib import Path

    m = mf.load(Path(__file__).parent / "data" / "video2bvh_dance" / "3d_pose_first90.npy")
    k = m.kinematics
    assert np.all(k.position("neck")[:, 1] - k.position("root")[:, 1] > 0.25)
    assert any("z-up joints" in a for a in m.metadata["assumptions"])
    assert m.metadata["root"] == "absent"
