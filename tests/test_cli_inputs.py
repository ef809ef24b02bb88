"""Reader options on every command (motionfix.app.inputs): --track all, --fps, --keypoints/--camera, --to, --limit,
--debug after the subcommand."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import motionfix as mf
from data_formats import vibe
from motionfix.app.cli import main
from motionfix.app.inputs import default_camera, output_for_track

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def two_person_vibe(tmp_path_factory):
    joblib = pytest.importorskip("joblib")
    walk = mf.load("example:walk")
    tracks = {1: vibe.synthesize(walk, (0.0, 1.2, 4.0)), 7: vibe.synthesize(walk.slice(0, 30), (0.5, 1.2, 5.0))}
    path = tmp_path_factory.mktemp("vibe") / "vibe_output.pkl"
    joblib.dump(tracks, path)
    return path


def test_output_names_per_track():
    assert output_for_track(Path("out/walk.txt"), None) == Path("out/walk.txt")
    assert output_for_track(Path("out/walk.txt"), 3) == Path("out/walk.track3.txt")
    assert output_for_track(Path("w.bvh"), "a/b") == Path("w.tracka_b.bvh")


def test_convert_track_all_writes_one_file_per_track(two_person_vibe, tmp_path, capsys):
    out = tmp_path / "people.txt"
    assert main(["convert", str(two_person_vibe), str(out), "--track", "all"]) == 0
    a, b = mf.load(tmp_path / "people.track1.txt"), mf.load(tmp_path / "people.track7.txt")
    assert (a.n_frames, b.n_frames) == (39, 30)
    assert main(["convert", str(two_person_vibe), str(tmp_path / "one.txt"), "--track", "7"]) == 0
    assert mf.load(tmp_path / "one.txt").n_frames == 30
    # a one-person format has no tracks to list; a one-motion command refuses --track all
    assert main(["convert", "example:walk", str(tmp_path / "x.txt"), "--track", "all"]) == 1
    assert "hold one person" in capsys.readouterr().err
    assert main(["track", str(two_person_vibe), "--track", "all", "--seconds", "0.1"]) == 1
    assert "--track all is not supported by track" in capsys.readouterr().err


def test_fps_is_the_source_rate_and_checked(tmp_path, capsys):
    lifter = DATA / "motionbert_cycling" / "X3D_unsmoothed.npy"
    assert main(["info", str(lifter), "--fps", "25"]) == 0
    assert "25" in capsys.readouterr().out
    assert mf.load(lifter, fps=25).fps == 25
    assert main(["info", "example:walk", "--fps", "25"]) == 1  # DeepMimic files store their rate
    assert "do not apply to deepmimic" in capsys.readouterr().err
    assert main(["info", str(lifter), "--fps", "-3"]) == 1
    assert "positive" in capsys.readouterr().err


def test_to_picks_the_writer_and_batch_uses_it(tmp_path):
    assert main(["convert", "example:walk", str(tmp_path / "walk.npz"), "--to", "isaaclab"]) == 0
    with np.load(tmp_path / "walk.npz") as z:
        assert "dof_positions" in z.files and "poses" not in z.files
    assert main(["convert", "example:walk", str(tmp_path / "walk_amass.npz")]) == 0
    with np.load(tmp_path / "walk_amass.npz") as z:
        assert "poses" in z.files
    clips = tmp_path / "clips"
    clips.mkdir()
    (clips / "walk.txt").write_bytes(mf.example_path("walk").read_bytes())
    out = tmp_path / "batch"
    assert main(["batch", str(clips), "-o", str(out), "--engine", "serial", "--cleaner",
                 "motionfix.baselines:savgol", "--to", "bvh", "--no-index"]) == 0
    assert mf.load(out / "walk.bvh").n_frames == 39
    record = json.loads((out / "manifest.jsonl").read_text().splitlines()[-1])
    assert record["status"] == "ok"
    assert main(["batch", str(clips), "-o", str(out), "--track", "all"]) == 1


def test_keypoints_with_a_default_camera_are_fitted(tmp_path):
    """2D keypoints projected from the walk through a known camera: the default camera (focal length the image
    diagonal, pose by PnP) reprojects the motion onto them within a few pixels, and says what it guessed."""
    from data_formats.openpose import BODY_25, TO_HUMANOID, Keypoints2D

    walk = mf.load("example:walk")
    w, h = 1280, 720
    f = float(np.hypot(w, h))
    k = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    cam = mf.Camera(k, np.diag([1.0, -1.0, -1.0]), np.array([0.0, 1.0, 4.0]), w, h)
    points = np.full((walk.n_frames, len(BODY_25), 2), np.nan)
    conf = np.zeros((walk.n_frames, len(BODY_25)))
    fk = walk.kinematics
    for i, name in enumerate(BODY_25):
        joint = TO_HUMANOID.get(name)
        if joint in walk.skeleton:
            points[:, i] = cam.project(np.asarray(fk.position(joint)))
            conf[:, i] = 0.9
    kp = Keypoints2D(BODY_25, points, conf, walk.fps, "BODY_25", (), (w, h), {"source": "synthetic"})
    guessed, note = default_camera(walk, kp)
    err = np.linalg.norm(guessed.project(np.asarray(fk.position("left_ankle"))) - cam.project(
        np.asarray(fk.position("left_ankle"))), axis=1)
    assert np.median(err) < 3.0
    assert "focal length 1469 px (the image diagonal)" in note and "image 1280x720" in note
    with pytest.raises(ValueError, match="fewer than 6"):
        default_camera(walk, Keypoints2D(BODY_25, points * np.nan, conf * 0, walk.fps, "BODY_25", (), (w, h),
                                         {"source": "empty"}))


def test_keypoints_folder_on_the_command_line(tmp_path, capsys):
    folder = DATA / "openpose_treadmill" / "json_27"
    n = len(list(folder.glob("*.json")))
    src = mf.load("example:walk").slice(0, n)
    mf.save(src, tmp_path / "short.txt")
    assert main(["info", str(tmp_path / "short.txt"), "--keypoints", str(folder)]) == 0
    assert "keypoint camera guessed" in capsys.readouterr().out
    assert main(["info", str(tmp_path / "short.txt"), "--camera", "c.toml"]) == 1
    assert "--camera is the camera of --keypoints" in capsys.readouterr().err


def test_limit_flag_and_debug_after_the_subcommand(capsys):
    assert main(["info", "example:walk", "--limit", "max_frames=10"]) == 1
    err = capsys.readouterr().err
    assert "max_frames=10" in err and err.count("\n") == 1
    assert main(["info", "example:walk", "--limit", "max_frames=100"]) == 0
    capsys.readouterr()
    with pytest.raises(Exception, match="max_frames"):
        main(["info", "example:walk", "--limit", "max_frames=10", "--debug"])  # the traceback, not one line


def test_a_format_without_a_frame_rate_warns_until_it_is_declared():
    lifter = DATA / "motionbert_cycling" / "X3D_unsmoothed.npy"
    warned = " ".join(mf.load(lifter).metadata["warnings"])
    assert "stores no frame rate: 30 fps assumed" in warned and "--fps" in warned
    assert not any("frame rate" in w for w in mf.load(lifter, fps=25).metadata["warnings"])
    assert not any("frame rate" in w for w in mf.load("example:walk").metadata.get("warnings", ()))
