"""Estimator contact probabilities as soft evidence in contact detection."""
from __future__ import annotations

import numpy as np
import pytest

import motionfix as mf
from motionfix.contact_evidence import ContactEvidence, expand_probabilities, load_contact_probabilities
from motionfix.contacts import detect_contacts
from motionfix.errors import FormatError
from motionfix.ground import PlaneGround

POINTS = ("left_heel", "left_toe", "right_heel", "right_toe")


@pytest.fixture(scope="module")
def walk():
    return mf.load("example:walk")


def test_csv_npz_npy_read_the_same(tmp_path, walk):
    rng = np.random.default_rng(0)
    left, right = rng.uniform(0, 1, walk.n_frames), rng.uniform(0, 1, walk.n_frames)
    order = rng.permutation(walk.n_frames)
    lines = ["right,frame,left"] + [f"{float(right[i])!r},{i},{float(left[i])!r}" for i in order]
    (tmp_path / "p.csv").write_text("\n".join(lines) + "\n")
    np.savez(tmp_path / "p.npz", left=left, right=right)
    np.save(tmp_path / "p.npy", np.stack([left, right], axis=1))
    expected = np.stack([left, left, right, right], axis=1)
    for name in ("p.csv", "p.npz", "p.npy"):
        got = load_contact_probabilities(tmp_path / name, POINTS, walk.n_frames)
        assert np.array_equal(got, expected), name
    np.save(tmp_path / "four.npy", expected[:, [0, 1, 2, 3]] * 0.5)
    assert np.array_equal(load_contact_probabilities(tmp_path / "four.npy", POINTS, walk.n_frames), expected * 0.5)


def test_partial_columns_leave_no_evidence(walk):
    p = expand_probabilities({"left_toe": np.ones(walk.n_frames)}, POINTS, walk.n_frames)
    assert np.all(p[:, 1] == 1) and np.all(np.isnan(p[:, [0, 2, 3]]))


@pytest.mark.parametrize("columns, match", [
    ({"left_knee": np.ones(5)}, "unknown contact column"),
    ({"left": np.ones(4)}, "4 values for a 5-frame"),
    ({"left": np.full(5, 1.5)}, r"in \[0, 1\]"),
    ({"left": np.full(5, np.nan)}, r"in \[0, 1\]"),
    ({"left": np.ones(5), "left_heel": np.ones(5)}, "given twice"),
])
def test_bad_columns(columns, match):
    with pytest.raises(FormatError, match=match):
        expand_probabilities(columns, POINTS, 5)


def test_bad_files(tmp_path):
    (tmp_path / "short.csv").write_text("left,right\n")
    (tmp_path / "text.csv").write_text("left,right\n0.5,abc\n")
    (tmp_path / "ragged.csv").write_text("left,right\n0.5\n")
    (tmp_path / "frames.csv").write_text("frame,left\n0,0.5\n0,0.5\n")
    np.save(tmp_path / "three.npy", np.zeros((2, 3)))
    (tmp_path / "x.txt").write_text("left\n1\n")
    for name, match in (("short.csv", "header row"), ("text.csv", "not a number"), ("ragged.csv", "line 2"),
                        ("frames.csv", "every frame"), ("three.npy", r"\(T, 2\) or \(T, 4\)"),
                        ("x.txt", "are read from")):
        with pytest.raises(FormatError, match=match) as e:
            load_contact_probabilities(tmp_path / name, POINTS, 2)
        assert name in str(e.value)
    with pytest.raises(FileNotFoundError):
        load_contact_probabilities(tmp_path / "missing.csv", POINTS, 2)


def test_evidence_thresholds_checked():
    with pytest.raises(ValueError, match="veto <= stay <= enter"):
        ContactEvidence(enter=0.4, stay=0.5)


def test_probabilities_lock_a_hovering_foot_and_veto_a_wrong_one(walk):
    """Raised 6 cm, the walk's feet are too high for the geometric test; an estimator that says "contact" where
    the ground truth stands brings those stances back. An estimator that says "no contact" removes them."""
    ground = PlaneGround.flat(0.0)
    truth = detect_contacts(walk, ground)
    assert truth.mask.any()
    raised = walk.translated([0.0, 0.06, 0.0])
    geometric = detect_contacts(raised, ground)
    assert geometric.mask.sum() < 0.2 * truth.mask.sum()
    confident = np.where(truth.mask, 0.95, 0.05)
    helped = detect_contacts(raised, ground, probabilities=confident)
    agree = np.mean(helped.mask == truth.mask)
    assert agree > 0.9 and helped.source == "detected+probabilities"
    vetoed = detect_contacts(walk, ground, probabilities=np.full(truth.mask.shape, 0.05))
    assert not vetoed.mask.any()
    unknown = detect_contacts(walk, ground, probabilities=np.full(truth.mask.shape, np.nan))
    assert np.array_equal(unknown.mask, truth.mask)
    with pytest.raises(ValueError, match="shape"):
        detect_contacts(walk, ground, probabilities=confident[:, :2])
