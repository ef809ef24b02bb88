"""trajopt: symbolic FK against numpy FK, the banded solver against a dense solve, and the cleaner's guarantees
(noise-free input kept, lowered input put back on the ground, stance points locked, limits, determinism, bad input)."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import motionfix as mf
import trajopt
from motionfix import rotations as rot
from motionfix.contacts import ContactSchedule
from motionfix.ground import PlaneGround
from trajopt.config import CleanConfig
from trajopt.problem import build_problem
from trajopt.symbolic import Feature, apply_corrections, evaluate_stages, pack_globals, stage_function


@pytest.fixture(scope="module")
def walk30(walk):
    from motionfix.resample import resample

    return resample(walk, 30.0)


@pytest.fixture(scope="module")
def noisy_walk(walk30):
    from motionfix.noise import corrupt

    return corrupt(walk30, seed=3)


@pytest.fixture(scope="module")
def noisy_result(noisy_walk):
    return trajopt.clean(noisy_walk, K())


def K(**changes) -> CleanConfig:
    """The kinematic stage alone (these tests check its guarantees; the dynamics stage has its own tests)."""
    return CleanConfig(dynamics=False, **changes)


def _static(skeleton, motion: mf.Motion, n: int, lift: float = 0.0, frame: int = 6) -> mf.Motion:
    """Frame ``frame`` of ``motion`` (the walk's right foot flat, the left one swinging) held for ``n`` frames, lifted
    so that its lowest point is ``lift`` above y = 0."""
    pose = motion.to_array()[frame:frame + 1]
    m = mf.Motion.from_array(skeleton, 30.0, np.repeat(pose, n, axis=0))
    return m.translated([0.0, lift - float(np.min(m.kinematics.lowest_points)), 0.0])


# ---- symbolic kinematics -------------------------------------------------------------------------------------------
def test_symbolic_fk_matches_numpy_fk(skeleton, walk):
    stage = stage_function(skeleton)
    vl, fl = stage.variables, stage.features
    rng = np.random.default_rng(0)
    poses = walk.to_array()
    x = rng.normal(0.0, 0.2, (walk.n_frames, vl.size))
    feats, jac = evaluate_stages(stage, x, poses, pack_globals())
    moved = mf.Motion.from_array(skeleton, walk.fps, apply_corrections(skeleton, poses, x))
    fk = moved.kinematics
    pos = np.stack([feats[:, fl.slices[f"position:{n}"]] for n in skeleton.names], axis=1)
    coms = np.stack([feats[:, fl.slices[f"com:{n}"]] for n in skeleton.names], axis=1)
    feet = np.stack([feats[:, fl.slices[f"foot:{p.name}"]] for p in skeleton.foot_points], axis=1)
    np.testing.assert_allclose(pos, fk.positions, atol=1e-9)
    np.testing.assert_allclose(coms, fk.link_coms, atol=1e-9)
    np.testing.assert_allclose(feet, fk.foot_points, atol=1e-9)
    np.testing.assert_allclose(feats[:, fl.slices["body_com"]], fk.com, atol=1e-9)
    low = np.full((walk.n_frames, len(skeleton.joints)), np.inf)
    for name in fl.names(Feature.SHAPE_LOW):
        j = skeleton.index(name.split(":")[0])
        low[:, j] = np.minimum(low[:, j], feats[:, fl.slice_of(Feature.SHAPE_LOW, name)][:, 0])
    np.testing.assert_allclose(low, fk.lowest_points, atol=1e-9)
    for name in skeleton.revolute:
        np.testing.assert_allclose(feats[:, fl.slices[f"hinge:{name}"]][:, 0], moved.joint_rotations[name], atol=1e-12)
    # rotation-vector corrections are exactly geodesic distances from the input
    for name in skeleton.spherical:
        d = rot.geodesic_angle(walk.joint_rotations[name], moved.joint_rotations[name])
        np.testing.assert_allclose(d, np.linalg.norm(x[:, vl.slices[name]], axis=1), atol=1e-9)
    # CasADi's Jacobian against central differences
    eps = 1e-6
    for i in (0, 4, vl.slices["left_knee"].start, vl.slices["right_ankle"].start + 2):
        xp, xm = x.copy(), x.copy()
        xp[:, i] += eps
        xm[:, i] -= eps
        fd = (evaluate_stages(stage, xp, poses, pack_globals(), jacobian=False)
              - evaluate_stages(stage, xm, poses, pack_globals(), jacobian=False)) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, i], fd, atol=2e-6)


def test_symbolic_jacobian_finite_at_zero_correction(skeleton, walk):
    stage = stage_function(skeleton)
    feats, jac = evaluate_stages(stage, np.zeros((3, stage.variables.size)), walk.to_array()[:3], pack_globals())
    assert np.all(np.isfinite(jac))
    np.testing.assert_allclose(np.stack([feats[:, stage.features.slices[f"position:{n}"]] for n in skeleton.names], 1),
                               walk.kinematics.positions[:3], atol=1e-12)


def test_compiled_frame_loop_matches_casadi(skeleton, walk):
    """The compiled library's loop over frames (two halves on two threads) gives CasADi's own mapped evaluation of
    the same function, bit for bit, with and without Jacobians; bad shapes are refused."""
    from trajopt import symbolic as S

    from motionfix.resample import tile
    from motionfix.threads import MIN_SPLIT_FRAMES

    stage = stage_function(skeleton)
    if stage.library is None:
        pytest.skip("no C compiler: the stage runs in CasADi's virtual machine")
    for clip in (walk, tile(walk, 2 * MIN_SPLIT_FRAMES + 7)):  # one call, and two halves
        t = clip.n_frames
        x = np.random.default_rng(4).normal(0, 0.05, (t, stage.variables.size))
        loop = S.evaluate_stages_buffered(stage, t)
        mapped = S._MappedEvaluator(stage, t)
        assert isinstance(loop, S._FrameLoopEvaluator)
        f1, j1 = loop(x, clip.to_array(), pack_globals())
        f0, j0 = mapped(x, clip.to_array(), pack_globals())
        np.testing.assert_array_equal(f1, f0)
        np.testing.assert_array_equal(j1, j0)
        np.testing.assert_array_equal(loop(x, clip.to_array(), pack_globals(), jacobian=False), f0)
    with pytest.raises(ValueError, match="stage evaluation needs"):
        loop(x[:-1], clip.to_array(), pack_globals())


def test_camera_projection_rows(skeleton, walk):
    cam = mf.Camera(np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]]), np.eye(3), np.array([0.0, -1.0, 4.0]))
    stage = stage_function(skeleton, camera=True)
    feats = evaluate_stages(stage, np.zeros((walk.n_frames, stage.variables.size)), walk.to_array(),
                            pack_globals(camera=cam), jacobian=False)
    uv = feats[:, stage.features.slices["uv:left_wrist"]]
    np.testing.assert_allclose(uv, cam.project(walk.kinematics.position("left_wrist")), atol=1e-8)


def test_feature_accessor_names_the_rows(skeleton):
    """Rows are chosen by kind and name; every row belongs to exactly one item, in layout order."""
    fl = stage_function(skeleton).features
    assert fl.names(Feature.POSITION) == tuple(skeleton.names)
    assert fl.names(Feature.FOOT) == tuple(fp.name for fp in skeleton.foot_points)
    assert fl.names(Feature.UV) == ()
    np.testing.assert_array_equal(fl.rows_of(Feature.VARIABLES), np.arange(stage_function(skeleton).variables.size))
    heel = skeleton.foot_points[0].name
    assert fl.slice_of(Feature.FOOT, heel) == fl.slices[Feature.FOOT.key(heel)]
    np.testing.assert_array_equal(fl.rows_of(Feature.BODY_COM), np.arange(fl.size)[fl.slice_of(Feature.BODY_COM)])
    every = np.concatenate([fl.rows_of(kind) for kind in Feature])
    np.testing.assert_array_equal(every, np.arange(fl.size))
    with pytest.raises(KeyError, match="foot:nose"):
        fl.rows_of(Feature.FOOT, ["nose"])


def test_terms_by_keyword_and_builders():
    from trajopt.problem import Term, cost, equality, inequality

    rows = np.arange(3)
    w = np.ones((5, 3))
    c = cost("c", rows, w, huber=1.5, group=3, unit="m")
    assert (c.kind, c.stencil, c.huber, c.group) == ("cost", (1.0,), 1.5, 3)
    np.testing.assert_array_equal(c.target, np.zeros((5, 3)))
    e = equality("e", rows, w[:-1], stencil=(-1.0, 1.0))
    assert e.kind == "equality" and e.stencil == (-1.0, 1.0)
    i = inequality("i", rows, w, target=np.full((5, 3), 0.1), softness=2e-3)
    assert i.kind == "inequality" and i.softness == 2e-3
    with pytest.raises(TypeError):
        Term("t", "cost", rows, (1.0,), w, w)  # keywords only
    with pytest.raises(ValueError, match="term bad"):
        cost("bad", rows, np.ones((5, 2)))


def test_joint_limit_sides_have_their_own_names(walk30):
    from trajopt.problem import JOINT_LIMITS_LOWER, JOINT_LIMITS_UPPER

    m = walk30.slice(0, 10)
    pb = build_problem(m, K(), None, PlaneGround.flat(0.0))
    lower, upper = pb.term(JOINT_LIMITS_LOWER), pb.term(JOINT_LIMITS_UPPER)
    np.testing.assert_array_equal(lower.rows, upper.rows)
    assert lower.stencil == (1.0,) and upper.stencil == (-1.0,)
    knee = list(pb.features.names(Feature.HINGE)).index("left_knee")
    lo, hi = m.skeleton.joint("left_knee").limits
    margin = K().inequality_tolerance
    assert lower.target[0, knee] == lo + margin and upper.target[0, knee] == -hi + margin


def test_solver_options_are_documented_and_checked():
    import dataclasses

    from motionfix.options import describe
    from trajopt.solver import SolverOptions

    for f in dataclasses.fields(SolverOptions):
        assert describe(f)
    assert SolverOptions(backtrack=[0.5, 0.1]).backtrack == (0.5, 0.1)
    assert SolverOptions.from_dict(SolverOptions().to_dict()) == SolverOptions()
    assert SolverOptions.from_dict({"reuse": 0, "tolerance": 1, "backtrack": [0.5]}) == \
        SolverOptions(reuse=0, tolerance=1.0, backtrack=(0.5,))
    with pytest.raises(ValueError, match="unknown solver options \\['reuse_gian'\\]"):
        SolverOptions.from_dict({"reuse_gian": 0.3})
    with pytest.raises(ValueError, match="'threads' must be like 2"):
        SolverOptions.from_dict({"threads": 1.5})
    with pytest.raises(ValueError, match="my.toml: SolverOptions.reuse_gain"):
        SolverOptions.from_dict({"reuse_gain": -1}, "my.toml")
    for bad in ({"max_iterations": -1}, {"tolerance": -1e-3}, {"backtrack": (0.5, 2.0)}, {"threads": 0},
                {"penalty_growth": 0.5}):
        name = next(iter(bad))
        with pytest.raises(ValueError, match=f"SolverOptions.{name}"):
            SolverOptions(**bad)


# ---- the banded Gauss-Newton system --------------------------------------------------------------------------------
def test_banded_normal_equations_match_dense_jacobian(walk30):
    from trajopt import transcription as S
    from trajopt.symbolic import evaluate_stages_buffered

    m = walk30.slice(0, 8)
    contacts = mf.contacts.detect_contacts(m, PlaneGround.flat(0.0))
    pb = build_problem(m, K(), contacts, PlaneGround.flat(0.0))
    t, n = pb.n_frames, pb.variables.size
    ev = evaluate_stages_buffered(pb.stage, t)
    x = np.random.default_rng(1).normal(0, 0.01, (t, n))
    feats, jac = ev(x, pb.poses, pb.globals)
    lin = []
    for tm in pb.terms:
        v = S._term_values(tm, feats)
        lin.append((tm, S._inequality_linearization(tm, v) if tm.kind == "inequality" else (tm.weight, v)))
    grad, blocks = S._assemble(pb, S._Structure(pb), feats, jac, lin, [])
    from trajopt.banded import band_storage

    ab = band_storage(blocks, slice(0, t))
    u = ab.shape[0] - 1
    assert u == pb.bandwidth * n - 1
    dense = np.zeros((t * n, t * n))
    for j in range(t * n):
        for i in range(j, min(t * n, j + u + 1)):  # LAPACK's lower band storage: ab[i - j, j] = H[i, j]
            dense[i, j] = dense[j, i] = ab[i - j, j]
    # the same from an explicit stacked Jacobian of all weighted residuals
    rows, res = [], []
    for tm, (w, e) in lin:
        for s in range(w.shape[0]):
            for r_i, row in enumerate(tm.rows):
                jr = np.zeros(t * n)
                for a, c in enumerate(tm.stencil):
                    jr[(s + a) * n:(s + a + 1) * n] += c * jac[s + a, row]
                sw = np.sqrt(w[s, r_i])
                rows.append(sw * jr)
                res.append(sw * e[s, r_i])
    jd = np.array(rows)
    np.testing.assert_allclose(dense, jd.T @ jd, rtol=1e-9, atol=1e-9 * np.abs(dense).max())
    np.testing.assert_allclose(grad.reshape(-1), jd.T @ np.array(res), rtol=1e-9, atol=1e-9 * np.abs(grad).max())
    # single-precision products (the solver's default; compiled on the Jacobian's sparsity where there is a C
    # compiler): the same matrix to float32 rounding, the same double-precision gradient (summed in another order)
    grad32, blocks32 = S._assemble(pb, S._Structure(pb), feats, jac, lin, [], np.float32)
    np.testing.assert_allclose(grad32, grad, rtol=1e-13, atol=1e-13 * np.abs(grad).max())
    for b64, b32 in zip(blocks, blocks32):
        assert b32.dtype == np.float32
        np.testing.assert_allclose(b32, b64, rtol=0, atol=1e-6 * np.abs(b64).max())
        assert np.abs(b32 - b64).max() > 0  # really computed in single precision
    # the banded product used by the single-precision factorisation's refinement is the dense one
    v = np.random.default_rng(2).normal(size=(t, n))
    np.testing.assert_allclose(S._band_matvec(blocks, v).reshape(-1), dense @ v.reshape(-1), rtol=1e-10,
                               atol=1e-10 * np.abs(dense).max())


def test_two_threads_give_the_one_thread_solution(noisy_walk):
    """The products split over frames are bit-identical; the factorisation split at a separator differs by float32
    rounding only: the same iterations and the same cleaned motion to well under a millimetre."""
    from trajopt import transcription as S
    from trajopt.solver import SolverOptions
    from trajopt.symbolic import evaluate_stages_buffered

    clip = noisy_walk.slice(0, 120)
    contacts = mf.contacts.detect_contacts(clip, PlaneGround.flat(0.0))
    pb = build_problem(clip, K(), contacts, PlaneGround.flat(0.0))
    ev = evaluate_stages_buffered(pb.stage, pb.n_frames)
    feats, jac = ev(np.random.default_rng(3).normal(0, 0.01, (pb.n_frames, pb.variables.size)), pb.poses, pb.globals)
    lin = [(tm, S._inequality_linearization(tm, S._term_values(tm, feats)) if tm.kind == "inequality"
            else (tm.weight, S._term_values(tm, feats))) for tm in pb.terms]
    one = S._assemble(pb, S._Structure(pb), feats, jac, lin, [], np.float32, threads=1)
    two = S._assemble(pb, S._Structure(pb), feats, jac, lin, [], np.float32, threads=2)
    np.testing.assert_array_equal(one[0], two[0])
    for a, b in zip(one[1], two[1]):
        np.testing.assert_array_equal(a, b)
    results = [trajopt.clean(clip, K(), options=SolverOptions(max_iterations=K().max_iterations, threads=th))
               for th in (1, 2)]
    assert [r.status for r in results] == ["converged"] * 2
    assert results[0].stats.iterations == results[1].stats.iterations
    gap = np.linalg.norm(results[0].motion.kinematics.positions - results[1].motion.kinematics.positions, axis=-1)
    assert gap.max() < 1e-4, gap.max()


def test_fast_solver_paths_reach_the_plain_solution(noisy_walk):
    """Chord steps, backtracking and the single-precision factorisation change the path, not the answer: the
    cleaned motion matches that of plain double-precision Levenberg-Marquardt to well under the noise."""
    from trajopt.solver import SolverOptions

    clip = noisy_walk.slice(0, 90)
    fast = trajopt.clean(clip, K())
    plain = trajopt.clean(clip, K(), options=SolverOptions(max_iterations=K().max_iterations, reuse=0, backtrack=(),
                                                           float32_factorization=False, float32_products=False))
    assert fast.status == plain.status == "converged"
    gap = np.linalg.norm(fast.motion.kinematics.positions - plain.motion.kinematics.positions, axis=-1)
    assert gap.mean() < 2e-3, gap.mean()
    assert gap.max() < 1e-2, gap.max()


# ---- cleaning guarantees -------------------------------------------------------------------------------------------
def test_noise_free_static_pose_changes_less_than_1mm(skeleton, walk30):
    """A motion consistent with its contact labels (a held pose whose labelled stance point is on the floor)."""
    m = _static(skeleton, walk30, 40)
    heights = np.asarray(m.kinematics.foot_points)[..., 1]
    contacts = ContactSchedule(tuple(p.name for p in skeleton.foot_points), heights < 1e-3)
    assert contacts.mask.any()
    r = trajopt.clean(m, K(ground_height=0.0), contacts=contacts)
    assert r.status == "converged", r.stats
    change = np.abs(r.motion.kinematics.positions - m.kinematics.positions).max()
    assert change < 1e-3


def test_noise_free_uniform_flight_changes_less_than_1mm(skeleton, walk30):
    m = _static(skeleton, walk30, 40, lift=0.5)
    m = m.replace(root_position=m.root_position + np.outer(np.arange(40) / 30.0, [1.2, 0.0, -0.3]))
    none = ContactSchedule(tuple(p.name for p in skeleton.foot_points), np.zeros((40, 4), bool))
    r = trajopt.clean(m, K(ground_height=0.0), contacts=none)
    assert r.status == "converged"
    assert np.abs(r.motion.kinematics.positions - m.kinematics.positions).max() < 1e-3
    assert any("no foot contact" in w for w in r.warnings)


def _sole_heights_in_contact(r) -> np.ndarray:
    """Lowest heights of each foot's collision box over the frames where one of its foot points is in contact."""
    sk = r.motion.skeleton
    low = np.asarray(r.motion.kinematics.lowest_points)
    out = []
    for side in ("left", "right"):
        cols = [r.contacts.index(fp.name) for fp in sk.foot_points if fp.side == side]
        foot = sk.joint(next(fp.joint for fp in sk.foot_points if fp.side == side)).index
        out.append(low[r.contacts.mask[:, cols].any(axis=1), foot])
    return np.concatenate(out)


def test_sole_keeps_its_reference_tilt_in_contact(walk30):
    """A foot in contact rests on the lower corner of its sole edge, with the sideways tilt of the (noise-free)
    input: the contact point (the edge's centre) sits half that tilt above the ground, and the pose is unchanged."""
    from trajopt.problem import _edge_corners, build_problem

    m = walk30.slice(0, 30)
    config = K(ground_height=0.0, place_on_floor=False, reference_cutoff_hz=0.0)  # the input is its own reference
    r = trajopt.clean(m, config)
    assert r.status == "converged"
    pb = build_problem(m, config, r.contacts, PlaneGround.flat(0.0))
    fc, gc = pb.term("flat_contact"), pb.term("ground_contact")
    on = gc.weight > 0
    assert on.any()
    # the targets: lower corner at 0, the other at the tilt, the centre at half of it
    corners = fc.target.reshape(fc.target.shape[0], -1, 2)
    assert np.all(corners.min(axis=-1)[on] == 0.0)
    np.testing.assert_allclose(gc.target[on], 0.5 * corners.max(axis=-1)[on], atol=1e-12)
    # and they hold at the solution
    fl = pb.features
    from trajopt.symbolic import evaluate_stages

    x = np.zeros((m.n_frames, pb.variables.size))
    cleaned = evaluate_stages(pb.stage, x, r.motion.to_array(), pb.globals, jacobian=False)
    np.testing.assert_allclose(cleaned[:, fc.rows][np.repeat(on, 2, axis=1)],
                               fc.target[np.repeat(on, 2, axis=1)], atol=1e-4)
    assert set(_edge_corners(m.skeleton, m.skeleton.foot_points[0])) <= set(fl.names(Feature.SHAPE_LOW))


def test_lowered_motion_comes_back_onto_the_ground(walk30):
    lowered = walk30.translated([0.0, -0.05, 0.0])
    assert lowered.kinematics.lowest_points.min() < -0.04
    for config in (K(), K(ground_height=0.0)):
        r = trajopt.clean(lowered, config)
        assert r.status == "converged"
        fk = r.motion.kinematics
        assert fk.lowest_points.min() > -1e-3
        soles = _sole_heights_in_contact(r)
        assert soles.size and np.abs(soles).max() < 1e-3
        # it came back up, not merely re-fitted
        assert np.median(r.motion.root_position[:, 1] - lowered.root_position[:, 1]) > 0.03


def test_stance_points_locked_within_contact_intervals(noisy_result):
    r = noisy_result
    assert r.status == "converged"
    fk = r.motion.kinematics
    pts = np.asarray(fk.foot_points)
    checked = 0
    for j, name in enumerate(r.contacts.points):
        for a, b in r.contacts.intervals(name):
            drift = np.linalg.norm(pts[a:b, j] - pts[a, j], axis=1).max()
            assert drift < 1e-4, (name, a, b, drift)
            checked += 1
    assert checked >= 4
    # the sole rests on the ground: the foot's lowest point is on it whenever one of its points is in contact
    assert np.abs(_sole_heights_in_contact(r) - r.ground.level_height).max() < 1e-4


def test_clean_improves_noisy_input_and_respects_constraints(walk30, noisy_walk, noisy_result):
    from motionfix import metrics

    r = noisy_result
    before = metrics.evaluate(noisy_walk, walk30)
    after = metrics.evaluate(r.motion, walk30)
    assert after["accel_error_mm_per_frame2"] < 0.5 * before["accel_error_mm_per_frame2"]
    assert after["mpjpe_mm"] < before["mpjpe_mm"]
    assert r.motion.kinematics.lowest_points.min() > -1e-3
    for name in r.motion.skeleton.revolute:
        lo, hi = r.motion.skeleton.joint(name).limits
        a = r.motion.joint_rotations[name]
        assert a.min() >= lo - 1e-3 and a.max() <= hi + 1e-3
    assert set(r.objective) >= {"rotation_fidelity", "acceleration", "penetration"}
    assert r.stats.violations["stance"] <= r.stats.tolerance
    assert r.motion.metadata["clean"]["status"] == "converged"
    assert r.dynamics is None
    # the input is left as it was
    assert noisy_walk.root_position.flags.writeable is False


def test_deterministic(noisy_walk, noisy_result):
    again = trajopt.clean(noisy_walk, K())
    np.testing.assert_array_equal(again.motion.to_array(), noisy_result.motion.to_array())


def test_joint_limits_enforced(walk30):
    bent = dict(walk30.joint_rotations)
    bent["left_knee"] = np.full(walk30.n_frames, 0.25)  # hyperextended: the knee's upper limit is 0
    m = walk30.replace(joint_rotations=bent)
    r = trajopt.clean(m, K())
    assert r.status == "converged"
    assert r.motion.joint_rotations["left_knee"].max() <= 1e-3


def test_windows_blend_without_seams(skeleton, walk30):
    """Windowed solves agree with the whole-clip solve up to the long-range drift that windows cannot see (stance
    chains and the root's robust fidelity couple the whole clip), and show no jump or kink at the seams."""
    from motionfix.noise import corrupt

    gt = _tile(walk30, 130)
    m = corrupt(gt, seed=5, level=0.5)
    whole = trajopt.clean(m, K(window=200))
    windowed = trajopt.clean(m, K(window=50, overlap=16))
    assert windowed.stats.windows == 3 and whole.stats.windows == 1
    assert windowed.status == "converged" and whole.status == "converged"
    p_w = np.asarray(windowed.motion.kinematics.positions)
    p_1 = np.asarray(whole.motion.kinematics.positions)
    assert np.median(np.linalg.norm(p_w - p_1, axis=-1)) < 0.05
    acc = np.linalg.norm(np.diff(p_w, 2, axis=0), axis=-1).max(axis=1)  # (T - 2,) m/frame^2
    seams = np.zeros(len(acc), bool)
    for start in (34, 68):  # window starts: anchored then blended over the overlap
        seams[start - 2:start + 16] = True
    assert acc[seams].max() < 1.5 * acc[~seams].max()
    pts = np.asarray(windowed.motion.kinematics.foot_points)
    for j, name in enumerate(windowed.contacts.points):
        for a, b in windowed.contacts.intervals(name):
            assert np.linalg.norm(pts[a:b, j] - pts[a, j], axis=1).max() < 1e-3


def _tile(m: mf.Motion, n: int) -> mf.Motion:
    """A looping clip repeated to ``n`` frames, the root advancing by one cycle's displacement per repetition."""
    from motionfix.resample import tile

    return tile(m, n)


def test_com_target_hook_moves_the_com(walk30):
    com = np.asarray(walk30.kinematics.com)
    target = com + np.array([0.03, 0.0, 0.0])
    plain = trajopt.clean(walk30, K(stance=False, ground_contact=False))
    pulled = trajopt.clean(walk30, K(stance=False, ground_contact=False), com_target=target,
                           com_sigma=0.002)
    err_plain = np.linalg.norm(plain.motion.kinematics.com - target, axis=1).mean()
    err_pulled = np.linalg.norm(pulled.motion.kinematics.com - target, axis=1).mean()
    assert err_pulled < 0.5 * err_plain
    assert "com_target" in pulled.objective
    with pytest.raises(ValueError, match="com_target"):
        trajopt.clean(walk30, K(), com_target=np.zeros((3, 3)))


def test_observed_3d_points_pull_towards_them(walk30):
    from motionfix.noise import corrupt

    noisy = corrupt(walk30, seed=1, level=0.7)
    names = ["left_wrist", "right_wrist", "left_ankle", "right_ankle", "neck"]
    obs = mf.Observations(points3d={n: walk30.kinematics.position(n) for n in names},
                          points3d_confidence={n: np.ones(walk30.n_frames) for n in names})
    with_obs = noisy.replace(observations=obs)
    config = K(ground_height=0.0, stance=False, ground_contact=False)
    r0 = trajopt.clean(noisy, config)
    r1 = trajopt.clean(with_obs, config)
    idx = walk30.skeleton.indices(names)
    e0 = np.linalg.norm(r0.motion.kinematics.positions[:, idx] - walk30.kinematics.positions[:, idx], axis=-1).mean()
    e1 = np.linalg.norm(r1.motion.kinematics.positions[:, idx] - walk30.kinematics.positions[:, idx], axis=-1).mean()
    assert e1 < 0.5 * e0
    assert "points3d" in r1.objective


def test_observed_2d_keypoints_pull_towards_their_projections(walk30):
    from motionfix.noise import corrupt

    noisy = corrupt(walk30, seed=2, level=0.7)
    cam = mf.Camera(np.array([[1200.0, 0, 640], [0, 1200.0, 360], [0, 0, 1]]),
                    np.array([[0.0, 0, -1], [0, -1, 0], [-1, 0, 0]]), np.array([0.0, 1.0, 5.0]))
    names = ["left_wrist", "right_wrist", "left_ankle", "right_ankle", "left_knee", "right_knee"]
    uv = {n: cam.project(walk30.kinematics.position(n)) for n in names}
    assert all(np.all(np.isfinite(v)) for v in uv.values())
    obs = mf.Observations(keypoints2d=uv, keypoints2d_confidence={n: np.ones(walk30.n_frames) for n in names},
                          camera=cam)
    config = K(ground_height=0.0, stance=False, ground_contact=False)
    r0 = trajopt.clean(noisy, config)
    r1 = trajopt.clean(noisy.replace(observations=obs), config)
    assert r1.status == "converged" and "keypoints2d" in r1.objective

    def reprojection(m):
        return np.mean([np.linalg.norm(cam.project(m.kinematics.position(n)) - uv[n], axis=1).mean() for n in names])

    assert reprojection(r1.motion) < 0.5 * reprojection(r0.motion)


def test_status_iteration_limit_is_reported(noisy_walk):
    r = trajopt.clean(noisy_walk, K(max_iterations=1))
    assert r.status in ("iteration_limit", "infeasible")
    assert not r.converged and not r.stats.converged
    assert "did not converge" in " ".join(r.motion.metadata["warnings"])


def test_reference_bridges_a_wild_limb_instead_of_smearing_it(walk30):
    """A hip turned 1.7 rad for three frames while its foot stands: the low-pass reference (contacts are detected on
    it, the solve starts from it) bridges those frames, so the foot around them stays where the clean motion's
    reference has it; a plain low-pass of the same input lifts it by decimetres."""
    from motionfix.baselines import butterworth
    from motionfix.resample import tile
    from trajopt.kinematic import _reference

    walk = tile(walk30, 90)
    k = [p.name for p in walk.skeleton.foot_points].index("right_heel")

    def heel(m):
        return np.asarray(m.kinematics.foot_points)[:, k, 1]

    c = 20 + int(np.argmin(heel(walk)[20:70]))  # the heel on the floor
    assert abs(heel(walk)[c]) < 0.01
    q = np.asarray(walk.joint_rotations["right_hip"]).copy()
    q[c - 1:c + 2] = rot.multiply(q[c - 1:c + 2], rot.from_rotvec(np.array([1.7, 0.0, 0.0])))
    wild = walk.replace(joint_rotations={**walk.joint_rotations, "right_hip": q})
    cfg = K()
    clean_ref = heel(_reference(walk, cfg))
    around = np.r_[c - 6:c - 1, c + 2:c + 7]
    assert np.abs(heel(_reference(wild, cfg)) - clean_ref)[c - 6:c + 7].max() < 0.01
    plain = heel(butterworth(wild, cutoff_hz=cfg.reference_cutoff_hz, order=4))
    assert np.abs(plain - clean_ref)[around].max() > 0.1
    # without outlier detection the reference is the plain low-pass
    np.testing.assert_allclose(heel(_reference(wild, K(outlier_rad=0.0))), plain, atol=1e-12)


def test_outlier_runs_close_gaps_between_nearby_flags():
    """Flags at most ``gap`` frames apart are one event (a swapped limb deviates from its low-pass mostly at its
    edges): the frames between them are flagged too; farther flags stay apart."""
    from motionfix.contacts import fill_gaps

    m = np.zeros(40, bool)
    m[[3, 4, 12, 13, 30]] = True
    out = fill_gaps(m, 12)
    np.testing.assert_array_equal(np.flatnonzero(out), np.r_[3:14, 30])
    np.testing.assert_array_equal(fill_gaps(m, 5), m)
    assert not fill_gaps(np.zeros(5, bool), 12).any()


# ---- bad input -------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 2, 3])
def test_very_short_clips_give_a_result_with_a_warning(walk30, n):
    m = walk30.slice(0, n)
    r = trajopt.clean(m, K(ground_height=0.0))
    assert r.motion.n_frames == n
    assert r.status == "converged"
    assert any("too short" in w for w in r.warnings)
    assert r.motion.kinematics.lowest_points.min() > -1e-3


def test_all_zero_confidence_is_an_error(walk30):
    with pytest.raises(ValueError, match="zero confidence"):
        trajopt.clean(walk30.replace(confidence=np.zeros(walk30.n_frames)), K())


def test_gaps_carry_no_weight(walk30):
    conf = np.ones(walk30.n_frames)
    conf[10:14] = 0.0
    poses = walk30.to_array()
    poses[10:14, 0] += 0.3  # garbage root position in the gap
    m = mf.Motion.from_array(walk30.skeleton, walk30.fps, poses, confidence=conf)
    r = trajopt.clean(m, K())
    jump = np.abs(r.motion.root_position[10:14, 0] - walk30.root_position[10:14, 0]).max()
    assert jump < 0.05  # the gap follows its neighbours, not the garbage


def test_nan_frames_are_refused_clearly(walk30):
    poses = walk30.to_array()
    poses[5, 1] = np.nan
    with pytest.raises(ValueError, match="frame 5"):
        mf.Motion.from_array(walk30.skeleton, walk30.fps, poses)


def test_motion_entirely_below_ground_is_lifted_with_a_warning(walk30):
    sunk = walk30.translated([0.0, -1.5, 0.0])
    r = trajopt.clean(sunk, K(ground_height=0.0))
    assert r.status == "converged"
    assert any("below the ground" in w for w in r.warnings)
    assert r.motion.kinematics.lowest_points.min() > -1e-3


def test_contradictory_user_contacts_raise(walk30, tmp_path):
    f = tmp_path / "contacts.json"
    f.write_text('{"contact": {"left_heel": [[0, 10]]}, "no_contact": {"left": [[5, 8]]}}')
    with pytest.raises(ValueError, match="contradictory"):
        trajopt.clean(walk30, K(contacts_file=str(f)))


def test_user_contacts_are_applied(walk30, tmp_path):
    f = tmp_path / "contacts.toml"
    f.write_text('[no_contact]\nleft_heel = [[0, 39]]\nleft_toe = [[0, 39]]\n')
    r = trajopt.clean(walk30, K(contacts_file=str(f)))
    assert not r.contacts.mask[:, r.contacts.index("left_heel")].any()
    assert r.contacts.source == "detected+overrides"


def test_wrong_inputs(walk30):
    with pytest.raises(TypeError):
        trajopt.clean(walk30.to_array(), K())
    bad = ContactSchedule(tuple(p.name for p in walk30.skeleton.foot_points), np.zeros((5, 4), bool))
    with pytest.raises(ValueError, match="frames"):
        trajopt.clean(walk30, K(), contacts=bad)


# ---- soft stance (likely but unlabelled contacts) -------------------------------------------------------------------
def test_contact_likelihood_is_one_at_rest_on_the_ground_and_zero_high_or_fast(skeleton, walk30):
    from trajopt.kinematic import _contact_likelihood

    cfg = K()
    rest = _static(skeleton, walk30, 12)  # the right foot flat on y = 0, the left one in the air
    lk = _contact_likelihood(rest, PlaneGround.flat(0.0), cfg)
    pts = np.asarray(rest.kinematics.foot_points)
    expected = np.clip(1.0 - np.maximum(pts[..., 1], 0.0) / cfg.soft_stance_height, 0.0, 1.0)
    np.testing.assert_allclose(lk, expected, atol=1e-9)  # at rest only the height counts
    assert lk.max() > 0.99 and lk.min() == 0.0  # a point on the floor, one well above it
    fast = rest.replace(root_position=rest.root_position + np.outer(
        np.arange(12) * 2.0 * cfg.soft_stance_speed / 30.0, [1.0, 0.0, 0.0]))  # gliding at twice the speed scale
    assert np.all(_contact_likelihood(fast, PlaneGround.flat(0.0), cfg) == 0.0)
    assert _contact_likelihood(rest, PlaneGround.flat(0.0), K(soft_stance_sigma=0.0)) is None


def test_soft_stance_term_weights(walk30):
    m = walk30.slice(0, 10)
    g = PlaneGround.flat(0.0)
    contacts = mf.contacts.detect_contacts(m, g)
    names = [fp.name for fp in m.skeleton.foot_points]
    lk = np.linspace(0.0, 1.0, 10)[:, None] * np.ones((1, len(names)))
    pb = build_problem(m, K(soft_stance_sigma=0.2), contacts, g, contact_likelihood=lk)
    tm = pb.term("soft_stance")
    assert tm.stencil == (-1.0, 1.0) and tm.kind == "cost" and len(tm.rows) == 2 * len(names)  # x and z per point
    hard = contacts.mask[1:] & contacts.mask[:-1]
    full = m.fps ** 2 / 0.2 ** 2
    for j, name in enumerate(names):
        c = contacts.index(name)
        expected = np.where(hard[:, c], 0.0, lk[:-1, j] * full)  # the smaller of the two frames' likelihoods
        np.testing.assert_allclose(tm.weight[:, 2 * j], expected)
        np.testing.assert_allclose(tm.weight[:, 2 * j + 1], expected)
    with pytest.raises(KeyError):
        build_problem(m, K(soft_stance_sigma=0.0), contacts, g, contact_likelihood=lk).term("soft_stance")
    with pytest.raises(ValueError, match="contact_likelihood"):
        build_problem(m, K(), contacts, g, contact_likelihood=lk[:5])


def test_soft_stance_reduces_sliding_of_unlabelled_low_slow_feet(walk30, noisy_walk):
    """Without stance labels (empty schedule) the soft lock alone keeps likely-contact foot points from sliding."""
    none = ContactSchedule(tuple(fp.name for fp in walk30.skeleton.foot_points),
                           np.zeros((walk30.n_frames, len(walk30.skeleton.foot_points)), bool),
                           np.zeros((walk30.n_frames, len(walk30.skeleton.foot_points))), "given")
    gt = mf.contacts.detect_contacts(walk30, PlaneGround.flat(0.0))
    slides = {}
    for sigma in (0.0, 0.05):
        r = trajopt.clean(noisy_walk, K(soft_stance_sigma=sigma), contacts=none)
        assert r.status == "converged"
        slides[sigma] = mf.metrics.foot_skating(r.motion, gt).mean_mm_per_frame
        if sigma:
            assert r.objective["soft_stance"] > 0
        else:
            assert "soft_stance" not in r.objective
    assert slides[0.05] < 0.7 * slides[0.0], slides


def test_damping_schedule_reaches_the_same_solution(noisy_walk, noisy_result):
    """The default damping schedule (fast decrease, reset after multiplier updates) and the plain Nielsen schedule
    (decrease at most 3x, no reset) are two routes to the same constrained minimum."""
    from trajopt.solver import SolverOptions

    plain = trajopt.clean(noisy_walk, K(), options=SolverOptions(max_iterations=200, damping_decrease=1.0 / 3.0,
                                                                 damping_reset=np.inf))
    assert plain.status == noisy_result.status == "converged"
    a = np.asarray(plain.motion.kinematics.positions)
    b = np.asarray(noisy_result.motion.kinematics.positions)
    assert np.linalg.norm(a - b, axis=-1).mean() < 2e-3  # m: within the objective tolerance's reach
    assert plain.stats.violations["stance"] <= plain.stats.tolerance


def test_a_floating_estimate_lands_on_its_missed_stances(floating_walk):
    # raised by 10 cm for 0.7 s, the walk shows no foot near the ground: taken for a flight, the result would float
    kw = dict(dynamics=False)
    floating = trajopt.clean(floating_walk, CleanConfig(flight_fall=0.0, **kw))
    landed = trajopt.clean(floating_walk, CleanConfig(**kw))
    assert floating.converged and landed.converged
    low_f = floating.motion.kinematics.lowest_points.min(axis=1)
    low_l = landed.motion.kinematics.lowest_points.min(axis=1)
    assert low_f.max() > 0.08
    # the CoM hangs level over the float, so it is a missed stance: locked again, the feet are back on the floor
    assert low_l.max() < 1e-3
    assert not landed.contacts.flight.any()
    (warning,) = [w for w in landed.warnings if "does not fall freely" in w]
    # the float: raised over frames 6-9 (feet rising and moving: swinging), lowered over 24-27
    first, last = map(int, re.search(r"frames (\d+)-(\d+)", warning).groups())
    assert 6 <= first <= 9 and last == 26
    # the dynamics stage then has no flight to invent: nothing left to warn about
    assert trajopt.clean(floating_walk).dynamics.warnings == ()


# ---- config ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_config_round_trip(tmp_path, suffix):
    c = CleanConfig(accel_sigma=2.5, stance=False, ground_height=0.01, max_iterations=12)
    p = c.save(tmp_path / f"c{suffix}")
    assert CleanConfig.load(p) == c
    assert CleanConfig.load(CleanConfig().save(tmp_path / f"d{suffix}")) == CleanConfig()


def test_config_rejects_bad_values(tmp_path):
    with pytest.raises(ValueError, match="accel_sigma"):
        CleanConfig(accel_sigma=0.0)
    with pytest.raises(ValueError, match="flight_fall"):
        CleanConfig(flight_fall=1.5)
    with pytest.raises(ValueError, match="unknown clean options"):
        CleanConfig.from_dict({"acel_sigma": 1.0})
    with pytest.raises(ValueError, match="stance"):
        CleanConfig.from_dict({"stance": "yes"})
    f = tmp_path / "bad.toml"
    f.write_text("accel_sigma = [")
    with pytest.raises(mf.FormatError, match="bad.toml"):
        CleanConfig.load(f)


def test_a_slow_walkers_shuffling_step_stays_a_step():
    """TRAM on a slow walker (ASAP's filtered estimate): the first step lifts the left foot only 2-6 cm at under
    1 m/s, inside the stance thresholds of height and speed on their own. Locked as a stance, it was erased: the
    body stalled and then lurched forward, 5 cm from the estimate's path on average. A point both lifted and moving
    is swinging (``contact_swing``), so the step stays and the root keeps to the estimate."""
    walk = mf.load(Path(__file__).parent / "data" / "asap_tram_smpl" / "video_walk_level1_filter_amass.npz")
    deviation, lifted = {}, {}
    for swing in (CleanConfig().contact_swing, 1e9):
        result = trajopt.clean(walk, CleanConfig(dynamics=False, contact_swing=swing))
        assert result.converged
        gap = (result.motion.root_position - result.input.root_position)[:, [0, 2]]
        deviation[swing] = float(np.linalg.norm(gap, axis=1).mean())
        left = result.contacts.mask_of(["left_heel", "left_toe"]).any(axis=1)
        lifted[swing] = int((~left[25:45]).sum())
    default = CleanConfig().contact_swing
    assert lifted[default] >= 5 and lifted[1e9] == 0
    assert deviation[default] < 0.025 < 2 * deviation[default] < deviation[1e9]


def test_contact_swing_is_validated():
    from motionfix.contacts import ContactConfig

    with pytest.raises(ValueError, match="contact_swing"):
        CleanConfig(contact_swing=0.0)
    with pytest.raises(ValueError, match="swing"):
        ContactConfig(swing=-1.0)
