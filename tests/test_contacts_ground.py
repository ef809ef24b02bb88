"""Contact detection and ground fitting on real clips and analytic cases."""
import json

import numpy as np
import pytest

import motionfix as mf
from motionfix.contacts import (ContactConfig, ContactSchedule, apply_overrides, detect_contacts, estimate_ground,
                                restore_missed_stance, true_runs)
from motionfix.ground import PlaneGround, fit_ground


def test_walk_alternates_stance_feet(walk):
    s = detect_contacts(walk, PlaneGround.flat(0.0))
    left = s.mask[:, s.index("left_heel")] | s.mask[:, s.index("left_toe")]
    right = s.mask[:, s.index("right_heel")] | s.mask[:, s.index("right_toe")]
    assert not s.flight.any()  # walking: always a foot down
    assert 0.3 < left.mean() < 0.8 and 0.3 < right.mean() < 0.8
    assert (left ^ right).mean() > 0.6  # mostly single support, alternating
    # during a detected stance the point hardly moves
    fp = walk.kinematics.foot_points
    for name in s.points:
        j = s.index(name)
        for a, b in s.intervals(name):
            assert np.ptp(fp[a:b, j, [0, 2]], axis=0).max() < 0.05


def test_jump_has_a_flight_phase():
    jump = mf.load("example:jump")
    s = detect_contacts(jump)
    assert 0.1 < s.flight.mean() < 0.5
    # the flight frames are those where every foot point is high above the ground
    h = jump.kinematics.foot_points[..., 1].min(axis=1)
    assert np.median(h[s.flight]) > 0.1


def test_ground_follows_a_sunk_or_floating_motion(walk):
    for dy in (-0.05, 0.04):
        g, _ = estimate_ground(walk.translated([0, dy, 0]))
        g0, _ = estimate_ground(walk)
        assert g.level_height - g0.level_height == pytest.approx(dy, abs=2e-3)
        s0 = detect_contacts(walk)
        s = detect_contacts(walk.translated([0, dy, 0]))
        assert (s.mask == s0.mask).mean() > 0.97


def test_contacts_are_robust_to_jitter(walk):
    rng = np.random.default_rng(3)
    noisy = walk.replace(root_position=walk.root_position + rng.normal(0, 0.004, walk.root_position.shape))
    a = detect_contacts(walk, PlaneGround.flat(0.0)).mask
    b = detect_contacts(noisy, PlaneGround.flat(0.0)).mask
    assert (a == b).mean() > 0.9


def test_hysteresis_and_min_duration():
    cfg = ContactConfig(min_duration=0.1, min_gap=0.1)
    assert cfg.height_off >= cfg.height_on
    with pytest.raises(ValueError, match="must not be below"):
        ContactConfig(height_on=0.1, height_off=0.05)
    with pytest.raises(ValueError, match="must be positive"):
        ContactConfig(speed_on=0)


def test_no_contact_for_a_body_in_the_air(walk):
    s = detect_contacts(walk.translated([0, 1.0, 0]), PlaneGround.flat(0.0))
    assert not s.mask.any() and s.flight.all()
    assert any("no foot contact" in n for n in s.notes)


def test_fit_ground_is_robust_and_fits_tilts():
    rng = np.random.default_rng(0)
    xz = rng.uniform(-2, 2, size=(400, 2))
    y = 0.1 * xz[:, 0] - 0.05 * xz[:, 1] + 0.02 + rng.normal(0, 0.002, 400)
    y[:40] += rng.uniform(0.1, 0.5, 40)  # outlier "contacts" far above the floor
    pts = np.stack([xz[:, 0], y, xz[:, 1]], axis=1)
    g = fit_ground(pts)
    assert not g.is_level
    np.testing.assert_allclose(g.height(np.array([[1.0, 1.0], [-1.0, 0.5]])),
                               [0.1 - 0.05 + 0.02, -0.1 - 0.025 + 0.02], atol=3e-3)
    flat = fit_ground(pts * [1, 0, 1] + [0, 0.3, 0])
    assert flat.is_level and flat.level_height == pytest.approx(0.3)
    with pytest.raises(ValueError, match="no points"):
        fit_ground(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="point upwards"):
        PlaneGround((0, 0, 0), (1, 0, 0))


def test_plane_signed_distance():
    g = PlaneGround((0, 1, 0), (0, 2, 0))
    np.testing.assert_allclose(g.signed_distance(np.array([[3, 1.5, 4], [0, 0.2, 0]])), [0.5, -0.8])
    assert g.describe()["kind"] == "plane"


def test_overrides_force_and_refuse_contradictions(walk, tmp_path):
    s = detect_contacts(walk, PlaneGround.flat(0.0))
    o = apply_overrides(s, {"contact": {"left": [[0, 5]]}, "no_contact": {"right_toe": [[0, 3]]}})
    assert o.mask[0:5, o.index("left_heel")].all() and o.mask[0:5, o.index("left_toe")].all()
    assert not o.mask[0:3, o.index("right_toe")].any()
    assert o.source == "detected+overrides"
    with pytest.raises(ValueError, match="contradictory contact overrides for left_toe at frame 2"):
        apply_overrides(s, {"contact": {"left": [[0, 5]]}, "no_contact": {"left_toe": [[2, 3]]}})
    with pytest.raises(KeyError, match="unknown foot point"):
        apply_overrides(s, {"contact": {"tail": [[0, 5]]}})
    with pytest.raises(ValueError, match="outside the clip"):
        apply_overrides(s, {"contact": {"left": [[30, 99]]}})
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"contact": {"right_heel": [[10, 12]]}}))
    assert apply_overrides(s, f).mask[10:12, s.index("right_heel")].all()
    f.write_text("{bad")
    with pytest.raises(mf.FormatError, match="cannot parse contact overrides"):
        apply_overrides(s, f)


def test_schedule_round_trips_through_intervals(walk):
    s = detect_contacts(walk)
    d = s.to_dict()
    back = ContactSchedule.from_intervals(d["points"], d["n_frames"], d["intervals"])
    np.testing.assert_array_equal(back.mask, s.mask)


def test_mask_of_follows_the_requested_order_and_leaves_unknown_points_out():
    mask = np.array([[True, False], [False, True], [True, True]])
    s = ContactSchedule(("left_heel", "right_toe"), mask)
    got = s.mask_of(["right_toe", "left_toe", "left_heel"])
    np.testing.assert_array_equal(got, np.stack([mask[:, 1], np.zeros(3, bool), mask[:, 0]], axis=1))
    assert s.mask_of([]).shape == (3, 0)


def _lying(skeleton, n, lift=0.0, speed=0.0, fps=30.0):
    """The zero pose turned 90 degrees about x (lying on its back or front), its lowest point ``lift`` above the
    floor, sliding along x at ``speed`` m/s."""
    from motionfix import rotations as rot

    joints = {j.name: (rot.identity((n,)) if j.kind == "spherical" else np.zeros(n)) for j in skeleton.movable}
    q = np.tile(rot.from_axis_angle(np.array([1.0, 0, 0]), np.array([np.pi / 2]))[0], (n, 1))
    probe = mf.Motion(skeleton, fps, np.zeros((n, 3)), q, joints)
    root = np.zeros((n, 3))
    root[:, 1] = lift - probe.kinematics.lowest_points[0].min()
    root[:, 0] = speed * np.arange(n) / fps
    return mf.Motion(skeleton, fps, root, q, joints)


def test_body_contacts_of_a_body_lying_on_the_floor(skeleton):
    from motionfix.contacts import detect_body_contacts

    flat = PlaneGround.flat(0.0)
    lying = detect_body_contacts(_lying(skeleton, 10), flat)
    assert lying.points == skeleton.body_contact_links and lying.source == "detected-body"
    assert "left_ankle" not in lying.points and "root" in lying.points  # feet push at their foot points instead
    low = _lying(skeleton, 10).kinematics.lowest_points[0]
    touching = {n for n in skeleton.body_contact_links if low[skeleton.index(n)] < 0.03}
    assert touching and {n for i, n in enumerate(lying.points) if lying.mask[:, i].all()} == touching
    assert not lying.mask[:, [i for i, n in enumerate(lying.points) if n not in touching]].any()
    # 5 cm above the floor and still, only links with no foot below them (the humanoid's trunk above the pelvis and
    # its arms) rest there (ContactConfig.rest_height: a planted hand's fingers reach below its sphere); 12 cm up,
    # nothing touches
    footless = {"chest", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow",
                "left_wrist"}
    five = detect_body_contacts(_lying(skeleton, 10, lift=0.05), flat)
    resting = {n for i, n in enumerate(five.points) if five.mask[:, i].any()}
    assert resting and resting <= footless
    assert resting == {n for n in footless if low[skeleton.index(n)] + 0.05 < 0.10}
    assert not detect_body_contacts(_lying(skeleton, 10, lift=0.12), flat).mask.any()
    # sliding at 3 m/s, only what touches the floor (below ContactConfig.touch_height) pushes, whatever its speed
    slide = detect_body_contacts(_lying(skeleton, 10, speed=3.0), flat)
    touch = {n for n in skeleton.body_contact_links if low[skeleton.index(n)] < 0.01}
    assert touch and touch <= touching
    assert {n for i, n in enumerate(slide.points) if slide.mask[:, i].any()} == touch
    # ... and 2 cm up, near but not touching, too fast to count
    assert not detect_body_contacts(_lying(skeleton, 10, lift=0.02, speed=3.0), flat).mask.any()
    assert detect_body_contacts(_lying(skeleton, 10, lift=0.02), flat).mask.any()
    # a walk touches with its feet only
    walk = mf.load("example:walk")
    assert not detect_body_contacts(walk).mask.any()


def _toe_down(skeleton, n, angle):
    """The zero pose, still, its left foot turned ``angle`` rad about its lateral axis towards pointing down, root
    placed so that the left heel point is 1 cm above the floor."""
    from motionfix import rotations as rot

    heel, toe = (next(fp for fp in skeleton.foot_points if fp.joint == "left_ankle" and fp.name.endswith(k))
                 for k in ("heel", "toe"))
    forward = np.asarray(toe.offset, float) - np.asarray(heel.offset, float)
    axis = np.cross(forward, [0.0, -1.0, 0.0])
    joints = {j.name: (rot.identity((n,)) if j.kind == "spherical" else np.zeros(n)) for j in skeleton.movable}
    joints["left_ankle"] = np.tile(rot.from_rotvec(angle * axis / np.linalg.norm(axis)), (n, 1))
    q = rot.identity((n,))
    probe = mf.Motion(skeleton, 30.0, np.zeros((n, 3)), q, joints)
    root = np.zeros((n, 3))
    root[:, 1] = 0.01 - probe.kinematics.foot_points[0, skeleton.foot_points.index(heel), 1]
    return mf.Motion(skeleton, 30.0, root, q, joints), skeleton.foot_points.index(heel)


def test_a_heel_over_a_foot_pointing_into_the_floor_is_not_in_contact(skeleton):
    flat = PlaneGround.flat(0.0)
    down, heel = _toe_down(skeleton, 12, np.radians(80.0))
    gap = down.kinematics.foot_points[0, heel, 1] - down.kinematics.lowest_points[0, skeleton.index("left_ankle")]
    assert gap > ContactConfig().sole_gap  # the toe end is the foot's lowest point, far below the heel
    assert not detect_contacts(down, flat).mask[:, heel].any()
    assert detect_contacts(down, flat, ContactConfig(sole_gap=np.inf)).mask[:, heel].all()
    # tilted a little (a heel strike), the heel is the foot's lowest point and stands
    strike, heel = _toe_down(skeleton, 12, np.radians(-15.0))
    assert detect_contacts(strike, flat).mask[:, heel].all()
    with pytest.raises(ValueError, match="sole_gap"):
        ContactConfig(sole_gap=0.0)


# ---- stances hidden by a floating estimate --------------------------------------------------------------------------
def test_restore_missed_stance_finds_the_stances_of_a_floating_walk(walk, floating_walk):
    g = PlaneGround.flat(0.0)
    truth = detect_contacts(walk, g)
    s = detect_contacts(floating_walk, g)
    (a, b), = true_runs(s.flight)  # raised by 10 cm, no foot is near the ground: a 0.67 s "flight"
    assert b - a >= 18
    restored, flights = restore_missed_stance(floating_walk, s, g)
    assert flights == [(a, b)]
    assert not restored.flight.any()
    # the restored stances are the walk's own: the same point-frames as on the ground, up to a frame at the ends
    assert (restored.mask == truth.mask)[a:b].mean() > 0.9
    # outside the implausible flight nothing changes; what was added has confidence 0.5 and a note
    np.testing.assert_array_equal(restored.mask[:a], s.mask[:a])
    np.testing.assert_array_equal(restored.mask[b:], s.mask[b:])
    added = restored.mask & ~s.mask
    assert added.any() and np.all(restored.confidence[added] == 0.5)
    np.testing.assert_array_equal(restored.confidence[~added], s.confidence[~added])
    assert "does not fall freely" in restored.notes[-1]


def test_restore_missed_stance_keeps_real_flights_and_body_support(walk, floating_walk):
    g = PlaneGround.flat(0.0)
    jump = mf.load(mf.example_path("jump"))
    s = detect_contacts(jump, g)
    assert s.flight.sum() > 20  # the jump's flight falls freely: not a missed stance
    assert restore_missed_stance(jump, s, g) == (s, [])
    # a float that a body link supports (hands, knees) is not a missed foot stance either
    f = detect_contacts(floating_walk, g)
    body = np.ones(floating_walk.n_frames, bool)
    assert restore_missed_stance(floating_walk, f, g, body=body) == (f, [])
    # a float higher than max_height is flagged but gets no stance: no foot is near enough to the ground
    restored, flights = restore_missed_stance(floating_walk, f, g, max_height=0.02)
    assert len(flights) == 1 and restored is f


def test_restore_missed_stance_leaves_a_crawl_on_its_knees():
    # the crawl rests on knees and hands, its feet in the air; raised by 8 cm (and told that no link touches the
    # ground) its CoM hangs level: an implausible flight, but no foot stands below the rest of the body, so no stance
    # is invented
    g = PlaneGround.flat(0.0)
    crawl = mf.load(mf.example_path("crawl")).translated([0.0, 0.08, 0.0])
    s = detect_contacts(crawl, g)
    assert not s.mask.any()
    restored, flights = restore_missed_stance(crawl, s, g, body=np.zeros(crawl.n_frames, bool))
    assert flights == [(0, crawl.n_frames)] and restored is s


def test_restore_missed_stance_rejects_bad_arguments(walk):
    g = PlaneGround.flat(0.0)
    s = detect_contacts(walk, g)
    with pytest.raises(ValueError, match="min_fall"):
        restore_missed_stance(walk, s, g, min_fall=0.0)
    with pytest.raises(ValueError, match="min_fall"):
        restore_missed_stance(walk, s, g, min_fall=1.5)
    short = ContactSchedule(s.points, s.mask[:-1], s.confidence[:-1], "given")
    with pytest.raises(ValueError, match="shape"):
        restore_missed_stance(walk, short, g)
