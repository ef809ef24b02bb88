"""Filter baselines: the cleaner interface, rotation handling, short clips (issue 4)."""
from __future__ import annotations

import numpy as np
import pytest

import motionfix as mf
from motionfix import baselines, metrics
from motionfix.baselines import BASELINES
from motionfix.noise import corrupt

FILTERS = [n for n in BASELINES if n != "identity"]


@pytest.fixture(scope="module")
def noisy_walk():
    walk = mf.load("example:walk")
    return walk, corrupt(walk, seed=0)


@pytest.mark.parametrize("name", list(BASELINES))
def test_cleaner_interface(name, noisy_walk):
    _, noisy = noisy_walk
    before = noisy.to_array()
    out = BASELINES[name](noisy)
    assert isinstance(out, mf.Motion)
    assert out.n_frames == noisy.n_frames and out.fps == noisy.fps and out.skeleton == noisy.skeleton
    np.testing.assert_array_equal(noisy.to_array(), before)  # input untouched
    for j in noisy.skeleton.spherical:
        np.testing.assert_allclose(np.linalg.norm(out.joint_rotations[j], axis=1), 1.0, atol=1e-12)
    if name != "identity":
        assert any(name.split("_")[0] in p for p in out.metadata["processing"])


@pytest.mark.parametrize("name", FILTERS)
def test_filters_reduce_acceleration_error(name, noisy_walk):
    gt, noisy = noisy_walk
    before = metrics.acceleration_error(noisy, gt, gt.fps).mm_per_frame2
    after = metrics.acceleration_error(BASELINES[name](noisy), gt, gt.fps).mm_per_frame2
    assert after < 0.75 * before


@pytest.mark.parametrize("name", FILTERS)
def test_sign_flipped_quaternions_are_filtered_as_the_same_rotation(name, skeleton):
    n = 40
    q = mf.rotations.from_euler("xyz", [0.4, -0.2, 0.9])
    signs = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)[:, None]
    track = signs * q  # q, -q, q, ...: one constant rotation
    joints = {j.name: (np.tile([0, 0, 0, 1.0], (n, 1)) if j.kind == "spherical" else np.zeros(n))
              for j in skeleton.movable}
    joints["chest"] = track
    m = mf.Motion(skeleton, 30.0, np.tile([0, 1.0, 0], (n, 1)), track, joints)
    out = BASELINES[name](m)
    assert mf.rotations.geodesic_angle(out.joint_rotations["chest"], q).max() < 1e-9
    assert mf.rotations.geodesic_angle(out.root_rotation, q).max() < 1e-9


def test_savgol_keeps_quadratics_and_gaussian_keeps_constants(skeleton, walk):
    t = np.arange(walk.n_frames) / walk.fps
    quad = walk.replace(root_position=np.stack([1 + 2 * t + 3 * t ** 2, 0.9 + 0 * t, -t ** 2], axis=1))
    np.testing.assert_allclose(baselines.savgol(quad).root_position, quad.root_position, atol=1e-9)
    still = walk.replace(root_position=np.tile([0.3, 0.9, 0.1], (walk.n_frames, 1)))
    np.testing.assert_allclose(baselines.gaussian(still).root_position, still.root_position, atol=1e-12)
    np.testing.assert_allclose(baselines.butterworth(still).root_position, still.root_position, atol=1e-9)


def test_one_euro_without_beta_is_an_exponential_smoother(walk):
    n = walk.n_frames
    x = np.where(np.arange(n) >= 1, 1.0, 0.0)
    m = walk.replace(root_position=np.stack([x, 0.9 + 0 * x, 0 * x], axis=1))
    out = baselines.one_euro(m, min_cutoff=0.05, beta=0.0)
    r = 2 * np.pi * 0.05
    a = r / (r + 1)
    expect = 1.0 - (1.0 - a) ** np.arange(n)
    expect[0] = 0.0
    np.testing.assert_allclose(out.root_position[:, 0], expect, atol=1e-12)


def test_short_clips_adapt_or_say_why(walk):
    five = walk.slice(0, 5)
    out = baselines.savgol(five)
    assert any("window 31 -> 5" in a for a in out.metadata["assumptions"])
    two = walk.slice(0, 2)
    for name in FILTERS:
        out = BASELINES[name](two)
        assert out.n_frames == 2
    assert any("too short" in a for a in baselines.savgol(two).metadata["assumptions"])
    slow = walk.replace(fps=5.0)
    kept = baselines.butterworth(slow)
    assert kept.allclose(slow) and any("Nyquist" in a for a in kept.metadata["assumptions"])
    short = baselines.butterworth(walk.slice(0, 8))
    assert any("padding" in a for a in short.metadata["assumptions"])


def test_bad_parameters(walk):
    with pytest.raises(ValueError, match="sigma"):
        baselines.gaussian(walk, sigma=0)
    with pytest.raises(ValueError, match="cutoff"):
        baselines.butterworth(walk, cutoff_hz=-1)
    with pytest.raises(ValueError, match="min_cutoff"):
        baselines.one_euro(walk, min_cutoff=0)
    with pytest.raises(KeyError, match="known"):
        baselines.get_baseline("median")


def test_butterworth_of_named_tracks_leaves_the_others(noisy_walk):
    """``tracks`` filters only the named pose tracks, each exactly as a filter of every track does."""
    _, noisy_walk = noisy_walk
    every = baselines.butterworth(noisy_walk)
    some = baselines.butterworth(noisy_walk, tracks=("root_rotation", "left_knee", "right_hip"))
    for name in ("left_knee", "right_hip"):
        np.testing.assert_allclose(some.joint_rotations[name], every.joint_rotations[name], atol=1e-12)
    np.testing.assert_allclose(some.root_rotation, every.root_rotation, atol=1e-12)
    np.testing.assert_array_equal(some.root_position, noisy_walk.root_position)
    np.testing.assert_array_equal(some.joint_rotations["left_hip"], noisy_walk.joint_rotations["left_hip"])
    assert not np.allclose(every.joint_rotations["left_hip"], noisy_walk.joint_rotations["left_hip"])
