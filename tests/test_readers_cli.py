"""Every reader's output goes through ``motionfix info`` and ``motionfix convert IN out.txt``, and PyBullet plays the
DeepMimic file: its own loader reads it and the simulated humanoid, reset to its frames, has our FK's link frames."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import motionfix as mf
from motionfix.app.cli import main

DATA = Path(__file__).parent / "data"


def _vibe(tmp_path, walk):
    from test_readers_smpl_vibe import make_vibe_pickle

    p = tmp_path / "vibe_output.pkl"
    make_vibe_pickle(walk, p)
    return p


def _amass(tmp_path, walk):
    from data_formats import smpl

    poses, trans = smpl.from_humanoid(walk, world="z-up")
    p = tmp_path / "walk_poses.npz"
    np.savez(p, poses=poses, trans=trans, mocap_framerate=np.array(walk.fps))
    return p


def _videopose3d(tmp_path, walk):
    from test_readers_videopose3d import h36m_from_motion

    p = tmp_path / "walk_3d.npy"
    np.save(p, h36m_from_motion(walk))
    return p


def _humanoid_bvh(tmp_path, walk):
    return mf.save(walk, tmp_path / "walk.bvh")


SOURCES = {
    "smpl_pickle": lambda tmp, walk: DATA / "smpl_sample" / "sample.pkl",
    "amass": _amass,
    "vibe": _vibe,
    "videopose3d": _videopose3d,
    "cmu_bvh": lambda tmp, walk: DATA / "cmu_walk" / "02_01_first180.bvh",
    "humanoid_bvh": _humanoid_bvh,
}


@pytest.mark.parametrize("name", sorted(SOURCES))
def test_reader_output_passes_info_and_convert_and_plays_in_pybullet(tmp_path, walk, bullet, capsys, name):
    src = SOURCES[name](tmp_path, walk)
    assert main(["info", str(src)]) == 0
    text = capsys.readouterr().out
    assert "deepmimic_humanoid" in text and "frames:" in text
    assert main(["info", "--json", str(src)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] > 1 and summary["assumptions"]
    out = tmp_path / "out.txt"
    assert main(["convert", str(src), str(out)]) == 0
    capsys.readouterr()
    motion = mf.load(src)
    back = mf.load(out)
    assert back.allclose(motion, atol=1e-9)

    from rl.pybullet_reference import import_pybullet_deepmimic

    mcd = import_pybullet_deepmimic("env.motion_capture_data").MotionCaptureData()
    mcd.Load(str(out))
    assert mcd.NumFrames() == motion.n_frames
    assert mcd.KeyFrameDuraction() == pytest.approx(motion.dt)
    fk = back.kinematics
    for frame in (0, motion.n_frames // 2, motion.n_frames - 1):
        bullet.reset(back, frame)
        for link in ("left_ankle", "right_wrist", "neck", "left_knee"):
            pos, _ = bullet.link_frame(link)
            np.testing.assert_allclose(pos, fk.position(link)[frame], atol=1e-6)


def test_convert_to_bvh_from_another_reader(tmp_path):
    src = DATA / "smpl_sample" / "sample.pkl"
    out = tmp_path / "sample.bvh"
    assert main(["convert", str(src), str(out)]) == 0
    assert mf.load(out).allclose(mf.load(src), atol=1e-9)


def test_convert_resamples_a_read_motion(tmp_path):
    src = DATA / "cmu_walk" / "02_01_first180.bvh"
    out = tmp_path / "walk30.txt"
    assert main(["convert", str(src), str(out), "--resample-fps", "30"]) == 0
    m, r = mf.load(src), mf.load(out)
    assert r.fps == 30.0 and r.n_frames == 46 and r.duration == pytest.approx(m.duration, abs=1 / 30)
    np.testing.assert_allclose(r.root_position[::3][:15], m.root_position[::12][:15], atol=1e-9)
    resampled = mf.load(src, resample_fps=30)
    assert resampled.allclose(r, atol=1e-9)


def test_info_on_a_keypoint_folder_fails_with_one_clear_line(capsys):
    assert main(["info", str(DATA / "openpose_treadmill" / "json_27")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "attach_keypoints" in err[0]
