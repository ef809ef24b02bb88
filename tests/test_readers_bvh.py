"""BVH: exact humanoid round trip (metres and cm), the file's own FK equals ours, any channel order, the CMU walk
retargeted onto the humanoid, and bad files."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import motionfix as mf
from data_formats import bvh
from motionfix.errors import FormatError

CMU = Path(__file__).parent / "data" / "cmu_walk" / "02_01_first180.bvh"


@pytest.mark.parametrize("clip", ["walk", "backflip", "cartwheel", "spinkick"])
@pytest.mark.parametrize("units", ["m", "cm"])
def test_humanoid_round_trip_is_exact(tmp_path, clip, units):
    m = mf.load(f"example:{clip}")
    p = bvh.save(m, tmp_path / f"{clip}.bvh", units=units)
    back = mf.load(p)
    assert back.allclose(m, atol=1e-9)
    assert back.fps == m.fps
    assert any(f"lengths in {units}" in a for a in back.metadata["assumptions"])


@pytest.mark.parametrize("units", ["m", "cm"])
def test_written_file_is_y_up_and_its_own_fk_matches_ours(tmp_path, walk, units):
    p = bvh.save(walk, tmp_path / "walk.bvh", units=units)
    text = p.read_text()
    assert text.startswith("HIERARCHY\nROOT root\n")
    assert "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation" in text
    raw = bvh.read(p)
    assert raw.unit_name == units
    # the file's rest chest offset points up (+Y): Blender's importer takes Y as up by default
    chest = raw.joints[raw.names.index("chest")]
    assert chest.offset[1] > 0 and abs(chest.offset[0]) < 1e-12 and abs(chest.offset[2]) < 1e-12
    pos = raw.positions()
    fk = walk.kinematics
    for name in ("root", "neck", "left_ankle", "right_elbow", "left_shoulder"):
        np.testing.assert_allclose(pos[:, raw.names.index(name)], fk.position(name), atol=1e-9)
    # the wrists are End Sites of the elbows
    elbow = raw.joints[raw.names.index("left_elbow")]
    np.testing.assert_allclose(elbow.end_site * raw.unit, walk.skeleton.joint("left_wrist").offset, atol=1e-12)


def _reorder_channels(text: str, order: str) -> str:
    """The same motion with every joint's rotation channels in ``order`` (e.g. "XYZ"), values re-encoded."""
    m = re.search(r"^MOTION\n", text, flags=re.M)
    head, body = text[:m.start()], text[m.start():].splitlines()
    head = head.replace("Zrotation Yrotation Xrotation", " ".join(f"{a}rotation" for a in order))
    rows = np.array([[float(v) for v in ln.split()] for ln in body[3:]])
    out = rows.copy()
    c = 3  # root position first
    while c < rows.shape[1]:
        r = Rotation.from_euler("ZYX", rows[:, c:c + 3], degrees=True)
        out[:, c:c + 3] = r.as_euler(order, degrees=True)
        c += 3
    return head + "\n".join(body[:3]) + "\n" + "\n".join(" ".join(repr(float(v)) for v in row) for row in out) + "\n"


@pytest.mark.parametrize("order", ["XYZ", "YXZ", "ZXY"])
def test_any_rotation_channel_order(tmp_path, walk, order):
    p = bvh.save(walk, tmp_path / "walk.bvh")
    q = tmp_path / f"walk_{order}.bvh"
    q.write_text(_reorder_channels(p.read_text(), order))
    assert mf.load(q).allclose(walk, atol=1e-8)


def test_cmu_walk_retargets_onto_the_ground_with_plausible_heights_and_stride():
    raw = bvh.read(CMU)
    assert len(raw.joints) == 31 and raw.unit_name == "cmu" and raw.n_frames == 180
    m = mf.load(CMU)
    assert m.fps == 120.0 and m.skeleton.name == "deepmimic_humanoid"
    fk = m.kinematics
    lowest = fk.foot_points[..., 1].min(axis=1)  # the lower foot in each frame
    assert np.median(lowest) == pytest.approx(0.0, abs=0.05)  # stands on the floor (y = 0)
    assert lowest.min() > -0.06
    assert 0.78 < np.median(m.root_position[:, 1]) < 0.95  # hip height of a standing adult of the humanoid's size
    head = fk.position("neck")[:, 1]
    assert 1.2 < np.median(head) < 1.6
    up = fk.rotation("root")[:, :, 1]
    assert up[:, 1].min() > np.cos(np.radians(15))  # upright
    horiz = m.root_position[:, [0, 2]]
    speed = np.linalg.norm(horiz[-1] - horiz[0]) / m.duration
    assert 0.8 < speed < 1.8  # walking pace, m/s
    # stride: the feet's separation along the walking direction reaches a step length
    heading = (horiz[-1] - horiz[0]) / np.linalg.norm(horiz[-1] - horiz[0])
    sep = (fk.position("left_ankle") - fk.position("right_ankle"))[:, [0, 2]] @ heading
    assert 0.35 < np.ptp(sep) < 1.6 and 0.2 < np.abs(sep).max() < 0.9
    assert m.metadata["fidelity"]["mean_direction_error_deg"] < 3.0
    for hinge in m.skeleton.revolute:
        lo, hi = m.skeleton.joint(hinge).limits
        assert lo <= m.joint_rotations[hinge].min() and m.joint_rotations[hinge].max() <= hi
    assert any("cmu" in a for a in m.metadata["assumptions"])


def test_renamed_skeleton_needs_a_joint_map(tmp_path):
    text = CMU.read_text()
    renamed = re.sub(r"(ROOT|JOINT) (\w+)", lambda mt: f"{mt.group(1)} x_{mt.group(2)}", text)
    p = tmp_path / "renamed.bvh"
    p.write_text(renamed)
    with pytest.raises(FormatError, match="joint_map") as e:
        mf.load(p)
    assert str(p) in str(e.value) and "x_Hips" in str(e.value)
    mp = {k: f"x_{v}" for k, v in bvh.JOINT_MAPS["cmu"].items()}
    assert mf.load(p, joint_map=mp).allclose(mf.load(CMU), atol=1e-9)
    with pytest.raises(FormatError, match="does not have"):
        mf.load(p, joint_map={**mp, "chest": "nope"})


def test_units_are_detected_from_the_leg_length():
    assert bvh.detect_units(83.0) == "cm"
    assert bvh.detect_units(0.83) == "m"
    assert bvh.detect_units(14.9) == "cmu"
    assert bvh.detect_units(830.0) == "mm"
    assert bvh.detect_units(32.0) == "inch"


def _cut(text: str, frac: float) -> str:
    return text[: int(len(text) * frac)]


@pytest.mark.parametrize("edit, message", [
    (lambda t: _cut(t, 0.02), "MOTION"),
    (lambda t: _cut(t, 0.8), "truncated"),
    (lambda t: t.replace("Frame Time: .0083333", "Frame Time: 0"), "Frame Time"),
    (lambda t: t.replace("Frame Time: .0083333", "Frame Time: -1"), "Frame Time"),
    (lambda t: t.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 3 Zrotation Yrotation Wrotation", 1),
     "unknown channels"),
    (lambda t: t.replace("OFFSET 0 0 0", "OFFSET 0 zero 0", 1), "OFFSET"),
    (lambda t: re.sub(r"(MOTION\nFrames: 180\nFrame Time: .0083333\n)(\S+)", r"\1nan", t), "non-finite"),
    (lambda t: t.replace("JOINT LeftLeg", "JOINT LeftUpLeg"), "duplicate"),
])
def test_bad_files_raise_clear_errors(tmp_path, edit, message):
    p = tmp_path / "bad.bvh"
    p.write_text(edit(CMU.read_text()))
    with pytest.raises(FormatError, match=message) as e:
        mf.load(p)
    assert str(p) in str(e.value)


def test_save_refuses_to_overwrite_its_source(tmp_path, walk):
    p = bvh.save(walk, tmp_path / "walk.bvh")
    m = mf.load(p)
    with pytest.raises(ValueError, match="overwrite"):
        mf.save(m, p)


def test_mixamo_names_pick_the_mixamo_map(tmp_path):
    cmu_to_mixamo = {v: bvh.JOINT_MAPS["mixamo"][k] for k, v in bvh.JOINT_MAPS["cmu"].items()}
    text = re.sub(r"(ROOT|JOINT) (\w+)", lambda mt: f"{mt.group(1)} {cmu_to_mixamo.get(mt.group(2), mt.group(2))}",
                  CMU.read_text())
    p = tmp_path / "mixamo.bvh"
    p.write_text(text)
    m = mf.load(p)
    assert any("'mixamo' joint map" in a for a in m.metadata["assumptions"])
    assert m.allclose(mf.load(CMU), atol=1e-9)
