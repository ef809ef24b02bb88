"""Two-bone limb IK and the contact-keeping BVH retarget (real network and mocap BVH files)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import motionfix as mf
from data_formats import bvh as bvh_format
from motionfix.limb_ik import follow_end_effectors
from motionfix.retarget import JointMap, humanoid_leg_length, source_leg_length

DATA = Path(__file__).parent / "data"
TREADMILL = DATA / "openpose_treadmill" / "demo_video_1"


def _source_paths(path: Path, joint: str, map_name: str = "cmu") -> np.ndarray:
    """(T, 3) the BVH joint mapped to humanoid ``joint``, scaled to the humanoid as the reader scales it."""
    raw = bvh_format.read(path)
    source = raw.source_skeleton()
    mapping = JointMap(map_name, bvh_format.JOINT_MAPS[map_name])
    scale = humanoid_leg_length(mf.Skeleton.humanoid()) / source_leg_length(source, mapping)
    return scale * raw.positions()[:, source.index(mapping.source(joint))]


def _stance_speed_mm(path: Path, side: str, still_mm: float) -> tuple[float, float]:
    """Mean per-frame movement (mm) of the humanoid ankle and of the source's, over the frames where the
    source's ankle moves less than ``still_mm`` (its locked stance)."""
    src = _source_paths(path, f"{side}_ankle")
    ours = mf.load(path).kinematics.position(f"{side}_ankle")
    v_src = np.linalg.norm(np.diff(src, axis=0), axis=1) * 1000
    v_ours = np.linalg.norm(np.diff(ours, axis=0), axis=1) * 1000
    stance = v_src < still_mm
    assert stance.sum() >= 10
    return float(v_ours[stance].mean()), float(v_src[stance].mean())


@pytest.mark.parametrize("side", ["left", "right"])
def test_network_bvh_keeps_its_foot_locks(side):
    """The network BVH whose feet its project locked (about 2 mm/frame in its own skeleton) had skated 18 mm/frame
    after conversion (zero-length hip joints turned 110 degrees); stance ankles now move <= 3 mm/frame."""
    ours, source = _stance_speed_mm(TREADMILL / "fixed.bvh", side, still_mm=5.0)
    assert source < 3.0
    assert ours <= 3.0


def test_network_bvh_is_upright_and_on_its_source_paths():
    m = mf.load(TREADMILL / "fixed.bvh")
    k = m.kinematics
    assert np.all(k.position("neck")[:, 1] - k.position("root")[:, 1] > 0.3)  # head well above the pelvis
    notes = " ".join(m.metadata["assumptions"])
    assert "median body frame" in notes and "two-bone IK" in notes
    # the bending planes follow the source's knees and elbows (not only the end joints); the humanoid's shoulders
    # sit 9 cm higher than this source's, so elbows get more room
    for joint, tolerance in (("left_knee", 0.06), ("right_knee", 0.06), ("left_elbow", 0.12), ("right_elbow", 0.12)):
        err = np.linalg.norm(k.position(joint) - _source_paths(TREADMILL / "fixed.bvh", joint), axis=1)
        assert np.median(err) < tolerance, joint


def test_mocap_bvh_stance_unchanged_by_the_correction():
    """CMU mocap: the humanoid's stance ankles move as the source's do (within 0.2 mm/frame)."""
    path = DATA / "cmu_walk" / "02_01_first180.bvh"
    for side in ("left", "right"):
        ours, source = _stance_speed_mm(path, side, still_mm=1.5)
        assert abs(ours - source) <= 0.2


def test_z_up_bvh_reads_upright():
    """video2bvh writes a z-up BVH (rest pose along z): read as such, the dancer stands on the floor."""
    m = mf.load(DATA / "video2bvh_dance" / "cxk_first90.bvh")
    k = m.kinematics
    assert any("z-up" in a for a in m.metadata["assumptions"])
    assert np.all(k.position("neck")[:, 1] > k.position("root")[:, 1])
    feet = k.foot_points[..., 1]
    assert abs(float(np.percentile(feet.min(axis=1), 5))) < 0.08  # the source's feet are near its floor


def test_follow_end_effectors_reaches_reachable_targets_exactly():
    walk = mf.load("example:walk").slice(0, 40)
    k = walk.kinematics
    # reachable targets: the ankles and wrists of the same clip with other hip, shoulder, knee and elbow rotations
    rng = np.random.default_rng(0)
    joints = dict(walk.joint_rotations)
    for side in ("left", "right"):
        for upper in ("hip", "shoulder"):
            turn = mf.rotations.from_rotvec(rng.normal(0.0, 0.3, (walk.n_frames, 3)))
            joints[f"{side}_{upper}"] = mf.rotations.multiply(joints[f"{side}_{upper}"], turn)
        joints[f"{side}_knee"] = np.clip(joints[f"{side}_knee"] - 0.4, -3.1, 0.0)
        joints[f"{side}_elbow"] = np.clip(joints[f"{side}_elbow"] + 0.4, 0.0, 3.1)
    other = walk.replace(joint_rotations=joints).kinematics
    targets = {e: other.position(e) for e in ("left_ankle", "right_ankle", "left_wrist", "right_wrist")}
    out, fit = follow_end_effectors(walk, targets)
    ko = out.kinematics
    for e, t in targets.items():
        assert np.max(np.linalg.norm(ko.position(e) - t, axis=1)) < 1e-6
        assert np.max(fit.error_after_m[e]) < 1e-6
    # the feet keep their world orientation, the root and the trunk do not move
    for e in ("left_ankle", "right_ankle"):
        assert np.allclose(ko.rotation(e), k.rotation(e), atol=1e-9)
    assert np.array_equal(out.root_position, walk.root_position)
    assert np.allclose(ko.position("neck"), k.position("neck"))
    # hinge angles stay within their limits
    for hinge in ("left_knee", "right_knee", "left_elbow", "right_elbow"):
        lo, hi = walk.skeleton.joint(hinge).limits
        assert np.all((out.joint_rotations[hinge] >= lo - 1e-9) & (out.joint_rotations[hinge] <= hi + 1e-9))


def test_follow_end_effectors_identity_and_reach():
    walk = mf.load("example:walk").slice(0, 20)
    k = walk.kinematics
    same, _ = follow_end_effectors(walk, {"left_ankle": k.position("left_ankle")})
    assert np.allclose(same.kinematics.positions, k.positions, atol=1e-9)
    far = k.position("left_hip") + np.array([0.0, -5.0, 0.0])  # 5 m below the hip: out of reach
    out, fit = follow_end_effectors(walk, {"left_ankle": far})
    leg = np.linalg.norm(out.kinematics.position("left_ankle") - out.kinematics.position("left_hip"), axis=1)
    assert np.all(leg < 0.9) and np.all(fit.error_after_m["left_ankle"] > 4.0)
    direction = out.kinematics.position("left_ankle") - out.kinematics.position("left_hip")
    assert np.all(direction[:, 1] / np.linalg.norm(direction, axis=1) < -0.999)  # stretched towards it


def test_follow_end_effectors_bad_input():
    walk = mf.load("example:walk").slice(0, 10)
    with pytest.raises(ValueError, match="not the end of a two-bone limb"):
        follow_end_effectors(walk, {"neck": np.zeros((10, 3))})
    with pytest.raises(ValueError, match="shape"):
        follow_end_effectors(walk, {"left_ankle": np.zeros((9, 3))})
    with pytest.raises(ValueError, match="finite"):
        follow_end_effectors(walk, {"left_ankle": np.full((10, 3), np.nan)})


def test_follow_end_effectors_weights_blend_the_correction():
    walk = mf.load("example:walk").slice(0, 20)
    k = walk.kinematics
    target = k.position("left_ankle") + np.array([0.05, 0.03, 0.0])
    none, _ = follow_end_effectors(walk, {"left_ankle": target}, weights={"left_ankle": np.zeros(20)})
    assert np.allclose(none.kinematics.positions, k.positions, atol=1e-9)
    full, _ = follow_end_effectors(walk, {"left_ankle": target})
    half, _ = follow_end_effectors(walk, {"left_ankle": target}, weights={"left_ankle": np.full(20, 0.5)})
    d_full = np.linalg.norm(full.kinematics.position("left_ankle") - k.position("left_ankle"), axis=1)
    d_half = np.linalg.norm(half.kinematics.position("left_ankle") - k.position("left_ankle"), axis=1)
    np.testing.assert_allclose(d_full, 0.05831, atol=1e-4)  # |(0.05, 0.03, 0)|: reachable, reached
    np.testing.assert_allclose(d_half, 0.5 * d_full, atol=1e-6)  # half way to the target
