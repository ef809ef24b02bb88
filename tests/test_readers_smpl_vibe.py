"""SMPL/AMASS and VIBE readers: the shared SMPL sample, synthetic files built from shipped humanoid clips (read back
against the clip), and bad input."""
from __future__ import annotations

import pickle
from pathlib import Path

import joblib
import numpy as np
import pytest

import motionfix as mf
from data_formats import smpl, vibe
from motionfix import rotations as rot
from motionfix.errors import FormatError

DATA = Path(__file__).parent / "data"
SAMPLE = DATA / "smpl_sample" / "sample.pkl"

#: The synthetic VIBE camera: centre (world, metres), image size and focal length (pixels). Level, looking along -z.
CAMERA_CENTRE = np.array([1.0, 1.2, 5.0])
WIDTH, HEIGHT, FOCAL = 1280.0, 720.0, 1100.0


def make_vibe_pickle(motion: mf.Motion, path: Path, keep=None, extra_tracks: int = 1) -> dict:
    """Write a VIBE-format joblib pickle that a perfect VIBE would output for ``motion`` seen by the camera above
    (:func:`data_formats.vibe.synthesize`), with frames ``keep`` only, plus shorter extra tracks."""
    track = vibe.synthesize(motion, CAMERA_CENTRE, focal_length=FOCAL, image_size=(WIDTH, HEIGHT))
    keep = np.arange(motion.n_frames) if keep is None else np.asarray(keep)
    track = {k: (v[keep] if isinstance(v, np.ndarray) else v) for k, v in track.items()}
    data = {1: track}
    for t in range(extra_tracks):  # a shorter second person
        data[2 + t] = {k: (v[:5] if isinstance(v, np.ndarray) else v) for k, v in track.items()}
    joblib.dump(data, path)
    return data


def _max_joint_error_deg(a: mf.Motion, b: mf.Motion, frames) -> dict[str, float]:
    out = {"root": float(np.degrees(rot.geodesic_angle(a.root_rotation[frames], b.root_rotation[frames])).max())}
    for k, v in a.joint_rotations.items():
        w = b.joint_rotations[k]
        out[k] = float(np.degrees(rot.geodesic_angle(v[frames], w[frames]) if v.ndim == 2
                                  else np.abs(v[frames] - w[frames])).max())
    return out


# ---- SMPL ----------------------------------------------------------------------------------------------------------

def test_smpl_sample_stays_upright_within_limits_and_on_the_floor():
    m = mf.load(SAMPLE)
    assert m.metadata["format"] == "smpl" and m.n_frames == 127
    up = m.kinematics.rotation("root")[:, :, 1]  # the pelvis's up axis in the world
    assert up[:, 1].min() > np.cos(np.radians(25))
    head_up = m.kinematics.position("neck")[:, 1] - m.kinematics.position("root")[:, 1]
    assert head_up.min() > 0.3  # the neck stays well above the pelvis
    for hinge in m.skeleton.revolute:
        lo, hi = m.skeleton.joint(hinge).limits
        a = m.joint_rotations[hinge]
        assert lo <= a.min() and a.max() <= hi
        assert m.metadata["fidelity"]["clamped_frames"][hinge] <= 0.1 * m.n_frames
    feet = m.kinematics.foot_points[..., 1]
    assert feet.min() == pytest.approx(0.0, abs=0.02)  # lowest foot point put on the floor (an assumption)
    assert 0.7 < np.median(m.root_position[:, 1]) < 1.0
    assert m.metadata["fidelity"]["mean_direction_error_deg"] < 3.0
    notes = " ".join(m.metadata["assumptions"])
    assert "30 fps" in notes and "y-up" in notes and "floor" in notes


def _amass(tmp_path, motion, **over):
    poses, trans = smpl.from_humanoid(motion, world="z-up")
    d = dict(poses=np.concatenate([poses[:, :66], np.zeros((motion.n_frames, 90))], axis=1), trans=trans,
             mocap_framerate=np.array(motion.fps), betas=np.zeros(16), gender=np.array("neutral"))
    d.update(over)
    p = tmp_path / "clip_poses.npz"
    np.savez(p, **{k: v for k, v in d.items() if v is not None})
    return p


@pytest.mark.parametrize("clip", ["walk", "cartwheel"])
def test_amass_npz_reads_back_the_clip(tmp_path, clip):
    m = mf.load(f"example:{clip}")
    out = mf.load(_amass(tmp_path, m))
    assert out.metadata["format"] == "amass" and out.fps == pytest.approx(m.fps)
    assert out.allclose(m, atol=1e-7)  # z-up world, floor kept, SMPL-H hands ignored
    assert any("SMPL-H" in a for a in out.metadata["assumptions"])


@pytest.mark.parametrize("over, message", [
    ({"poses": np.zeros((10, 50))}, "wrong shape"),
    ({"poses": None, "smpl_poses_typo": np.zeros((4, 72))}, "missing field"),
    ({"mocap_framerate": np.array(0.0)}, "mocap_framerate"),
    ({"mocap_framerate": np.array(1e6)}, "absurd"),
    ({"trans": np.zeros((3, 3))}, "trans"),
])
def test_amass_bad_fields_name_file_and_field(tmp_path, walk, over, message):
    p = _amass(tmp_path, walk, **over)
    with pytest.raises(FormatError, match=message) as e:
        mf.load(p, format="smpl")
    assert str(p) in str(e.value)


def test_smpl_pickle_missing_keys_and_nan(tmp_path):
    p = tmp_path / "bad.pkl"
    p.write_bytes(pickle.dumps({"smpl_trans": np.zeros((4, 3)), "smpl_poses_x": 1}))
    with pytest.raises(FormatError, match="smpl_poses|poses"):
        mf.load(p, format="smpl")
    poses = np.zeros((4, 72))
    poses[2, 5] = np.nan
    p.write_bytes(pickle.dumps({"smpl_poses": poses, "smpl_trans": np.zeros((4, 3))}))
    with pytest.raises(FormatError, match="frame 2"):
        mf.load(p)


# ---- VIBE ----------------------------------------------------------------------------------------------------------

def test_vibe_synthetic_reads_back_the_clip_with_gaps(tmp_path, walk):
    keep = np.r_[0:10, 14:walk.n_frames]  # frames 10-13 missing from the track
    p = tmp_path / "vibe_output.pkl"
    make_vibe_pickle(walk, p, keep=keep)
    m = mf.load(p, focal_length=FOCAL)  # the depth assumption given
    assert m.metadata["format"] == "vibe" and m.metadata["track"] == "1"  # the longest track
    assert m.n_frames == walk.n_frames
    np.testing.assert_array_equal(m.confidence, np.isin(np.arange(walk.n_frames), keep).astype(float))
    err = _max_joint_error_deg(walk, m, keep)
    assert max(err.values()) < 2.0, err
    err_all = _max_joint_error_deg(walk, m, slice(None))  # interpolated frames: slerp across a 4-frame gap
    assert max(err_all.values()) < 10.0, err_all
    cam = m.observations.camera
    centre = -cam.rotation.T @ cam.translation
    root_err = np.linalg.norm((m.root_position - centre) - (walk.root_position - CAMERA_CENTRE), axis=1)
    assert root_err[keep].max() < 0.05
    # the floor assumption recovers the camera height here (the clip's feet touch y = 0)
    assert centre[1] == pytest.approx(CAMERA_CENTRE[1], abs=0.05)
    # observations: joints3d in the world, 2D keypoints that the stated camera reproduces
    obs = m.observations
    np.testing.assert_allclose(obs.points3d["left_ankle"][keep] - centre,
                               walk.kinematics.position("left_ankle")[keep] - CAMERA_CENTRE, atol=1e-6)
    assert np.isnan(obs.points3d["left_ankle"][11]).all() and obs.points3d_confidence["left_ankle"][11] == 0
    for name in ("left_heel", "right_toe", "root", "neck"):
        uv = obs.keypoints2d[name][keep]
        np.testing.assert_allclose(cam.project(obs.points3d[name][keep]), uv, atol=1e-6)
    notes = " ".join(m.metadata["assumptions"])
    assert "focal length 1100" in notes and "weak-perspective" in notes and "180 degrees about x" in notes
    assert any("interpolated" in w for w in m.metadata["warnings"])
    assert len(m.metadata["fidelity"]["per_frame_deg"]) == m.n_frames


@pytest.mark.parametrize("compress", [3, ("gzip", 3), ("xz", 3)])
def test_vibe_compressed_by_joblib_is_recognised(tmp_path, walk, compress):
    p = tmp_path / "vibe_output.pkl"
    joblib.dump({1: vibe.synthesize(walk, CAMERA_CENTRE, focal_length=FOCAL, image_size=(WIDTH, HEIGHT))}, p,
                compress=compress)
    m = mf.load(p, focal_length=FOCAL)
    assert m.metadata["format"] == "vibe"
    assert max(_max_joint_error_deg(walk, m, slice(None)).values()) < 1e-6
    q = tmp_path / "smpl.pkl"
    joblib.dump({"smpl_poses": np.zeros((3, 72)), "smpl_trans": np.zeros((3, 3))}, q, compress=compress)
    assert mf.load(q).metadata["format"] == "smpl"


def test_vibe_default_focal_is_stated_and_changes_only_the_depth(tmp_path, walk):
    p = tmp_path / "vibe_output.pkl"
    make_vibe_pickle(walk, p)
    m = mf.load(p)
    f = np.hypot(WIDTH, HEIGHT)
    assert any(f"focal length {f:.0f} px assumed" in a for a in m.metadata["assumptions"])
    assert any("1280 x 720" in a for a in m.metadata["assumptions"])
    ref = mf.load(p, focal_length=FOCAL)
    assert _max_joint_error_deg(ref, m, slice(None))["left_knee"] < 1e-9
    cam, cam_ref = m.observations.camera, ref.observations.camera
    depth = (m.root_position - (-cam.rotation.T @ cam.translation))[:, 2]
    depth_ref = (ref.root_position - (-cam_ref.rotation.T @ cam_ref.translation))[:, 2]
    np.testing.assert_allclose(depth / depth_ref, f / FOCAL, rtol=0.01)  # the hips sit a little off the SMPL origin
    # the image hardly changes: the root projects to the same pixels through either camera (to perspective effects)
    np.testing.assert_allclose(cam.project(m.root_position), cam_ref.project(ref.root_position), atol=1.0)


def test_vibe_track_choice(tmp_path, walk):
    p = tmp_path / "vibe_output.pkl"
    make_vibe_pickle(walk, p, extra_tracks=1)
    assert mf.load(p, track=2).n_frames == 5
    assert mf.load(p, track="2").n_frames == 5
    with pytest.raises(FormatError, match="no track 7"):
        mf.load(p, track=7)


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.clear(), "no tracks"),
    (lambda d: d[1].update(pose=d[1]["pose"][:, :60]), "1.pose"),
    (lambda d: d[1].pop("orig_cam"), "1.orig_cam"),
    (lambda d: d[1].update(frame_ids=d[1]["frame_ids"][::-1].copy()), "strictly increasing"),
    (lambda d: d[1].update({k: v[:0] for k, v in d[1].items() if isinstance(v, np.ndarray)}), "no frames"),
    (lambda d: d[1]["orig_cam"].__setitem__((3, 0), -1.0), "positive"),
    (lambda d: d.update({1: [1, 2]}), "expected a dict"),
])
def test_vibe_bad_input_names_file_and_field(tmp_path, walk, mutate, message):
    p = tmp_path / "vibe_output.pkl"
    d = make_vibe_pickle(walk, p, extra_tracks=0)
    mutate(d)
    joblib.dump(d, p)
    with pytest.raises(FormatError, match=message) as e:
        mf.load(p, format="vibe")
    assert str(p) in str(e.value)


def test_vibe_truncated_file(tmp_path, walk):
    p = tmp_path / "vibe_output.pkl"
    make_vibe_pickle(walk, p)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="truncated"):
        mf.load(p)
