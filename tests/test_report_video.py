"""``--video``: the side-by-side skeleton video (OpenCV VP8 .webm), and keypoints reprojected onto a source video."""
from __future__ import annotations

import numpy as np
import pytest

import motionfix as mf
from motionfix.noise import corrupt
from motionfix.video import VideoConfig, write_video

cv2 = pytest.importorskip("cv2")


def read_frames(path):
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    return frames


def hue_mask(img, lo, hi, min_sat=90):
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    return (hsv[..., 0] >= lo) & (hsv[..., 0] <= hi) & (hsv[..., 1] >= min_sat) & (hsv[..., 2] >= 80)


def test_side_by_side_webm(tmp_path, walk):
    before = corrupt(walk, seed=2)
    out = write_video(before, walk, tmp_path / "walk.webm", config=VideoConfig(panel_size=(320, 320)))
    frames = read_frames(out)
    assert len(frames) == walk.n_frames
    assert frames[0].shape == (320, 640, 3)
    # before (orange, hue ~5-15 in OpenCV's 0-180 scale) on the left, after (blue, hue ~100-115) on the right
    f = frames[10]
    left, right = f[:, :320], f[:, 320:]
    assert hue_mask(left, 0, 20).sum() > 200 and hue_mask(left, 95, 120).sum() < 20
    assert hue_mask(right, 95, 120).sum() > 200 and hue_mask(right, 0, 20).sum() < 20
    # the figure moves: frames differ
    assert np.abs(frames[0].astype(int) - frames[20].astype(int)).mean() > 0.5
    assert not list(tmp_path.glob(".walk.webm.*"))  # no temporary file left behind


def _camera():
    # a camera 4 m in front of the walk (+z side), at 1 m height, looking down -z (camera y points down)
    rot = np.diag([1.0, -1.0, -1.0])
    centre = np.array([0.6, 1.0, 4.0])
    return mf.Camera(np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), rot, -rot @ centre, 640, 480)


def test_keypoints_reprojected_onto_source_video(tmp_path, walk):
    cam = _camera()
    # a grey source video (no saturated colour of its own) at the motion's frame rate
    src = tmp_path / "source.avi"
    w = cv2.VideoWriter(str(src), cv2.VideoWriter_fourcc(*"MJPG"), walk.fps, (640, 480))
    for t in range(walk.n_frames):
        w.write(np.full((480, 640, 3), 90 + t, np.uint8))
    w.release()
    fk = walk.kinematics
    kp = {name: cam.project(fk.position(name)) for name in ("left_ankle", "right_ankle", "neck", "root")}
    after = walk.replace(observations=mf.Observations(keypoints2d=kp, camera=cam))
    out = write_video(corrupt(walk, seed=4), after, tmp_path / "overlay.webm", source_video=src,
                      config=VideoConfig(panel_size=(320, 320)))
    frames = read_frames(out)
    assert len(frames) == walk.n_frames and frames[0].shape == (320, 960, 3)
    scale, oy = 320 / 640, (320 - 240) // 2  # the 640x480 source letterboxed into the 320x320 panel
    for t in (5, 25):
        panel = frames[t][:, :320]
        blue = hue_mask(panel, 95, 120)  # the cleaned joints, projected, drawn as lines
        assert blue.sum() > 100
        ys, xs = np.nonzero(blue)
        expect = cam.project(fk.positions[t]) * scale + np.array([0, oy])
        assert abs(xs.mean() - expect[:, 0].mean()) < 12 and abs(ys.mean() - expect[:, 1].mean()) < 25
        # the observed keypoints are drawn as yellow-orange rings around their pixel positions
        yellow = hue_mask(panel, 20, 35)
        for name in kp:
            u, v = kp[name][t] * scale + np.array([0, oy])
            win = yellow[int(v) - 8:int(v) + 9, int(u) - 8:int(u) + 9]
            assert win.sum() > 5, f"no keypoint ring at {name} in frame {t}"


def test_bad_video_requests(tmp_path, walk):
    with pytest.raises(ValueError, match="unsupported video extension"):
        write_video(walk, walk, tmp_path / "x.gif")
    with pytest.raises(FileNotFoundError, match="no such video"):
        write_video(walk, walk, tmp_path / "x.webm", source_video=tmp_path / "missing.mp4")
    src = tmp_path / "s.avi"
    w = cv2.VideoWriter(str(src), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    w.write(np.zeros((48, 64, 3), np.uint8))
    w.release()
    with pytest.raises(ValueError, match="no camera"):
        write_video(walk, walk, tmp_path / "x.webm", source_video=src)
    with pytest.raises(ValueError, match="frames"):
        write_video(walk, walk.slice(0, 10), tmp_path / "x.webm")
    with pytest.raises(ValueError, match="panel_size"):
        VideoConfig(panel_size=(33, 100))
    assert not (tmp_path / "x.webm").exists()
