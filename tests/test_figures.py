"""Issue 26: one function for the report's and the clean summary's figures, label-free metrics, plausibility checks
that do not trust the cleaner's contact labels, and unchanged metrics not listed as worse."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

import motionfix as mf
from motionfix import figures, metrics, plausibility, report
from motionfix.contacts import detect_contacts, estimate_ground
from motionfix.ground import PlaneGround
from motionfix.report.verdict import judge


def _raised(walk, start: int, stop: int, height: float):
    """The walk with the whole body lifted on a parabola of apex ``height`` over frames ``start .. stop``."""
    n = walk.n_frames
    s = np.linspace(-1.0, 1.0, stop - start)
    lift = np.zeros(n)
    lift[start:stop] = height * (1.0 - s ** 2)
    return walk.replace(root_position=walk.root_position + lift[:, None] * np.array([0.0, 1.0, 0.0]))


def _ballistic(walk, apex_s: float, height: float):
    """The walk with the whole body thrown up on a free-fall parabola (g) of apex ``height`` at ``apex_s`` s."""
    t = walk.times
    lift = np.maximum(height - 0.5 * 9.81 * (t - apex_s) ** 2, 0.0)
    return walk.replace(root_position=walk.root_position + lift[:, None] * np.array([0.0, 1.0, 0.0]))


@pytest.fixture(scope="module")
def tuck(walk):
    """The motivating failure: squats turned into tuck jumps. As the cleaner's "output", the input thrown 30 cm up
    on a ballistic parabola (0.5 s of its 1.3 s, feet off the ground, the CoM falling with g), scored with the
    output's own contact labels (flight where it flies), as the cleaner labelled it."""
    out = _ballistic(walk, 0.6, 0.30).with_note("processing", "fake cleaner: tuck jumps")
    ground = PlaneGround.flat(float(estimate_ground(walk)[0].level_height))
    result = SimpleNamespace(status="converged", contacts=detect_contacts(out, ground), ground=ground, motion=out,
                             warnings=(), dynamics=None)
    return out, result


def test_tuck_jumps_from_a_grounded_input_make_the_verdict_check(tmp_path, walk, tuck):
    out, result = tuck
    path = report.write(walk, out, tmp_path / "tuck.html", result=result, json_path=tmp_path / "tuck.json")
    assert path.is_file()  # a clip whose plausibility checks fail still writes its report
    js = json.loads((tmp_path / "tuck.json").read_text())
    v = js["verdict"]
    assert v["level"] == "warn" and "flight" in v["headline"]  # CHECK, with the reason in words
    texts = " ".join(f["text"] for f in v["findings"])
    assert "in flight" in texts and "never leaves the ground" in texts
    failed = {c["name"] for c in js["figures"]["plausibility"]["checks"] if not c["passed"]}
    assert {"flight", "apex", "root_height"} <= failed
    html = path.read_text()
    summary = html[html.index('<section id="summary">'): html.index('<section id="playback">')]
    assert "CHECK" in summary and "OK" not in summary.replace("LOOK", "")
    assert "Plausibility checks" in html and "never leaves the ground" in html
    # the reasons come from the plausibility checks, not from the metrics on the cleaner's own flight labels
    figs = figures.compute(walk, out, result)
    plain = judge(figs.metrics["before"], figs.metrics["after"], metrics.METRICS, status="converged")
    assert "flight" not in " ".join(f.text for f in plain.findings).lower()
    assert not figs.plausibility.passed and figs.verdict.to_dict() == v


def test_root_height_change_from_a_root_that_is_no_evidence_says_so(walk):
    """Against a lifter's constant root the output's root was inferred: a large change of the pelvis' height still
    makes the verdict CHECK (a cyclist's inferred root walking on the pedals looks like a dancer's right crouch), and
    the reason says that the input's root was no evidence; against a world root it does not."""
    from motionfix.root import relative_root

    lifted = relative_root(walk, height=float(walk.root_position[:, 1].mean()) + 0.2)
    root = {c.name: c for c in plausibility.check(walk, lifted).checks}["root_height"]
    assert not root.passed and "no evidence" in root.text
    sunk = walk.translated(np.array([0.0, -0.2, 0.0]))
    root = {c.name: c for c in plausibility.check(sunk, walk).checks}["root_height"]
    assert not root.passed and "no evidence" not in root.text


def test_plausible_outputs_pass(walk):
    g = estimate_ground(walk)[0]
    assert plausibility.check(walk, walk, ground=g).passed
    # a small hop that the input itself shows is supported: input and output alike
    hop = _raised(walk, 10, 20, 0.12)
    assert plausibility.check(hop, hop, ground=g).passed
    # the same hop from a grounded input is not
    p = plausibility.check(hop, walk, ground=g)
    assert not p.passed and any("flight" in r.lower() for r in p.reasons)


def test_hovering_and_root_speed_and_pose_change(walk):
    g = estimate_ground(walk)[0]
    n = walk.n_frames
    # the body held 8 cm up, feet still: stance in the air
    still = walk.slice(0, 1)
    idx = np.zeros(n, int)
    frozen = walk.replace(root_position=still.root_position[idx] + [0.0, 0.08, 0.0],
                          root_rotation=still.root_rotation[idx],
                          joint_rotations={k: v[idx] for k, v in still.joint_rotations.items()})
    p = plausibility.check(frozen, None, ground=g)
    assert [c.name for c in p.failed] == ["hovering"] and "hovering" in p.reasons[0]
    # a root teleporting 1 m a frame
    fast = walk.replace(root_position=walk.root_position + np.arange(n)[:, None] * np.array([1.0, 0.0, 0.0]))
    assert "root_speed" in {c.name for c in plausibility.check(fast, walk, ground=g).failed}
    # the knees bent by 1.2 rad throughout
    bent = walk.replace(joint_rotations={**walk.joint_rotations,
                                         "left_knee": walk.joint_rotations["left_knee"] - 1.2,
                                         "right_knee": walk.joint_rotations["right_knee"] - 1.2})
    failed = {c.name for c in plausibility.check(bent, walk, ground=g).failed}
    assert "pose_change" in failed


def test_label_free_skating_definition(walk):
    """Foot points below 2.5 cm in two consecutive frames: their horizontal displacement between them, averaged."""
    n = walk.n_frames
    idx = np.zeros(n, int)
    still = walk.slice(0, 1)
    frozen = walk.replace(root_position=still.root_position[idx], root_rotation=still.root_rotation[idx],
                          joint_rotations={k: v[idx] for k, v in still.joint_rotations.items()})
    g = PlaneGround.flat(float(np.min(np.asarray(frozen.kinematics.foot_points)[..., 1])))
    assert metrics.foot_skating_label_free(frozen, g).mean_mm_per_frame == pytest.approx(0.0, abs=1e-9)
    slide = frozen.replace(root_position=frozen.root_position + np.arange(n)[:, None] * [0.004, 0.0, 0.003])
    s = metrics.foot_skating_label_free(slide, g)
    low = np.asarray(frozen.kinematics.foot_points)[0, :, 1] - g.level_height < 0.025
    assert s.contact_frames == int(low.sum()) * (n - 1)
    assert s.mean_mm_per_frame == pytest.approx(5.0, rel=1e-9)  # 4 mm and 3 mm per frame
    # lifted 3 cm: no foot point is below 2.5 cm, nothing to score
    up = slide.replace(root_position=slide.root_position + [0.0, 0.03, 0.0])
    assert metrics.foot_skating_label_free(up, g).contact_frames == 0
    assert "foot_skating_label_free_mm_per_frame" in metrics.evaluate(walk)


def test_unchanged_metrics_are_not_listed_as_worse():
    infos = metrics.METRICS
    before = {"penetration_mean_mm": 0.0, "foot_skating_mm_per_frame": 1.0, "dynamics_residual_bw": 0.0512,
              "jitter_m_per_s3": 40.0}
    after = {"penetration_mean_mm": 1e-7, "foot_skating_mm_per_frame": 1.04, "dynamics_residual_bw": 0.0513,
             "jitter_m_per_s3": 10.0}
    v = judge(before, after, infos, status="converged")
    assert not any(f.text.startswith("Worse") for f in v.findings)
    improved = next(f.text for f in v.findings if f.text.startswith("Improved"))
    assert "Jitter" in improved and "Penetration" not in improved and "Skating" not in improved
    assert "Dyn. residual" not in improved and v.level == "ok"
    assert judge(before, {**after, "penetration_mean_mm": 1.0}, infos, status="converged").level == "warn"


def test_report_and_clean_summary_share_one_computation(tmp_path, walk):
    """The figures the clean command writes into OUT.clean.json (figures.compute(...).to_json()) are the report's,
    in memory and read back from the files."""
    import trajopt
    from motionfix.noise import corrupt

    noisy = corrupt(walk.slice(0, 24), seed=7)
    result = trajopt.clean(noisy)
    figs = figures.compute(noisy, result.motion, result).to_json()
    report.write(noisy, result.motion, tmp_path / "r.html", result=result, json_path=tmp_path / "r.json")
    js = json.loads((tmp_path / "r.json").read_text())
    assert js["figures"] == figs
    given = figures.compute(noisy, result.motion, result)  # computed once by the caller, passed on
    report.write(noisy, result.motion, tmp_path / "r2.html", result=result, json_path=tmp_path / "r2.json",
                 figures=given)
    assert json.loads((tmp_path / "r2.json").read_text())["figures"] == figs
    assert js["after"] == figs["metrics"]["after"] and js["verdict"] == figs["verdict"]
    # the summary as `motionfix clean` should write it, then `motionfix report IN OUT` from the files
    src, out = tmp_path / "in.txt", tmp_path / "out.txt"
    mf.save(noisy, src)
    mf.save(result.motion, out)
    summary = figures.clean_summary(noisy, result)
    assert summary["figures"] == figs and summary["status"] == result.status
    (tmp_path / "out.txt.clean.json").write_text(json.dumps(summary, default=str))
    saved = report.load_clean_summary(tmp_path / "out.txt.clean.json", 24)
    again = figures.compute(mf.load(src), mf.load(out), saved).to_json()
    for k in ("dynamics_residual_bw", "foot_skating_mm_per_frame", "penetration_mean_mm",
              "foot_skating_label_free_mm_per_frame"):
        assert again["metrics"]["after"][k] == pytest.approx(figs["metrics"]["after"][k], rel=1e-3, abs=1e-3), k
    assert again["verdict"]["level"] == figs["verdict"]["level"]
    if figs["dynamics_stage"] is not None:  # the stage's own residual, kept apart from the metric by name
        assert again["dynamics_stage"]["residual_bw"] == pytest.approx(figs["dynamics_stage"]["residual_bw"])
    assert saved.figures == figs


def test_score_estimate_side_by_side(walk):
    from motionfix.noise import corrupt_independent

    noisy = corrupt_independent(walk, seed=2)
    s = figures.score_estimate(noisy)
    assert set(s.rows) == {"input", "butterworth", "savgol", "gaussian", "one_euro"}
    assert s.best_filter in figures.FILTERS and s.savgol_window in figures.SAVGOL_WINDOWS and s.ratios is None
    for row in s.rows.values():
        assert set(metrics.LABEL_FREE) <= set(row) and isinstance(row["plausible"], bool)
    s2 = figures.score_estimate(noisy, cleaned=mf.baselines.butterworth(noisy), filters=("gaussian",))
    assert set(s2.rows) == {"input", "gaussian", "cleaned"} and set(s2.ratios) and s2.verdict_level is not None
    json.dumps(s2.to_json(), allow_nan=False)
    with pytest.raises(ValueError, match="unknown filter"):
        figures.score_estimate(noisy, filters=("kalman",))


def test_a_failed_plausibility_check_is_never_ok():
    before = {"jitter_m_per_s3": 40.0, "penetration_mean_mm": 5.0}
    after = {"jitter_m_per_s3": 10.0, "penetration_mean_mm": 0.0}
    fail = plausibility.Plausibility((plausibility.Check("hovering", False, 0.3, 0.05, "share", 0.0,
                                                         "Feet hovering in stance: ..."),))
    assert judge(before, after, metrics.METRICS, status="converged").level == "ok"
    v = judge(before, after, metrics.METRICS, status="converged", plausibility=fail)
    assert v.level == "warn" and "hovering" in v.headline
    assert any(f.kind == "bad" and f.text.startswith("Feet hovering") for f in v.findings)
    # nothing cleaned: the input's failed checks are listed among the reasons
    failed = judge(before, None, metrics.METRICS, status="failed", failure="x", plausibility=fail)
    assert failed.level == "bad" and any("Feet hovering" in f.text for f in failed.findings)
