"""The monocular-estimate noise model: seeded, shaped and calibrated (issue 4)."""
from __future__ import annotations

from dataclasses import asdict, replace

import numpy as np
import pytest

import motionfix as mf
from motionfix import metrics
from motionfix.noise import CALIBRATION, NoiseConfig, corrupt
from motionfix.resample import resample


def test_seeded_and_reproducible(walk):
    a, b, c = corrupt(walk, seed=5), corrupt(walk, seed=5), corrupt(walk, seed=6)
    assert a.allclose(b, atol=0.0)
    assert not a.allclose(c, atol=1e-3)
    assert a.metadata["noise"]["seed"] == 5 and a.n_frames == walk.n_frames
    assert walk.confidence.min() == 1.0  # input untouched


def test_level_zero_is_the_clean_motion_and_level_scales_error(walk):
    assert corrupt(walk, seed=1, level=0.0).allclose(walk, atol=1e-12)
    errs = [metrics.mpjpe(corrupt(walk, seed=s, level=lv), walk).mean_mm for lv in (0.5, 1.0) for s in range(3)]
    assert np.mean(errs[:3]) < np.mean(errs[3:])


def test_calibration_on_a_subset_of_clips(all_clips):
    """MPJPE ~90 mm and accel error ~27 mm/frame^2 at 30 fps (all 15 clips: see the bench's identity row)."""
    out = []
    for name in ("walk", "run", "jump", "kick", "dance_a"):
        gt = resample(all_clips[name], 30.0)
        for seed in range(3):
            noisy = corrupt(gt, seed=seed)
            out.append((metrics.mpjpe(noisy, gt).mean_mm, metrics.acceleration_error(noisy, gt, 30.0).mm_per_frame2))
    mp, acc = np.mean(out, axis=0)
    assert 0.7 * CALIBRATION["mpjpe_mm"] < mp < 1.3 * CALIBRATION["mpjpe_mm"]
    assert 0.7 * CALIBRATION["accel_error_mm_per_frame2"] < acc < 1.3 * CALIBRATION["accel_error_mm_per_frame2"]


def only(**kw) -> NoiseConfig:
    """A config with every amplitude and rate zero except ``kw`` (time scales and ranges keep their defaults)."""
    zero = {k: (v if isinstance(v, tuple) or k.endswith("_s") else 0.0) for k, v in asdict(NoiseConfig()).items()}
    zero.update(kw)
    return NoiseConfig(**zero)


def test_sink_is_a_constant_vertical_offset(walk):
    noisy = corrupt(walk, seed=2, config=only(sink_m=0.04))
    d = noisy.root_position - walk.root_position
    assert np.allclose(d[:, [0, 2]], 0.0)
    assert np.ptp(d[:, 1]) < 1e-12 and 0 < abs(d[0, 1]) <= 0.04
    assert d[0, 1] == pytest.approx(noisy.metadata["noise"]["sink_m"])


def test_dropped_frames_have_zero_confidence_and_are_interpolated(walk):
    long = resample(mf.load("example:jump"), 30.0)
    noisy = corrupt(long, seed=0, config=only(drop_rate_hz=3.0))
    dropped = np.asarray(noisy.metadata["noise"]["dropped_frames"], int)
    assert dropped.size
    assert np.all(noisy.confidence[dropped] == 0.0)
    keep = np.setdiff1d(np.arange(long.n_frames), dropped)
    assert np.all(noisy.confidence[keep] == 1.0)
    np.testing.assert_allclose(noisy.root_position[keep], long.root_position[keep], atol=1e-12)
    # a dropped frame lies on the segment between its kept neighbours
    f = dropped[0]
    lo, hi = keep[keep < f].max(initial=-1), keep[keep > f].min(initial=-1)
    if lo >= 0 and hi >= 0:
        w = (f - lo) / (hi - lo)
        np.testing.assert_allclose(noisy.root_position[f],
                                   (1 - w) * long.root_position[lo] + w * long.root_position[hi], atol=1e-9)


def test_limb_events_are_large_and_local(walk):
    long = resample(mf.load("example:jump"), 30.0)
    noisy = corrupt(long, seed=4, config=only(limb_event_rate_hz=1.0))
    events = noisy.metadata["noise"]["limb_events"]
    assert events
    err = np.linalg.norm(metrics.keypoints(noisy) - metrics.keypoints(long), axis=-1).max(axis=1) * 1000.0
    hit = np.zeros(long.n_frames, bool)
    for e in events:
        hit[e["frames"][0]:e["frames"][1]] = True
    assert np.all(err[~hit] < 1e-6)
    assert err[hit].max() > 50


def test_bad_input():
    m = mf.load("example:walk")
    with pytest.raises(ValueError, match="level"):
        corrupt(m, level=-1)
    with pytest.raises(ValueError, match="root_jitter_m"):
        NoiseConfig(root_jitter_m=-0.1)
    with pytest.raises(ValueError, match="dropped_frames"):
        replace(NoiseConfig(), dropped_frames=(5, 2))


def test_depth_drift_moves_along_one_horizontal_camera_axis(all_clips):
    clip = resample(all_clips["getup_faceup"], 30.0)  # 3.8 s: longer than the drift's time scale
    noisy = corrupt(clip, seed=3, config=only(depth_drift_m=0.3))
    d = noisy.root_position - clip.root_position
    axis = np.asarray(noisy.metadata["noise"]["depth_axis"])
    assert axis[1] == 0.0 and np.linalg.norm(axis) == pytest.approx(1.0)
    along = d @ axis
    np.testing.assert_allclose(d, along[:, None] * axis, atol=1e-12)  # nothing off the depth axis
    assert np.ptp(along) > 0.05  # a real drift, metres
    # slow: frame-to-frame changes are much smaller than the drift itself
    assert np.abs(np.diff(along)).max() < 0.2 * np.ptp(along)


def test_white_rotation_noise_is_what_makes_acceleration_error(walk):
    slow = corrupt(walk, seed=0, config=only(rotation_correlated_rad=0.1))
    fast = corrupt(walk, seed=0, config=only(rotation_white_rad=0.02))
    acc = [metrics.acceleration_error(m, walk, walk.fps).mm_per_frame2 for m in (slow, fast)]
    mp = [metrics.mpjpe(m, walk).mean_mm for m in (slow, fast)]
    assert acc[1] > 3 * acc[0]  # white noise: large second differences
    assert mp[0] > 2 * mp[1]  # correlated noise: large position error


def test_tiny_clips(walk):
    for n in (1, 2, 3):
        assert corrupt(walk.slice(0, n), seed=0).n_frames == n


def test_independent_model_is_seeded_and_shaped(walk):
    """The second noise model (issue 26): seeded, level 0 is the clean motion, sunk, unmarked outliers, twist."""
    from motionfix.noise import IndependentNoiseConfig, bone_axes, corrupt_independent, get_noise_model

    a, b, c = corrupt_independent(walk, seed=4), corrupt_independent(walk, seed=4), corrupt_independent(walk, seed=5)
    assert a.allclose(b, atol=0.0) and not a.allclose(c, atol=1e-3)
    assert a.metadata["noise"]["model"] == "motionfix.noise.corrupt_independent"
    assert corrupt_independent(walk, seed=1, level=0.0).allclose(walk, atol=1e-12)
    assert np.all(a.confidence == 1.0)  # outliers are not marked
    sink = a.metadata["noise"]["sink_m"]
    assert 0.02 <= sink <= 0.07
    # twist only: rotations about each spherical joint's bone axis leave the bone's direction alone
    twist = corrupt_independent(walk, seed=2, config=IndependentNoiseConfig(
        swing_white_rad=0, swing_ou_rad=0, hinge_white_rad=0, hinge_ou_rad=0, root_rotation_white_rad=0,
        root_rotation_ou_rad=0, root_drift_m=0, root_vertical_drift_m=0, root_white_m=0, outlier_share=0,
        sink_m=(0.0, 0.0)))
    fk0, fk1 = walk.kinematics, twist.kinematics
    hip, knee = walk.skeleton.index("left_hip"), walk.skeleton.index("left_knee")
    np.testing.assert_allclose(fk1.positions[:, knee], fk0.positions[:, knee], atol=1e-9)  # hip twist: knee stays
    assert not np.allclose(fk1.rotations[:, hip], fk0.rotations[:, hip], atol=1e-3)
    assert np.allclose(bone_axes(walk.skeleton)["left_hip"], [0.0, -1.0, 0.0])
    assert get_noise_model("independent") is corrupt_independent
    with pytest.raises(ValueError, match="unknown noise model"):
        get_noise_model("pink")
    with pytest.raises(ValueError, match="outlier_share"):
        IndependentNoiseConfig(outlier_share=2.0)


def test_independent_model_error_scale(all_clips):
    """Its errors land on the published scale the docstring states (five clips at 30 fps, seeds 0-2)."""
    from motionfix.noise import corrupt_independent

    out = []
    for name in ("walk", "run", "jump", "kick", "dance_a"):
        gt = resample(all_clips[name], 30.0)
        for seed in range(3):
            noisy = corrupt_independent(gt, seed=seed)
            out.append((metrics.mpjpe(noisy, gt).mean_mm, metrics.acceleration_error(noisy, gt, 30.0).mm_per_frame2))
    mp, acc = np.mean(out, axis=0)
    assert 80 < mp < 105 and 22 < acc < 36
