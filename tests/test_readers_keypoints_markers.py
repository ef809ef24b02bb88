"""3D-keypoint lifters (MotionBERT, MHFormer), TRC markers (OpenCap, Pose2Sim), camera calibrations (Qualisys,
TOML, JSON), AlphaPose 2D keypoints and Detectron2's per-class 2D files: real samples in tests/data, bad input."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import motionfix as mf
from data_formats import alphapose, camera, find_format, openpose, trc, videopose3d
from motionfix.errors import FormatError

from test_readers_estimators import assert_upright_on_ground, head_position

DATA = Path(__file__).parent / "data"
MOTIONBERT = DATA / "motionbert_cycling" / "X3D_unsmoothed.npy"
MHFORMER = DATA / "mhformer_turnbody" / "output_keypoints_3d.npz"
OPENCAP = DATA / "opencap_walk" / "walk_first120.trc"
POSE2SIM = DATA / "pose2sim_balancing" / "S00_P00_T01_BalancingTrial_0-100.trc"
QCA = DATA / "pose2sim_balancing" / "Calib.qca.txt"
ALPHAPOSE = DATA / "alphapose_halpe" / "alphapose-results.json"


@pytest.mark.parametrize("path, fmt", [(MOTIONBERT, "motionbert"), (MHFORMER, "mhformer")])
def test_lifters_read_upright_with_an_absent_root(path, fmt):
    assert find_format(path) == fmt
    m = mf.load(path)
    assert m.metadata["format"] == fmt and m.metadata["root"] == "absent" and m.fps == 30
    np.testing.assert_allclose(m.root_position[:, [0, 2]], 0.0)
    assert np.ptp(m.root_position[:, 1]) == 0  # held at a constant height
    assert_upright_on_ground(m, median_foot=0.12)
    # bones at the humanoid's lengths: the observed knee lies where the humanoid's knee is
    np.testing.assert_allclose(m.observations.points3d["left_knee"], m.kinematics.position("left_knee"), atol=1e-6)


def test_motionbert_is_told_from_videopose3d_by_name_and_format_overrides(tmp_path):
    p = tmp_path / "pose.npy"
    p.write_bytes(MOTIONBERT.read_bytes())
    assert find_format(p) == "videopose3d"
    assert mf.load(p, format="motionbert").metadata["format"] == "motionbert"
    a, b = mf.load(p), mf.load(MOTIONBERT)
    for k in a.skeleton.revolute:  # the same IK either way
        np.testing.assert_allclose(a.joint_rotations[k], b.joint_rotations[k])


def test_bad_lifter_files(tmp_path):
    np.save(tmp_path / "X3D.npy", np.zeros((10, 16, 3)))
    with pytest.raises(FormatError, match="wrong shape"):
        mf.load(tmp_path / "X3D.npy")
    np.savez(tmp_path / "out.npz", reconstruction=np.zeros((10, 17, 2)))
    with pytest.raises(FormatError, match="wrong shape") as e:
        mf.load(tmp_path / "out.npz")
    assert e.value.field == "reconstruction" and str(tmp_path / "out.npz") in str(e.value)
    np.savez(tmp_path / "zero.npz", reconstruction=np.zeros((10, 17, 3)))
    with pytest.raises(FormatError, match="no frame"):
        mf.load(tmp_path / "zero.npz")
    np.savez(tmp_path / "obj.npz", reconstruction=np.array([{"a": 1}], dtype=object))
    with pytest.raises(FormatError, match="object arrays"):
        mf.load(tmp_path / "obj.npz", format="mhformer")


@pytest.mark.parametrize("path", [OPENCAP, POSE2SIM])
def test_trc_markers_read_upright_in_the_world(path):
    m = mf.load(path)
    assert m.metadata["format"] == "trc" and m.metadata["root"] == "world" and m.fps == 60
    assert_upright_on_ground(m)
    assert all(v == 0 for v in m.metadata["fidelity"]["clamped_frames"].values())


def test_opencap_walk_moves_at_walking_speed():
    m = mf.load(OPENCAP)
    h = m.root_position[:, [0, 2]]
    assert 1.0 < np.linalg.norm(h[-1] - h[0]) / m.duration < 2.0  # the subject walks at about 1.4 m/s
    assert any("r.ASIS_study" not in a and "markers used" in a for a in m.metadata["assumptions"])


def test_trc_units_missing_markers_and_bad_files(tmp_path):
    markers, rate, _ = trc.read_markers(POSE2SIM)
    mm = trc.save_markers(tmp_path / "mm.trc", markers, rate, units="mm")
    a, b = mf.load(POSE2SIM), mf.load(mm)
    np.testing.assert_allclose(a.root_position, b.root_position, atol=1e-5)
    gappy = {k: v.copy() for k, v in markers.items()}
    gappy["LKnee"][10:13] = np.nan
    m = mf.load(trc.save_markers(tmp_path / "gap.trc", gappy, rate))
    assert list(np.flatnonzero(m.confidence == 0)) == [10, 11, 12]
    no_knee = {k: v for k, v in markers.items() if k != "LKnee"}
    with pytest.raises(FormatError, match="no marker for") as e:
        mf.load(trc.save_markers(tmp_path / "noknee.trc", no_knee, rate))
    assert "left_knee" in str(e.value)
    text = POSE2SIM.read_text().splitlines()
    for i, line, message in ((2, text[2].replace("\tm\t", "\tfurlong\t"), "unknown units"),
                             (2, text[2].replace("60\t60", "0\t60", 1), "frame rate"),
                             (7, text[7].replace(text[7].split("\t")[3], "abc", 1), "not a number"),
                             (0, "hello", "not a TRC")):
        bad = list(text)
        bad[i] = line
        (tmp_path / "bad.trc").write_text("\n".join(bad))
        with pytest.raises(FormatError, match=message) as e:
            mf.load(tmp_path / "bad.trc")
        assert str(tmp_path / "bad.trc") in str(e.value)


def test_qualisys_cameras_reproject_the_triangulated_markers_onto_the_keypoints():
    cams = camera.load_cameras(QCA, world="pose2sim")
    assert list(cams) == ["cam_01", "cam_02", "cam_03", "cam_04"]
    c = camera.load_camera(QCA, "cam_01", world="pose2sim")
    assert isinstance(c, mf.motion.Camera) and (c.width, c.height) == (1088, 1920)
    markers, _, _ = trc.read_markers(POSE2SIM)
    kp = openpose.load(DATA / "pose2sim_balancing" / "cam01_json")
    for marker, name in (("RKnee", "right_knee"), ("LWrist", "left_wrist"), ("RAnkle", "right_ankle"),
                         ("LShoulder", "left_shoulder")):
        err = np.linalg.norm(c.project(markers[marker][:kp.n_frames]) - kp.point(name), axis=1)
        assert np.nanmedian(err) < 25, f"{marker}: {np.nanmedian(err):.1f} px"
    with pytest.raises(FormatError, match="4 cameras"):
        camera.load_camera(QCA)
    with pytest.raises(FormatError, match="no camera 'cam_09'"):
        camera.load_camera(QCA, "cam_09")


def _toml_of(cams: dict) -> str:
    from motionfix import rotations as rot

    out = []
    for name, c in cams.items():
        rv = rot.to_rotvec(rot.from_matrix(c.rotation))
        out += [f"[{name}]", f'name = "{name}"', f"size = [ {c.width:.1f}, {c.height:.1f}]",
                "matrix = [ " + ", ".join("[ " + ", ".join(f"{v!r}" for v in row) + "]"
                                          for row in c.intrinsics.tolist()) + "]",
                "distortions = [ -0.04, 0.13, 0.0, 0.0]",
                "rotation = [ " + ", ".join(repr(float(v)) for v in rv) + "]",
                "translation = [ " + ", ".join(repr(float(v)) for v in c.translation) + "]", "fisheye = false", ""]
    return "\n".join(out + ["[metadata]", "adjusted = false", "error = 0.0", ""])


def test_toml_and_json_calibrations(tmp_path):
    cams = camera.load_cameras(QCA)
    (tmp_path / "Calib.toml").write_text(_toml_of(cams))
    toml = camera.load_cameras(tmp_path / "Calib.toml", details=True)
    assert list(toml) == list(cams) and toml["cam_02"][1]["distortion"][:2] == [-0.04, 0.13]
    c0 = cams["cam_02"]
    one = {"name": "cam_02", "K": c0.intrinsics.tolist(), "R": c0.rotation.tolist(),
           "t": (1000 * c0.translation).tolist(), "units": "mm", "width": c0.width, "height": c0.height}
    (tmp_path / "cam.json").write_text(json.dumps(one))
    (tmp_path / "rig.json").write_text(json.dumps({"cameras": {"a": {**one, "t": c0.translation.tolist()}}}))
    for c in (toml["cam_02"][0], camera.load_camera(tmp_path / "cam.json"), camera.load_camera(tmp_path / "rig.json")):
        np.testing.assert_allclose(c.intrinsics, c0.intrinsics)
        np.testing.assert_allclose(c.rotation, c0.rotation, atol=1e-9)
        np.testing.assert_allclose(c.translation, c0.translation, atol=1e-9)
        assert (c.width, c.height) == (c0.width, c0.height)
    up = camera.load_camera(tmp_path / "cam.json", world="z-up")
    x = np.array([0.3, -0.2, 1.1])  # a z-up world point seen the same after the world turns y-up
    np.testing.assert_allclose(up.project(mf.retarget.axis_conversion("z-up") @ x), c0.project(x))
    for text, message, field in (
            ({**one, "K": [[1, 0], [0, 1]]}, "wrong shape", "cam_02.matrix"),
            ({**one, "R": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]}, "not a rotation", "cam_02.rotation"),
            ({k: v for k, v in one.items() if k != "t"}, "missing field", "cam_02.translation")):
        (tmp_path / "bad.json").write_text(json.dumps(text))
        with pytest.raises(FormatError, match=message) as e:
            camera.load_camera(tmp_path / "bad.json")
        assert e.value.field == field and str(tmp_path / "bad.json") in str(e.value)
    (tmp_path / "bad.qca.txt").write_text("<calibration><cameras/></calibration>")
    with pytest.raises(FormatError, match="no <cameras>"):
        camera.load_camera(tmp_path / "bad.qca.txt")


def test_alphapose_halpe_keypoints_track_the_main_person():
    assert find_format(ALPHAPOSE) == "alphapose"
    k = alphapose.load(ALPHAPOSE, fps=25)
    assert k.model == "HALPE_26" and k.n_frames == 150 and k.fps == 25 and len(k.names) == 26
    assert (k.confidence.sum(axis=1) > 0).all()
    pts, conf = k.humanoid()
    assert {"root", "neck", "left_heel", "right_toe", "left_ankle"} <= set(pts)
    # image y grows downwards: the neck above the hips, the ankles below
    assert np.nanmedian(pts["neck"][:, 1]) < np.nanmedian(pts["root"][:, 1]) < np.nanmedian(pts["left_ankle"][:, 1])
    with pytest.raises(FormatError, match="2D keypoints"):
        mf.load(ALPHAPOSE)


def test_alphapose_tracks_bad_files_and_attach(tmp_path):
    rng = np.random.default_rng(0)
    dets = []
    for t in range(6):
        for idx, x0 in ((1, 100.0), (2, 400.0)):
            if idx == 2 and t > 3:
                continue
            kp = np.column_stack([x0 + rng.uniform(0, 50, 17), rng.uniform(0, 300, 17), np.full(17, 0.8)])
            dets.append({"image_id": f"{t}.jpg", "category_id": 1, "keypoints": kp.ravel().tolist(),
                         "score": 2.0, "idx": idx})
    (tmp_path / "a.json").write_text(json.dumps(dets))
    k = alphapose.load(tmp_path / "a.json")
    assert k.model == "COCO" and k.n_frames == 6 and np.nanmax(k.points[..., 0]) < 200  # idx 1: most frames
    two = alphapose.load(tmp_path / "a.json", track=2)
    assert (two.confidence[4:] == 0).all() and np.nanmin(two.points[..., 0]) >= 400
    with pytest.raises(FormatError, match="no track 9"):
        alphapose.load(tmp_path / "a.json", track=9)
    walk = mf.load("example:walk").slice(0, 6)
    cam = mf.motion.Camera(np.array([[1000.0, 0, 320], [0, 1000, 240], [0, 0, 1]]))
    att = openpose.attach_keypoints(walk, k.__class__(k.names, k.points, k.confidence, walk.fps, k.model), cam)
    assert "left_ankle" in att.observations.keypoints2d
    for content, message in (({"a": 1}, "list of detections"), ([], "no detections"),
                             ([{"image_id": "0.jpg", "keypoints": [1.0] * 50}], "50 values"),
                             ([{"keypoints": [1.0] * 51}], "missing field")):
        (tmp_path / "b.json").write_text(json.dumps(content))
        with pytest.raises(FormatError, match=message) as e:
            alphapose.load(tmp_path / "b.json")
        assert str(tmp_path / "b.json") in str(e.value)


def test_detectron2_per_class_box_lists(tmp_path):
    """infer_video_d2.py writes Detectron1-style [[], person] lists per frame (the 2D reader used to crash)."""
    n = 5
    boxes = np.empty((n, 2), dtype=object)
    kps = np.empty((n, 2), dtype=object)
    rng = np.random.default_rng(1)
    truth = rng.uniform(0, 500, size=(n, 2, 17))
    for t in range(n):
        boxes[t, 0], kps[t, 0] = [], []
        if t == 2:  # nobody detected
            boxes[t, 1], kps[t, 1] = [], []
            continue
        boxes[t, 1] = np.array([[0, 0, 10, 10, 0.3], [0, 0, 90, 90, 0.9]])
        k = np.zeros((2, 4, 17))
        k[1, :2] = truth[t]
        k[1, 3] = 0.7
        kps[t, 1] = k
    np.savez_compressed(tmp_path / "d2.npz", boxes=boxes, keypoints=kps, segments=np.empty((n, 2), dtype=object),
                        metadata={"w": 640, "h": 480})
    d = videopose3d.load_2d(tmp_path / "d2.npz")
    ok = np.arange(n) != 2
    np.testing.assert_allclose(d.points[ok], np.swapaxes(truth[ok], 1, 2))
    assert (d.confidence[2] == 0).all() and d.image_size == (640, 480)


@pytest.mark.parametrize("path", [OPENCAP, MHFORMER, MOTIONBERT], ids=["opencap", "mhformer", "motionbert"])
def test_clean_converges_on_real_markers_and_keypoints(path):
    """The full clean (kinematic and dynamics stages) on real samples of the TRC and lifter readers."""
    import trajopt

    m = mf.load(path).slice(0, 120)
    r = trajopt.clean(m)
    assert r.status == "converged"
    fk = r.motion.kinematics
    assert (head_position(r.motion)[:, 1] > fk.position("root")[:, 1]).all()
    assert fk.foot_points[..., 1].min() > -0.01
