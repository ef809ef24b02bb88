"""The HTML report without a browser: self-containment, the embedded data against FK, the metrics JSON against
``metrics.evaluate``, the verdict on analytic cases, the SVG plot helpers, the ``motionfix report`` command."""
from __future__ import annotations

import json
import re
from html.parser import HTMLParser

import numpy as np
import pytest

import motionfix as mf
from motionfix import metrics, report
from motionfix.noise import corrupt
from motionfix.report import plots
from motionfix.report.verdict import THRESHOLDS, judge


@pytest.fixture(scope="module")
def noisy_walk(walk):
    return corrupt(walk, seed=3)


@pytest.fixture(scope="module")
def written(tmp_path_factory, noisy_walk, walk):
    d = tmp_path_factory.mktemp("report")
    path = report.write(noisy_walk, walk, d / "walk.html", ground_truth=walk, json_path=d / "walk.json")
    return path, d / "walk.json"


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.scripts: dict[str, str] = {}
        self._script = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag == "script":
            self._script = a.get("id", "")

    def handle_data(self, data):
        if self._script is not None:
            self.scripts[self._script] = self.scripts.get(self._script, "") + data

    def handle_endtag(self, tag):
        if tag == "script":
            self._script = None


def parse(path) -> _Collect:
    p = _Collect()
    p.feed(path.read_text(encoding="utf-8"))
    return p


def test_page_is_self_contained(written):
    page = parse(written[0])
    for tag, a in page.tags:
        assert not (tag == "script" and "src" in a), "external script"
        assert tag != "link", "external stylesheet"
        for attr in ("src", "href"):
            v = a.get(attr, "")
            assert not re.match(r"^(https?:)?//", v), f"<{tag} {attr}={v}> points to the network"
    text = written[0].read_text()
    assert "@import" not in text and not re.search(r"url\(\s*['\"]?(https?:)?//", text)
    plots_found = {a["data-plot"] for tag, a in page.tags if tag == "svg" and "data-plot" in a}
    assert {"foot-height-left", "foot-height-right", "com-height", "grf-vertical", "per-joint-jitter",
            "angular-velocity-histograms"} <= plots_found


def test_embedded_motion_data_matches_forward_kinematics(written, noisy_walk, walk):
    data = json.loads(parse(written[0]).scripts["motion-data"])
    assert data["frames"] == walk.n_frames and data["fps"] == pytest.approx(walk.fps)
    names = data["points"]
    assert names[: len(walk.skeleton.names)] == list(walk.skeleton.names)
    assert {fp.name for fp in walk.skeleton.foot_points} <= set(names)
    tracks = {t["name"]: np.array(t["positions"]).reshape(walk.n_frames, len(names), 3) / 1000 for t in data["tracks"]}
    assert set(tracks) == {"before", "after", "ground_truth"}
    j = len(walk.skeleton.names)
    np.testing.assert_allclose(tracks["before"][:, :j], noisy_walk.kinematics.positions, atol=5e-4)
    np.testing.assert_allclose(tracks["after"][:, :j], walk.kinematics.positions, atol=5e-4)
    k = names.index("left_toe")
    fp = [p.name for p in walk.skeleton.foot_points].index("left_toe")
    np.testing.assert_allclose(tracks["after"][:, k], walk.kinematics.foot_points[:, fp], atol=5e-4)
    # every point has a valid parent (the root has none) so the player draws a tree
    assert data["parents"][0] == -1 and all(0 <= p < i for i, p in enumerate(data["parents"]) if i)
    c = data["contacts"]
    mask = np.array(c["mask"]).reshape(walk.n_frames, len(c["points"]))
    assert mask.any() and set(np.unique(mask)) <= {0, 1}


def test_metrics_json_equals_evaluate(written, noisy_walk, walk):
    from motionfix.contacts import detect_contacts, estimate_ground

    out = json.loads(written[1].read_text())
    ground, _ = estimate_ground(walk)  # the report's choice without a result: from the ground truth
    contacts = detect_contacts(walk, ground)
    expect_before = metrics.evaluate(noisy_walk, walk, contacts=contacts, ground=ground)
    expect_after = metrics.evaluate(walk, walk, contacts=contacts, ground=ground)
    assert out["before"].keys() == expect_before.keys()
    for k, v in expect_before.items():
        assert out["before"][k] == pytest.approx(v, rel=1e-9, abs=1e-12), k
        assert out["after"][k] == pytest.approx(expect_after[k], rel=1e-9, abs=1e-12), k
    assert out["after"]["mpjpe_mm"] == pytest.approx(0.0, abs=1e-9)
    assert out["before"]["mpjpe_mm"] > 10.0
    assert out["units"]["jitter_m_per_s3"] == "m/s^3"
    assert out["verdict"]["level"] in ("ok", "warn") and out["failure"] is None


def test_metrics_table_has_units_and_values(written):
    html = written[0].read_text()
    table = html[html.index('<section id="metrics">'): html.index('<section id="plots">')]
    for name, info in metrics.METRICS.items():
        assert f'title="{name}"' in table, name
    assert "mm/frame^2" in table and "body weight" in table
    # the verdict names the jitter change with its unit
    summary = html[html.index('<section id="summary">'): html.index('<section id="playback">')]
    assert "Improved:" in summary and "Jitter" in summary and "m/s^3" in summary


def test_failed_clean_renders_and_says_why(tmp_path, noisy_walk):
    path = report.write(noisy_walk, None, tmp_path / "failed.html", json_path=tmp_path / "failed.json")
    html = path.read_text()
    assert "Cleaning failed" in html and "no cleaned motion was given" in html
    out = json.loads((tmp_path / "failed.json").read_text())
    assert out["after"] is None and out["verdict"]["level"] == "bad"
    assert out["failure"] == "no cleaned motion was given"
    data = json.loads(parse(path).scripts["motion-data"])
    assert [t["name"] for t in data["tracks"]] == ["before"]


def test_assumptions_and_warnings_are_listed(tmp_path, walk):
    before = walk.with_note("assumptions", "camera assumed static").with_note("warnings", "12 frames interpolated")
    after = walk.with_note("warnings", "left toe contact shortened by 2 frames")
    html = report.write(before, after, tmp_path / "r.html").read_text()
    notes = html[html.index('<section id="notes">'):]
    for text in ("camera assumed static", "12 frames interpolated", "left toe contact shortened by 2 frames"):
        assert text in notes


def test_bad_inputs_raise_clear_errors(tmp_path, walk):
    with pytest.raises(ValueError, match="frames"):
        report.write(walk, walk.slice(0, 20), tmp_path / "r.html")
    with pytest.raises(TypeError, match="Motion"):
        report.write("walk.txt", walk, tmp_path / "r.html")
    with pytest.raises(FileNotFoundError, match="output directory"):
        report.write(walk, walk, tmp_path / "missing" / "r.html")
    src = mf.example_path("walk")
    with pytest.raises(ValueError, match="overwrite the input"):
        report.write(mf.load(src), walk, src)


def test_verdict_analytic_cases():
    infos = metrics.METRICS
    before = {"jitter_m_per_s3": 100.0, "foot_skating_mm_per_frame": 10.0, "penetration_mean_mm": 5.0}
    after = {"jitter_m_per_s3": 10.0, "foot_skating_mm_per_frame": 1.0, "penetration_mean_mm": 5.0}
    v = judge(before, after, infos, status="converged")
    text = " ".join(f.text for f in v.findings)
    assert "Jitter 100 \u2192 10 m/s^3 (-90%)" in text
    assert "Penetration is 5 mm, above the 2 mm threshold" in text and v.level == "warn"
    ok = judge(before, {**after, "penetration_mean_mm": 0.5}, infos, status="converged")
    assert ok.level == "ok" and not any(f.kind == "bad" for f in ok.findings)
    worse = judge(after, before, infos, status=None)
    assert any(f.kind == "bad" and f.text.startswith("Worse: ") for f in worse.findings)
    limit = judge(before, after, infos, status="iteration_limit")
    assert limit.level == "warn" and "iteration_limit" in limit.headline
    failed = judge(before, None, infos, status="failed", failure="IPOPT: infeasible problem")
    assert failed.level == "bad" and "infeasible problem" in failed.findings[0].text
    assert any("Penetration" in f.text for f in failed.findings)  # the input is judged too
    assert THRESHOLDS["penetration_mean_mm"] == 2.0
    # with ground truth: jitter far above the ground truth's own is still wrong
    gt = judge(before, after, infos, status=None, ground_truth={"jitter_m_per_s3": 2.0})
    assert any("ground truth" in f.text and "Jitter" in f.text for f in gt.findings if f.kind == "bad")


def test_nice_ticks_cover_range():
    for lo, hi in [(0, 1), (-0.13, 0.42), (3, 3), (1e-4, 7e-4), (-1200, 50)]:
        t = plots.nice_ticks(lo, hi)
        assert t[0] <= lo + 1e-12 and t[-1] >= hi - 1e-12 and 2 <= len(t) <= 12
        steps = np.diff(t)
        np.testing.assert_allclose(steps, steps[0], rtol=1e-6)


def test_line_plot_keeps_spikes_and_breaks_at_nan():
    x = np.arange(10_000, dtype=float)
    y = np.zeros_like(x)
    y[7_777] = 5.0
    svg = plots.line_plot("p", [plots.Series(x, y, "y")], title="t", xlabel="x", ylabel="y", max_points=200)
    assert len(svg) < 20_000  # decimated
    ys = [float(v) for v in re.findall(r"[ML][\d.]+ ([\d.]+)", svg)]
    assert min(ys) < 60  # the spike (top of the plot area) survived decimation
    gap = plots.line_plot("g", [plots.Series(np.arange(5.0), np.array([0, 1, np.nan, 1, 0.0]), "y")],
                          title="t", xlabel="x", ylabel="y")
    path = re.search(r'<path class="line s-after" d="([^"]+)"', gap).group(1)
    assert path.count("M") == 2  # a new sub-path after the gap


def test_report_command(tmp_path, walk, capsys):
    from motionfix.app.cli import main

    before = tmp_path / "before.txt"
    mf.save(corrupt(walk, seed=5), before)
    out, js = tmp_path / "r.html", tmp_path / "m.json"
    assert main(["report", str(before), "example:walk", "-o", str(out), "--ground-truth", "example:walk",
                 "--json", str(js)]) == 0
    assert out.stat().st_size > 10_000
    m = json.loads(js.read_text())
    assert m["before"]["mpjpe_mm"] > m["after"]["mpjpe_mm"] == pytest.approx(0.0, abs=1e-9)
    capsys.readouterr()
    assert main(["report", str(before), "example:walk", "-o", str(tmp_path / "r.txt")]) == 1
    err = capsys.readouterr().err
    assert ".html" in err and err.count("\n") == 1  # one line, no traceback
    assert main(["report", str(tmp_path / "nope.txt"), "example:walk", "-o", str(out)]) == 1
    assert "no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main(["report", "--help"])
    help_text = capsys.readouterr().out
    assert exit_.value.code == 0 and "--ground-truth" in help_text and "--video" in help_text


@pytest.fixture(scope="module")
def cleaned(walk):
    import trajopt

    noisy = corrupt(walk.slice(0, 24), seed=7)
    return noisy, trajopt.clean(noisy)


def test_report_of_a_clean_result_shows_the_solver(tmp_path, cleaned, walk):
    noisy, r = cleaned
    path = report.write(noisy, r.motion, tmp_path / "clean.html", result=r, ground_truth=walk.slice(0, 24),
                        json_path=tmp_path / "clean.json")
    html = path.read_text()
    solver = html[html.index('<section id="solver">'): html.index('<section id="notes">')]
    assert f">{r.status}<" in solver and f"<div>iterations</div><div>{r.stats.iterations}</div>" in solver
    for term in r.objective:
        assert f"<td>{term}</td>" in solver
    out = json.loads((tmp_path / "clean.json").read_text())
    assert out["status"] == r.status and out["solver"]["iterations"] == r.stats.iterations
    assert out["objective"] == pytest.approx(r.objective)
    # the cleaner's own contacts and ground score both motions, and its warnings are listed
    gt = walk.slice(0, 24)
    expect = metrics.evaluate(r.motion, gt, contacts=r.contacts, ground=r.ground)
    assert out["after"] == pytest.approx(expect)
    # the input is scored against the cleaner's ground in the input's own frame: where trajopt moved the input onto
    # the floor, that is the ground fitted to the input (the same deterministic fit trajopt makes)
    from motionfix.contacts import estimate_ground

    moved = any(a.startswith("input moved by") for a in r.motion.metadata.get("assumptions", ()))
    own = estimate_ground(noisy)[0] if moved else r.ground
    assert out["before"] == pytest.approx(metrics.evaluate(noisy, gt, contacts=r.contacts, ground=own))
    notes = html[html.index('<section id="notes">'):]
    for w in r.warnings:
        assert w in notes
    expected = {"converged": "Cleaned", "iteration_limit": "did not converge", "infeasible": "Clean infeasible",
                "failed": "Cleaning failed"}[r.status]  # whatever the solver reached, the headline says it
    assert out["verdict"]["headline"].startswith(expected) or expected in out["verdict"]["headline"]


def test_infeasible_clean_is_shown_but_flagged(tmp_path, cleaned):
    import dataclasses

    noisy, r = cleaned
    bad = dataclasses.replace(r, status="infeasible")
    path = report.write(noisy, bad.motion, tmp_path / "inf.html", result=bad, json_path=tmp_path / "inf.json")
    out = json.loads((tmp_path / "inf.json").read_text())
    assert out["verdict"]["level"] == "bad" and "infeasible" in out["verdict"]["headline"]
    assert out["after"] is not None  # the motion is shown, so the user can see what went wrong
    assert "do not use this motion" in path.read_text()


def test_failed_clean_result_shows_the_input_and_why(tmp_path, cleaned):
    import dataclasses

    noisy, r = cleaned
    failed = dataclasses.replace(r, motion=r.input, status="failed",
                                 warnings=("Levenberg-Marquardt could not find a descent step",))
    path = report.write(noisy, None, tmp_path / "failed.html", result=failed, json_path=tmp_path / "f.json")
    html = path.read_text()
    assert "Cleaning failed" in html and "could not find a descent step" in html
    out = json.loads((tmp_path / "f.json").read_text())
    assert out["after"] is None and out["status"] == "failed" and "'failed'" in out["failure"]
    assert [t["name"] for t in json.loads(parse(path).scripts["motion-data"])["tracks"]] == ["before"]


def test_report_command_embeds_the_video(tmp_path, walk):
    from motionfix.app.cli import main

    before = tmp_path / "before.txt"
    mf.save(corrupt(walk.slice(0, 12), seed=1), before)
    after = tmp_path / "after.txt"
    mf.save(walk.slice(0, 12), after)
    (tmp_path / "media").mkdir()
    out = tmp_path / "r.html"
    assert main(["report", str(before), str(after), "-o", str(out), "--video", str(tmp_path / "media" / "v.webm")]) == 0
    assert (tmp_path / "media" / "v.webm").stat().st_size > 1000
    assert '<video controls loop muted src="media/v.webm">' in out.read_text()


def test_clean_command_writes_the_report(tmp_path, walk):
    from motionfix.app.cli import main

    src = tmp_path / "noisy.txt"
    mf.save(corrupt(walk.slice(0, 24), seed=7), src)
    out, html = tmp_path / "clean.txt", tmp_path / "clean.html"
    assert main(["clean", str(src), "-o", str(out), "--report", str(html), "--quiet", "--allow-unconverged"]) == 0
    summary = json.loads((tmp_path / "clean.txt.clean.json").read_text())
    m = json.loads((tmp_path / "clean.metrics.json").read_text())
    assert m["status"] == summary["status"]
    assert m["solver"]["iterations"] == summary["iterations"]
    assert m["after"]["jitter_m_per_s3"] < m["before"]["jitter_m_per_s3"]
    assert "Solver" in html.read_text()


def test_clean_command_reports_an_unconverged_solve(tmp_path, walk, capsys):
    from motionfix.app.cli import main

    src = tmp_path / "noisy.txt"
    mf.save(corrupt(walk.slice(0, 24), seed=7), src)
    out, html = tmp_path / "clean.txt", tmp_path / "clean.html"
    assert main(["clean", str(src), "-o", str(out), "--report", str(html), "--max-iterations", "1"]) == 1
    assert "did not converge" in capsys.readouterr().err
    assert not out.exists()  # the motion is not written...
    m = json.loads((tmp_path / "clean.metrics.json").read_text())
    assert m["status"] != "converged" and m["verdict"]["level"] in ("warn", "bad")  # ...but the report says why
    assert m["status"] in html.read_text()


def test_dynamics_stage_plots(tmp_path, cleaned):
    import dataclasses

    from trajopt.dynamics import solve_dynamics

    noisy, r = cleaned
    d = solve_dynamics(r.motion, r.contacts, r.ground)
    res = dataclasses.replace(r, motion=d.motion, dynamics=d)
    path = report.write(noisy, res.motion, tmp_path / "dyn.html", result=res, json_path=tmp_path / "dyn.json")
    html = path.read_text()
    for plot in ("com-height", "grf-vertical", "dynamics-residual"):
        svg = html[html.index(f'data-plot="{plot}"'):]
        svg = svg[: svg.index("</svg>")]
        assert 'class="line s-after"' in svg and 'class="empty"' not in svg, plot
    # the GRF plot's largest value is the largest summed vertical contact force (its axis covers it)
    grf = html[html.index('data-plot="grf-vertical"'):]
    ticks = [float(v) for v in re.findall(r'<text class="tick"[^>]*text-anchor="end">([-\d.e+]+)</text>',
                                           grf[: grf.index("</svg>")])]
    fy = np.asarray(d.contact_forces)[..., 1].sum(axis=1)
    assert max(ticks) >= fy.max() - 1e-6 and min(ticks) <= min(fy.min(), d.body_weight) + 1e-6
    out = json.loads((tmp_path / "dyn.json").read_text())
    assert out["dynamics"]["status"] == d.status
    assert out["dynamics"]["mean_residual_share"] == pytest.approx(float(np.mean(d.residual_share)))
    assert out["after"]["dynamics_residual_bw"] == pytest.approx(
        metrics.evaluate(d.motion, contacts=r.contacts, ground=r.ground)["dynamics_residual_bw"])


def test_report_command_reads_the_clean_summary(tmp_path, walk):
    from motionfix.app.cli import main
    from motionfix.contacts import ContactSchedule, estimate_ground
    from motionfix.errors import FormatError

    src, out = tmp_path / "noisy.txt", tmp_path / "clean.txt"
    noisy = corrupt(walk.slice(0, 24), seed=7)
    mf.save(noisy, src)
    assert main(["clean", str(src), "-o", str(out), "--quiet", "--allow-unconverged"]) == 0
    summary = json.loads((tmp_path / "clean.txt.clean.json").read_text())
    js = tmp_path / "m.json"
    assert main(["report", str(src), str(out), "-o", str(tmp_path / "r.html"), "--json", str(js)]) == 0
    m = json.loads(js.read_text())
    assert m["status"] == summary["status"] and m["solver"]["iterations"] == summary["iterations"]
    assert m["objective"] == pytest.approx(summary["objective"])
    # scored with the cleaner's contact schedule; the input against its own fitted ground (the CLI moved it)
    c = summary["contacts"]
    contacts = ContactSchedule.from_intervals(c["points"], 24, c["intervals"])
    after = mf.load(out)
    assert m["after"] == pytest.approx(metrics.evaluate(after, contacts=contacts, ground=report.load_clean_summary(
        tmp_path / "clean.txt.clean.json", 24).ground))
    assert m["before"] == pytest.approx(metrics.evaluate(mf.load(src), contacts=contacts,
                                                         ground=estimate_ground(mf.load(src))[0]))
    assert main(["report", str(src), str(out), "-o", str(tmp_path / "r2.html"), "--json", str(js),
                 "--no-clean-summary"]) == 0
    assert json.loads(js.read_text())["status"] is None
    # a summary of another clip is refused, naming the file and field
    with pytest.raises(FormatError, match="contacts.n_frames"):
        report.load_clean_summary(tmp_path / "clean.txt.clean.json", 30)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**summary, "status": "fine"}))
    with pytest.raises(FormatError, match="status"):
        report.load_clean_summary(bad, 24)


def test_report_on_a_real_skating_vs_cleaned_pair(tmp_path):
    """DeepMotionEditing's foot-contact cleanup of a network's output (third-party files): the report must see less
    foot skating after it, say so in words, and list what the BVH reader assumed."""
    from pathlib import Path

    data = Path(__file__).parent / "data" / "openpose_treadmill" / "demo_video_1"
    raw, fixed = mf.load(data / "raw.bvh"), mf.load(data / "fixed.bvh")
    path = report.write(raw, fixed, tmp_path / "treadmill.html", json_path=tmp_path / "treadmill.json")
    out = json.loads((tmp_path / "treadmill.json").read_text())
    assert out["after"]["foot_skating_mm_per_frame"] < 0.8 * out["before"]["foot_skating_mm_per_frame"]
    assert out["after"]["penetration_mean_mm"] < out["before"]["penetration_mean_mm"]
    improved = next(f["text"] for f in out["verdict"]["findings"] if f["text"].startswith("Improved"))
    assert "Skating" in improved and "mm/frame" in improved
    html = path.read_text()
    assert "raw.bvh" in html and "fixed.bvh" in html
    for note in raw.metadata["assumptions"]:
        assert note in {n["text"] for n in out["notes"]}
