"""Root recovery (motionfix.root, issue #26 part 1): a root-relative estimate keeps its squats and its jumps."""
from __future__ import annotations

import numpy as np
import pytest

import motionfix as mf
from motionfix.root import RootRecoveryConfig, recover_root, relative_root, root_needs_recovery


def _errors(recovered: mf.Motion, truth: mf.Motion) -> tuple[float, float]:
    """(mean root position error after aligning the first frame, mean root height error), m."""
    r, g = np.asarray(recovered.root_position), np.asarray(truth.root_position)
    return (float(np.linalg.norm((r - r[0]) - (g - g[0]), axis=1).mean()), float(np.abs(r[:, 1] - g[:, 1]).mean()))


def test_needs_recovery_reads_the_root_key():
    walk = mf.load("example:walk")
    assert not root_needs_recovery(walk)  # no key: a world root
    assert root_needs_recovery(relative_root(walk))
    meta = walk.metadata_dict()
    for value, expected in (("world", False), ("camera", True), ("absent", True), ("recovered", False)):
        meta["root"] = value
        assert root_needs_recovery(walk.replace(metadata=meta)) is expected


def test_a_root_that_never_moves_is_no_evidence():
    """A root fixed in place while the body moves is a placeholder whatever the file says: video2bvh's BVH of
    VideoPose3D joints (its root channel constant, the file a plain 'world' BVH). A still body on a fixed root, a
    short clip, or a root that moves are kept as they are."""
    from pathlib import Path

    import trajopt
    from motionfix.root import constant_root

    dance = mf.load(Path(__file__).parent / "data" / "video2bvh_dance" / "cxk_first90.bvh")
    assert dance.metadata.get("root", "world") == "world" and constant_root(dance) and root_needs_recovery(dance)
    walk = mf.load("example:walk")
    assert not constant_root(walk)
    held = walk.replace(root_position=np.repeat(walk.root_position[:1], walk.n_frames, axis=0),
                        root_rotation=np.repeat(walk.root_rotation[:1], walk.n_frames, axis=0),
                        joint_rotations={k: np.repeat(v[:1], walk.n_frames, axis=0)
                                         for k, v in walk.joint_rotations.items()})
    assert not constant_root(held)  # nothing moves: nothing to recover
    in_place = walk.replace(root_position=np.repeat(walk.root_position[:1], walk.n_frames, axis=0))
    assert constant_root(in_place) and not constant_root(in_place.slice(0, 9))
    meta = in_place.metadata_dict()
    meta["root"] = "recovered"
    assert not root_needs_recovery(in_place.replace(metadata=meta))
    result = trajopt.clean(dance, trajopt.CleanConfig(dynamics=False))
    assert result.converged and result.motion.metadata["root"] == "recovered"
    assert any("does not move" in w for w in result.warnings)
    # recovered, the dancer's root moves with her steps
    assert np.ptp(result.motion.root_position[:, [0, 2]], axis=0).max() > 0.05


def test_walk_recovered():
    walk = mf.load("example:walk")
    out, info = recover_root(relative_root(walk))
    assert info.applied and out.metadata["root"] == "recovered"
    pos, height = _errors(out, walk)
    assert pos < 0.05 and height < 0.02
    assert info.flight_share == 0.0
    assert not info.root_position.flags.writeable and not info.planted.flags.writeable
    np.testing.assert_allclose(out.root_position[0, [0, 2]], walk.root_position[0, [0, 2]], atol=1e-3)
    for k, v in walk.joint_rotations.items():  # the pose is untouched
        np.testing.assert_array_equal(out.joint_rotations[k], v)


def test_jump_stays_a_jump():
    jump = mf.load("example:jump")
    out, info = recover_root(relative_root(jump))
    pos, height = _errors(out, jump)
    assert pos < 0.10 and height < 0.03
    assert info.flight_share > 0.15
    # the apex: within 5 cm of the mocap's
    assert abs(out.root_position[:, 1].max() - jump.root_position[:, 1].max()) < 0.05


def test_squat_stays_a_squat():
    """A held pose whose knees and hips bend and stretch slowly: the feet stay on the floor, the pelvis goes down."""
    walk = mf.load("example:walk")
    n = 90
    poses = np.repeat(walk.to_array()[:1], n, axis=0)
    layout = walk.skeleton.pose_layout()
    bend = 0.9 * (1 - np.cos(np.linspace(0, 2 * np.pi, n))) / 2
    for side in ("left", "right"):
        poses[:, layout[f"{side}_knee"]] = -2 * bend[:, None]
        hip = mf.rotations.from_axis_angle(np.array([0.0, 0.0, 1.0]), bend)
        poses[:, layout[f"{side}_hip"]] = mf.rotations.multiply(hip, poses[:, layout[f"{side}_hip"]])
    squat = mf.Motion.from_array(walk.skeleton, 30.0, poses)
    out, info = recover_root(relative_root(squat))
    assert info.applied and info.flight_share == 0.0
    low = out.kinematics.lowest_points.min(axis=1)
    assert np.abs(low).max() < 0.005  # on the floor throughout
    assert np.ptp(out.root_position[:, 1]) > 0.1  # the pelvis went down


def test_still_input_stays_still():
    walk = mf.load("example:walk")
    held = mf.Motion.from_array(walk.skeleton, 30.0, np.repeat(walk.to_array()[:1], 60, axis=0))
    out, info = recover_root(relative_root(held))
    assert np.ptp(out.root_position, axis=0).max() < 1e-3
    assert info.flight_share == 0.0


def test_config_rejects_bad_values():
    with pytest.raises(ValueError):
        RootRecoveryConfig(flight_height=0.0)
    with pytest.raises(ValueError):
        RootRecoveryConfig(min_evidence=2.0)
    with pytest.raises(ValueError):
        RootRecoveryConfig(iterations=0)


def test_no_evidence_leaves_root_and_warns():
    walk = mf.load("example:walk")
    out, info = recover_root(relative_root(walk), RootRecoveryConfig(min_evidence=1.0))
    assert info.evidence < 1.0  # a few frames of the walk have no point still on the ground (toe-off)
    assert not info.applied and info.warnings
    assert "no usable contact evidence" in out.metadata["warnings"][-1]
    np.testing.assert_array_equal(out.root_position, relative_root(walk).root_position)


def test_clean_hook_recovers_root():
    import trajopt

    walk = mf.load("example:walk")
    res = trajopt.clean(relative_root(walk), trajopt.CleanConfig(dynamics=False))
    assert res.status == "converged"
    pos, height = _errors(res.motion, walk)
    assert pos < 0.08 and height < 0.03  # the cleaner itself moves the noise-free walk by about 2 cm
    off = trajopt.clean(relative_root(walk), trajopt.CleanConfig(dynamics=False, recover_root=False))
    assert _errors(off.motion, walk)[0] > pos


def test_observed_points_move_with_the_root():
    """A lifter's reader places its 3D points about the constant root: they move with the recovered root (left in
    place, their fidelity term pulls the cleaned root back to the constant height)."""
    walk = mf.load("example:walk")
    rel = relative_root(walk)
    pts = {"left_ankle": np.asarray(rel.kinematics.position("left_ankle"))}
    rel = rel.replace(observations=mf.Observations(pts, {"left_ankle": np.ones(rel.n_frames)}))
    out, info = recover_root(rel)
    np.testing.assert_allclose(out.observations.points3d["left_ankle"], out.kinematics.position("left_ankle"),
                               atol=1e-9)
