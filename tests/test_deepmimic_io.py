"""DeepMimic motion files: round trips of every shipped clip, and every bad input the format can have."""
import json

import numpy as np
import pytest

import motionfix as mf
from data_formats import deepmimic
from motionfix.errors import FormatError


def test_every_shipped_clip_round_trips(all_clips, tmp_path):
    for name, m in all_clips.items():
        out = tmp_path / f"{name}.txt"
        mf.save(m, out)
        back = mf.load(out)
        assert back.n_frames == m.n_frames and back.loop == m.loop
        assert back.fps == pytest.approx(m.fps, rel=1e-12)
        np.testing.assert_array_equal(back.root_position, m.root_position)
        np.testing.assert_allclose(back.root_rotation, m.root_rotation, atol=1e-15)
        for k in m.joint_rotations:
            np.testing.assert_allclose(back.joint_rotations[k], m.joint_rotations[k], atol=1e-15)


def test_quaternions_are_converted_from_w_first(tmp_path):
    src = mf.example_path("walk")
    raw = np.array(json.loads(src.read_text())["Frames"])
    m = mf.load(src)
    w, x, y, z = raw[0, 4:8] / np.linalg.norm(raw[0, 4:8])
    np.testing.assert_allclose(m.root_rotation[0], [x, y, z, w], atol=1e-12)
    cols = deepmimic.columns(m.skeleton)
    assert m.joint_rotations["right_knee"][3] == raw[3, cols["right_knee"].start]


def test_irregular_durations_are_resampled_and_reported():
    m = mf.load(mf.example_path("roll"))
    assert any("irregular frame durations" in w for w in m.metadata["warnings"])
    assert m.fps == pytest.approx(1 / 0.016666)


def test_non_unit_quaternions_are_normalised_and_reported(tmp_path):
    doc = json.loads(mf.example_path("walk").read_text())
    doc["Frames"][2][4:8] = [2 * v for v in doc["Frames"][2][4:8]]
    p = tmp_path / "scaled.txt"
    p.write_text(json.dumps(doc))
    m = mf.load(p)
    assert np.linalg.norm(m.root_rotation[2]) == pytest.approx(1.0)
    assert any("normalised 1 non-unit root_rotation" in w for w in m.metadata["warnings"])


def _write(tmp_path, text, name="bad.txt"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _walk_doc():
    return json.loads(mf.example_path("walk").read_text())


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["Frames"][3].pop(), r"expected 44 columns, got 43 \(field 'Frames', frame 3\)"),
    (lambda d: d["Frames"][5].__setitem__(7, float("nan")), r"frame 5, column 7"),
    (lambda d: d["Frames"][5].__setitem__(2, float("inf")), r"not a finite number.*frame 5, column 2"),
    (lambda d: d["Frames"][0].__setitem__(0, 0.0), r"duration must be positive.*frame 0, column 0"),
    (lambda d: d["Frames"][4].__setitem__(0, -0.1), r"duration must be positive.*frame 4, column 0"),
    (lambda d: d["Frames"][6].__setitem__(slice(8, 12), [0, 0, 0, 0]), r"zero-norm quaternion for chest.*frame 6, column 8"),
    (lambda d: d.pop("Frames"), r"missing field \(field 'Frames'\)"),
    (lambda d: d.__setitem__("Frames", []), r"non-empty list"),
    (lambda d: d.__setitem__("Loop", "sometimes"), r"unknown loop mode"),
    (lambda d: d["Frames"][1].__setitem__(9, "x"), r"frame 1, column 9"),
])
def test_bad_files_name_file_frame_and_column(tmp_path, mutate, message):
    d = _walk_doc()
    mutate(d)
    p = _write(tmp_path, json.dumps(d))
    with pytest.raises(FormatError, match=message) as e:
        mf.load(p)
    assert str(p) in str(e.value)


def test_missing_empty_and_invalid_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        mf.load(tmp_path / "nope.txt")
    with pytest.raises(FormatError, match="file is empty"):
        mf.load(_write(tmp_path, "", "empty.txt"))
    with pytest.raises(FormatError, match=r"invalid JSON.*line 1"):
        mf.load(_write(tmp_path, '{"Loop": "wrap", "Frames": [[0.1, ', "trunc.txt"))
    with pytest.raises(FormatError, match="unknown file extension '.xyz'"):
        mf.load(_write(tmp_path, "hello", "motion.xyz"))


def test_save_is_atomic_and_never_overwrites_its_input(tmp_path, walk):
    src = tmp_path / "walk.txt"
    src.write_bytes(mf.example_path("walk").read_bytes())
    m = mf.load(src)
    before = src.read_bytes()
    with pytest.raises(ValueError, match="refusing to overwrite the input"):
        mf.save(m, src)
    assert src.read_bytes() == before
    with pytest.raises(FileNotFoundError, match="output directory does not exist"):
        mf.save(m, tmp_path / "missing" / "out.txt")
    with pytest.raises(FormatError, match="unknown file extension"):
        mf.save(m, tmp_path / "out.xyz")
    mf.save(m, tmp_path / "out.txt")
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp files left


def test_saved_file_reads_in_pybullet_deepmimic_loader(tmp_path, walk):
    """PyBullet's own DeepMimic loader reads our file: same frames, w-first quaternions, 44 columns."""
    from rl.pybullet_reference import import_pybullet_deepmimic

    mcd = import_pybullet_deepmimic("env.motion_capture_data").MotionCaptureData()
    out = mf.save(walk, tmp_path / "walk.txt")
    mcd.Load(str(out))
    assert mcd.NumFrames() == walk.n_frames
    assert mcd.KeyFrameDuraction() == pytest.approx(walk.dt)
    frame = np.array(mcd._motion_data["Frames"][7])
    w, x, y, z = frame[4:8]
    np.testing.assert_allclose([x, y, z, w], walk.root_rotation[7], atol=1e-15)
    np.testing.assert_allclose(frame[1:4], walk.root_position[7])


def test_saved_files_get_the_usual_permissions(tmp_path, walk):
    import os

    out = mf.save(walk, tmp_path / "perm.txt")
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~mask
