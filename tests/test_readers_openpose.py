"""OpenPose folders: real BODY_25 / BODY_25B frames with several people, main-person tracking, attaching the
keypoints to a motion, and bad input."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import motionfix as mf
from data_formats import openpose
from motionfix.errors import FormatError

DATA = Path(__file__).parent / "data"
TREADMILL = DATA / "openpose_treadmill" / "json_27"
BALANCING = DATA / "pose2sim_balancing" / "cam01_json"


def _people_per_frame(folder):
    return [len(openpose._read_people(f)) for f in openpose._frame_files(folder)]


def test_treadmill_body25_main_person_is_tracked_through_extra_detections():
    counts = _people_per_frame(TREADMILL)
    assert max(counts) >= 2  # the folder really has frames with a second detection
    k = openpose.load(TREADMILL)
    assert k.model == "BODY_25" and k.n_frames == 20 and k.names == openpose.BODY_25
    hip = k.point("mid_hip")
    assert np.isfinite(hip).all()  # the main person is found in every frame
    assert np.linalg.norm(np.diff(hip, axis=0), axis=1).max() < 30.0  # no jump to another person (pixels)
    # the chosen person is the large, confident one in every frame with several detections
    for t, f in enumerate(openpose._frame_files(TREADMILL)):
        people = openpose._read_people(f)
        sizes = [np.ptp(a[a[:, 2] > 0.05, 1]) for a in people]
        best = people[int(np.argmax(sizes))]
        hip = openpose.BODY_25.index("mid_hip")
        np.testing.assert_allclose(k.points[t, hip], best[hip, :2])
    assert k.confidence.max() <= 1.0 and (k.confidence > 0).mean() > 0.8


def test_balancing_body25b_is_detected_and_tracked():
    counts = _people_per_frame(BALANCING)
    assert min(counts) >= 2
    k = openpose.load(BALANCING, fps=60)
    assert k.model == "BODY_25B" and k.fps == 60 and k.n_frames == 20
    forced = openpose.load(BALANCING, fps=60, model="BODY_25B")
    np.testing.assert_array_equal(np.nan_to_num(k.points), np.nan_to_num(forced.points))
    ankle = k.point("left_ankle")
    assert np.isfinite(ankle).all() and np.linalg.norm(np.diff(ankle, axis=0), axis=1).max() < 30.0
    pts, conf = k.humanoid()
    assert {"root", "left_hip", "right_ankle", "left_heel", "right_toe"} <= set(pts)
    np.testing.assert_allclose(pts["root"], 0.5 * (pts["left_hip"] + pts["right_hip"]))
    other = openpose.load(BALANCING, fps=60, person=1)
    assert np.nanmean(np.abs(other.point("left_ankle") - ankle)) > 50  # a different person


def _write_frames(folder: Path, frames):
    folder.mkdir()
    for t, people in enumerate(frames):
        doc = {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": p.ravel().tolist()}
                                          for p in people]}
        (folder / f"clip_{t:012d}_keypoints.json").write_text(json.dumps(doc))


def _person(centre, rng, size=300.0):
    """A random BODY_25 detection (neck between the shoulders, mid hip between the hips)."""
    k = {n: i for i, n in enumerate(openpose.BODY_25)}
    a = np.zeros((25, 3))
    a[:, :2] = centre + rng.uniform(-0.5, 0.5, size=(25, 2)) * size
    a[:, 2] = 0.9
    a[k["neck"], :2] = 0.5 * (a[k["right_shoulder"], :2] + a[k["left_shoulder"], :2])
    a[k["mid_hip"], :2] = 0.5 * (a[k["right_hip"], :2] + a[k["left_hip"], :2])
    return a


def test_tracking_follows_a_person_whose_list_position_changes(tmp_path):
    rng = np.random.default_rng(0)
    a0, b0 = _person(np.array([300.0, 400.0]), rng), _person(np.array([900.0, 400.0]), rng, size=200)
    frames = []
    for t in range(12):
        a, b = a0.copy(), b0.copy()
        a[:, 0] += 5 * t
        b[:, 0] -= 5 * t
        frames.append([a, b] if t % 2 else [b, a])
    frames[6] = [frames[6][0]] if frames[6][0][0, 0] < 600 else [frames[6][1]]  # B missing in one frame
    _write_frames(tmp_path / "kp", frames)
    k = openpose.load(tmp_path / "kp")
    assert k.model == "BODY_25"
    expected = a0[openpose.BODY_25.index("mid_hip"), 0] + 5 * np.arange(12)
    np.testing.assert_allclose(k.point("mid_hip")[:, 0], expected)


def test_attach_keypoints_to_a_motion(walk, tmp_path):
    rng = np.random.default_rng(1)
    _write_frames(tmp_path / "kp", [[_person(np.array([400.0, 300.0]), rng)] for _ in range(walk.n_frames + 5)])
    k = openpose.load(tmp_path / "kp", fps=walk.fps)
    cam = mf.Camera(np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]]))
    m = openpose.attach_keypoints(walk, k, cam, offset=2)
    obs = m.observations
    assert obs.camera is cam
    np.testing.assert_array_equal(obs.keypoints2d["left_ankle"], k.point("left_ankle")[2:2 + walk.n_frames])
    assert obs.keypoints2d_confidence["left_heel"].shape == (walk.n_frames,)
    assert m.metadata["keypoints2d_source"] == str(tmp_path / "kp")
    with pytest.raises(ValueError, match="outside"):
        openpose.attach_keypoints(walk, k, cam, offset=10)
    slow = openpose.load(tmp_path / "kp", fps=10)
    with pytest.raises(ValueError, match="fps"):
        openpose.attach_keypoints(walk, slow, cam)


def test_motionfix_load_of_a_folder_explains_what_to_do():
    with pytest.raises(FormatError, match="attach_keypoints"):
        mf.load(TREADMILL)


def test_bad_folders(tmp_path):
    with pytest.raises(FileNotFoundError):
        openpose.load(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FormatError, match="no .*json"):
        openpose.load(tmp_path / "empty")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "a_keypoints.json").write_text('{"people": [{"pose_keypoints_2d": [1, 2')
    with pytest.raises(FormatError, match="invalid JSON") as e:
        openpose.load(bad)
    assert "a_keypoints.json" in str(e.value)
    (bad / "a_keypoints.json").write_text('{"people": [{"pose_keypoints_2d": [1, 2, 3, 4]}]}')
    with pytest.raises(FormatError, match="expected 75"):
        openpose.load(bad)
    (bad / "a_keypoints.json").write_text('{"people": []}')
    with pytest.raises(FormatError, match="no person"):
        openpose.load(bad)
    with pytest.raises(ValueError, match="model"):
        openpose.load(TREADMILL, model="COCO_18")
