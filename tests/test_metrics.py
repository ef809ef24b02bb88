"""Metrics against hand-computed cases (issue 4)."""
from __future__ import annotations

import numpy as np
import pytest

import motionfix as mf
from motionfix import metrics
from motionfix.ground import PlaneGround
from motionfix.metrics import METRICS, evaluate
from motionfix.noise import corrupt


def standing(skeleton, n=20, fps=30.0, root_velocity=(0.0, 0.0, 0.0), height=0.0):
    """The zero pose translated so that its lowest point is at ``height``, moving at ``root_velocity`` (m/frame)."""
    joints = {j.name: (np.tile([0, 0, 0, 1.0], (n, 1)) if j.kind == "spherical" else np.zeros(n))
              for j in skeleton.movable}
    probe = mf.Motion(skeleton, fps, np.zeros((1, 3)), [[0, 0, 0, 1.0]],
                      {k: v[:1] for k, v in joints.items()})
    lift = -float(probe.kinematics.lowest_points.min()) + height
    root = np.zeros((n, 3)) + [0.0, lift, 0.0] + np.arange(n)[:, None] * np.asarray(root_velocity)
    return mf.Motion(skeleton, fps, root, np.tile([0, 0, 0, 1.0], (n, 1)), joints)


def test_constant_velocity_offsets_have_zero_acceleration_error(walk):
    p = metrics.keypoints(walk)
    rng = np.random.default_rng(1)
    v = rng.normal(size=(1, p.shape[1], 3)) * 0.01  # metres per frame, per joint
    pred = p + np.arange(len(p))[:, None, None] * v
    acc = metrics.acceleration_error(pred, p, walk.fps)
    assert acc.mm_per_frame2 == pytest.approx(0.0, abs=1e-9)
    assert metrics.acceleration_error(walk, walk, walk.fps).mm_per_frame2 == 0.0
    # root-aligned velocity error: |v_j - v_root| per frame for every joint, exactly
    expect = np.linalg.norm(v[0] - v[0, :1], axis=-1).mean() * 1000.0
    assert metrics.velocity_error(pred, p).mean_mm == pytest.approx(expect, rel=1e-9)


def test_acceleration_error_of_a_single_spike_is_analytic(walk):
    p = metrics.keypoints(walk)
    t_len, n_j = p.shape[:2]
    pred = p.copy()
    pred[10, 5] += [0.0, 0.03, 0.04]  # a 5 cm error of joint 5 at frame 10
    acc = metrics.acceleration_error(pred, p, walk.fps)
    # second differences at frames 9, 10, 11 change by e, -2e, e: total 4 * 50 mm over (T - 2) * J entries
    assert acc.mm_per_frame2 == pytest.approx(4 * 50.0 / ((t_len - 2) * n_j), rel=1e-9)
    assert acc.m_per_s2 == pytest.approx(acc.mm_per_frame2 * walk.fps ** 2 / 1000.0)
    assert acc.per_frame_mm_per_frame2.shape == (t_len - 2,)


def test_mpjpe_alignments(walk):
    moved = walk.translated([0.3, 0.0, 0.4])
    assert metrics.mpjpe(moved, walk).mean_mm == pytest.approx(0.0, abs=1e-9)
    assert metrics.mpjpe(moved, walk, align="none").mean_mm == pytest.approx(500.0)
    p = metrics.keypoints(walk)
    r = mf.rotations.to_matrix(mf.rotations.from_euler("xyz", [0.3, -0.5, 1.1]))
    similar = 1.2 * p @ r.T + [1.0, 2.0, 3.0]
    assert metrics.pa_mpjpe(similar, p).mean_mm == pytest.approx(0.0, abs=1e-6)
    assert metrics.mpjpe(similar, p).mean_mm > 50
    one = p.copy()
    one[:, 3] += [0.0, 0.0, 0.03]
    assert metrics.mpjpe(one, p).mean_mm == pytest.approx(30.0 / p.shape[1])
    with pytest.raises(ValueError, match="align"):
        metrics.mpjpe(p, p, align="bogus")


def test_body_lowered_by_3cm_shows_30mm_penetration(skeleton):
    on = standing(skeleton)
    assert metrics.penetration(on).mean_mm == pytest.approx(0.0, abs=1e-9)
    low = on.translated([0, -0.03, 0])
    pen = metrics.penetration(low)
    assert pen.mean_mm == pytest.approx(30.0)
    assert pen.max_mm == pytest.approx(30.0)
    assert pen.share_deeper == 1.0
    assert metrics.penetration(on.translated([0, -0.005, 0])).share_deeper == 0.0
    # ground objects: a raised floor, and a tilted plane against the support-point formula's level case
    assert metrics.penetration(on, PlaneGround.flat(0.02)).mean_mm == pytest.approx(20.0)
    assert metrics.penetration(on.translated([0, 0.05, 0])).mean_mm == 0.0


def test_tilted_ground_lowest_points_match_dense_sampling(walk):
    g = PlaneGround((0.0, -0.1, 0.0), (0.2, 1.0, -0.1))
    low = metrics.lowest_signed_distances(walk, g)
    # the foot links are boxes: their 8 corners bound the lowest point exactly
    sk, fk = walk.skeleton, walk.kinematics
    for name in sk.feet.values():
        j = sk.joint(name)
        box = [s for s in j.shapes if s.kind == "box"][0]
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * 0.5 * np.asarray(box.size)
        local = box.origin + corners @ mf.rotations.to_matrix(box.rotation).T
        world = fk.transform_points(name, local)
        np.testing.assert_allclose(low[:, j.index], g.signed_distance(world).min(axis=1), atol=1e-12)


def test_foot_sliding_1cm_per_frame_shows_10mm_skating(skeleton):
    slide = standing(skeleton, root_velocity=(0.01, 0.0, 0.0))
    mask = np.ones((slide.n_frames, len(skeleton.foot_points)), bool)
    sk = metrics.foot_skating(slide, mask)
    assert sk.mean_mm_per_frame == pytest.approx(10.0)
    assert sk.share_above_threshold == 1.0
    assert sk.contact_frames == mask.size
    still = metrics.foot_skating(standing(skeleton), mask)
    assert still.mean_mm_per_frame == pytest.approx(0.0, abs=1e-12)
    # vertical motion is not skating, and frames out of contact do not count
    lift = standing(skeleton, root_velocity=(0.0, 0.01, 0.0))
    assert metrics.foot_skating(lift, mask).mean_mm_per_frame == pytest.approx(0.0, abs=1e-12)
    none = metrics.foot_skating(slide, np.zeros_like(mask))
    assert none.contact_frames == 0 and none.mean_mm_per_frame == 0.0
    with pytest.raises(ValueError, match="shape"):
        metrics.foot_skating(slide, mask[:, :2])


def test_jitter_of_polynomials(skeleton):
    n, fps = 40, 30.0
    t = np.arange(n) / fps
    m = standing(skeleton, n=n, fps=fps)
    quad = m.replace(root_position=m.root_position + np.stack([0.5 * 2.0 * t ** 2, 0 * t, 0 * t], 1))
    assert metrics.jitter(quad).mean_m_per_s3 == pytest.approx(0.0, abs=1e-6)
    cubic = m.replace(root_position=m.root_position + np.stack([0.5 * t ** 3, 0 * t, 0 * t], 1))
    assert metrics.jitter(cubic).mean_m_per_s3 == pytest.approx(3.0, rel=1e-6)  # d^3/dt^3 (0.5 t^3) = 3


def test_joint_limit_violation(skeleton):
    m = standing(skeleton)
    assert metrics.joint_limit_violations(m).share == 0.0
    bent = m.replace(joint_rotations={**m.joint_rotations, "right_knee": np.full(m.n_frames, 0.2)})
    lim = metrics.joint_limit_violations(bent)
    n_limited = sum(j.limits is not None for j in skeleton.movable)
    assert lim.max_excess_rad["right_knee"] == pytest.approx(0.2)
    assert lim.mean_excess_rad == pytest.approx(0.2 / n_limited)
    assert lim.share == pytest.approx(1.0 / n_limited)


def test_angular_velocity_histogram_of_a_constant_spin(skeleton):
    n, fps, rate = 60, 30.0, 2.1
    m = standing(skeleton, n=n, fps=fps)
    q = mf.rotations.from_axis_angle(np.array([0.0, 1.0, 0.0]), rate * np.arange(n) / fps)
    spun = m.replace(joint_rotations={**m.joint_rotations, "chest": q})
    h = metrics.angular_velocity_histograms(spun)
    counts, edges = h["chest"]
    assert counts.sum() == n
    k = np.searchsorted(edges, rate) - 1
    assert counts[k] == n
    assert h["neck"][0][0] == n  # still joints sit in the first bin
    with pytest.raises(ValueError, match="bins"):
        metrics.angular_velocity_histograms(spun, bins=[1.0, 0.5])


def test_bone_length_variation_of_observed_points(skeleton, walk):
    assert metrics.bone_length_variation(walk).mean_std_mm == pytest.approx(0.0, abs=1e-9)
    fk = walk.kinematics
    pts = {n: np.asarray(fk.position(n)) for n in ("root", "chest", "neck")}
    stretch = 1.0 + 0.1 * np.sin(np.arange(walk.n_frames))
    pts["neck"] = pts["chest"] + (pts["neck"] - pts["chest"]) * stretch[:, None]
    obs = mf.Observations(points3d=pts)
    bl = metrics.bone_length_variation(walk.replace(observations=obs))
    length = np.linalg.norm(pts["neck"] - pts["chest"], axis=1)
    assert bl.source == "observations"
    assert bl.std_mm["chest-neck"] == pytest.approx(length.std() * 1000.0)
    assert bl.std_mm["root-chest"] == pytest.approx(0.0, abs=1e-9)
    # any named point tracks (an estimator's own joints)
    raw = metrics.point_bone_lengths({"a": np.zeros((4, 3)), "b": [[0, 1.0, 0], [0, 1.2, 0], [0, 1.0, 0], [0, 1.2, 0]]},
                                     [("a", "b")])
    assert raw.std_mm["a-b"] == pytest.approx(100.0) and raw.mean_length_m["a-b"] == pytest.approx(1.1)
    with pytest.raises(KeyError, match="no point track"):
        metrics.point_bone_lengths({"a": np.zeros((4, 3))}, [("a", "c")])


def test_evaluate_flat_dict_with_units(walk):
    noisy = corrupt(walk, seed=3)
    scores = evaluate(noisy, walk)
    assert set(scores) <= set(METRICS)
    assert {"mpjpe_mm", "accel_error_mm_per_frame2", "jitter_m_per_s3", "foot_skating_mm_per_frame",
            "penetration_mean_mm", "dynamics_residual_bw"} <= set(scores)
    assert all(np.isfinite(v) for v in scores.values())
    assert scores["mpjpe_mm"] > 20 and scores["accel_error_mm_per_frame2"] > 5
    clean = evaluate(walk, walk)
    assert clean["mpjpe_mm"] == 0.0 and clean["accel_error_mm_per_frame2"] == 0.0
    assert clean["jitter_m_per_s3"] < scores["jitter_m_per_s3"]
    no_gt = evaluate(noisy)
    assert "mpjpe_mm" not in no_gt and no_gt["jitter_m_per_s3"] == scores["jitter_m_per_s3"]
    for name, info in METRICS.items():
        assert info.unit and info.label and info.description
    with pytest.raises(ValueError, match="frames"):
        evaluate(walk.slice(0, 10), walk)


def test_accel_error_and_pa_mpjpe_match_reference_implementations(walk):
    """VIBE's ``compute_error_accel`` and a per-frame SciPy orthogonal-Procrustes PA-MPJPE, on random errors."""
    from scipy.linalg import orthogonal_procrustes

    gt = metrics.keypoints(walk)
    rng = np.random.default_rng(7)
    pred = gt + rng.normal(scale=0.03, size=gt.shape)
    # VIBE: second differences of root-aligned joints, norm, mean over joints then frames, x1000
    g, p = gt - gt[:, :1], pred - pred[:, :1]
    accel_gt = g[:-2] - 2 * g[1:-1] + g[2:]
    accel_pred = p[:-2] - 2 * p[1:-1] + p[2:]
    vibe = np.mean(np.linalg.norm(accel_pred - accel_gt, axis=2), axis=1).mean() * 1000
    assert metrics.acceleration_error(pred, gt, 30.0).mm_per_frame2 == pytest.approx(vibe, rel=1e-12)
    errs = []
    for a, b in zip(pred, gt):
        a0, b0 = a - a.mean(0), b - b.mean(0)
        r, s = orthogonal_procrustes(a0, b0)  # a0 @ r ~ b0, s = sum of singular values
        scale = s / np.sum(a0 ** 2)
        errs.append(np.linalg.norm(scale * a0 @ r - b0, axis=1).mean() * 1000)
    assert metrics.pa_mpjpe(pred, gt).mean_mm == pytest.approx(np.mean(errs), rel=1e-9)


def test_a_gliding_body_is_carried_by_its_sliding_feet(skeleton):
    """Standing still on the floor and gliding at 1 m/s: too fast for a foot lock, yet the soles carry the weight
    (no acceleration, so no residual) -- the support points (contacts.detect_support) push, the lock schedule has
    none. Lifted 5 cm, or gliding at 2 m/s 2 cm above the floor, the feet do not count and the whole weight is
    residual; gliding at 2 m/s on the floor, the soles touch it (ContactConfig.touch_height) and push."""
    from motionfix.centroidal import dynamics_residual
    from motionfix.contacts import detect_contacts, detect_support

    flat = PlaneGround.flat(0.0)
    glide = standing(skeleton, 20, root_velocity=(1.0 / 30.0, 0.0, 0.0))
    lock = detect_contacts(glide, flat)
    support = detect_support(glide, flat)
    assert not lock.mask.any() and support.mask.all() and support.source == "support"
    assert np.all(support.confidence == 0.5)
    assert evaluate(glide, ground=flat)["dynamics_residual_bw"] == pytest.approx(0.0, abs=1e-6)
    assert dynamics_residual(glide, lock, flat).mean_force_share == pytest.approx(1.0, abs=1e-6)
    for motion in (standing(skeleton, 20, height=0.02, root_velocity=(2.0 / 30.0, 0.0, 0.0)),
                   standing(skeleton, 20, height=0.05)):
        assert not detect_support(motion, flat).mask.any()
        assert evaluate(motion, ground=flat)["dynamics_residual_bw"] == pytest.approx(1.0, abs=1e-6)
    fast = standing(skeleton, 20, root_velocity=(2.0 / 30.0, 0.0, 0.0))
    assert detect_support(fast, flat).mask.all()
    assert evaluate(fast, ground=flat)["dynamics_residual_bw"] == pytest.approx(0.0, abs=1e-6)
    # a stance schedule is kept as it is, with its frames at full confidence
    still = standing(skeleton, 20)
    assert detect_support(still, flat, contacts=detect_contacts(still, flat)).confidence.max() == 1.0
    with pytest.raises(ValueError, match="contact mask must have shape"):
        detect_support(glide, flat, contacts=np.zeros((3, 4), bool))


def test_the_residual_lets_the_scored_motions_own_resting_feet_push(skeleton):
    """A body standing still on the floor, scored against a ground truth hovering 10 cm above it (which has no
    contact at all): the scored motion's own soles rest on the floor and carry it, so its residual is 0; with the
    ground truth's contacts alone (dynamics_residual_labelled_bw) the whole weight is residual. The ground truth
    scored against itself has only its own contacts: the whole weight."""
    flat = PlaneGround.flat(0.0)
    still, hovering = standing(skeleton, 20), standing(skeleton, 20, height=0.10)
    scored = evaluate(still, hovering, ground=flat)
    assert scored["dynamics_residual_bw"] == pytest.approx(0.0, abs=1e-6)
    assert scored["dynamics_residual_labelled_bw"] == pytest.approx(1.0, abs=1e-6)
    assert scored["dynamics_residual_feet_bw"] == pytest.approx(0.0, abs=1e-6)
    own = evaluate(hovering, hovering, ground=flat)
    assert own["dynamics_residual_bw"] == own["dynamics_residual_labelled_bw"] == pytest.approx(1.0, abs=1e-6)
