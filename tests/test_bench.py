"""The bench runner: a fast subset, failing cleaners, estimates mode, CLI (issue 4)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import motionfix as mf
from motionfix.app import bench
from motionfix.app.cli import main
from motionfix.metrics import METRICS


@pytest.fixture(scope="module")
def small():
    return bench.bench(["identity", "gaussian", "butterworth"], clips=["walk", "run"], seeds=1)


def test_fast_subset_scores_the_baselines(small):
    assert [r.cleaner for r in small.rows] == [bench.REFERENCE_ROW, "identity", "gaussian", "butterworth"]
    assert all(r.ok for r in small.rows)
    ident, gauss = small.row("identity"), small.row("gaussian")
    ref = small.row(bench.REFERENCE_ROW)
    assert ref.metrics["mpjpe_mm"] == 0.0
    assert ident.metrics["mpjpe_mm"] > 30 and ident.metrics["accel_error_mm_per_frame2"] > 10
    assert gauss.metrics["accel_error_mm_per_frame2"] < 0.6 * ident.metrics["accel_error_mm_per_frame2"]
    assert gauss.metrics["jitter_m_per_s3"] < ident.metrics["jitter_m_per_s3"]
    assert ident.runs == 2 and gauss.frames_per_s > 0 and gauss.peak_mb >= 0
    # the run records are the per-clip values the row averages
    per = [r.metrics["mpjpe_mm"] for r in small.runs if r.cleaner == "gaussian"]
    assert gauss.metrics["mpjpe_mm"] == pytest.approx(np.mean(per))


def test_markdown_and_json(small):
    md = small.to_markdown()
    for k in small.metric_names():
        assert METRICS[k].label in md
    assert "frames/s" in md and "peak MB" in md and "Noise calibration" in md
    assert md.count("\n| ") == len(small.rows) + 1
    d = json.loads(json.dumps(small.to_dict()))
    assert {r["cleaner"] for r in d["rows"]} >= {"identity", "gaussian"}
    assert len(d["runs"]) == len(small.runs)


def test_reproducible():
    a = bench.bench(["identity"], clips=["walk"], seeds=2, reference=False)
    b = bench.bench(["identity"], clips=["walk"], seeds=2, reference=False)
    assert a.row("identity").metrics == b.row("identity").metrics
    s0, s1 = [r.metrics["mpjpe_mm"] for r in a.runs]
    assert s0 != s1


def _raises(motion):
    raise RuntimeError("boom")


def _drops_frames(motion):
    return motion.slice(0, motion.n_frames - 1)


def _explodes(motion):
    return motion.replace(root_position=motion.root_position * 1e300)


def _not_a_motion(motion):
    return motion.to_array()


def test_failing_cleaners_are_reported_not_scored():
    cleaners = {"raises": _raises, "drops": _drops_frames, "explodes": _explodes, "array": _not_a_motion,
                "identity": bench.get_cleaner("identity")}
    res = bench.bench(cleaners, clips=["walk"], reference=False)
    reasons = {r.cleaner: r.status for r in res.rows}
    assert "RuntimeError: boom" in reasons["raises"]
    assert "38 frames for a 39-frame input" in reasons["drops"]
    assert "non-finite" in reasons["explodes"]
    assert "not a Motion" in reasons["array"]
    for name in ("raises", "drops", "explodes", "array"):
        row = res.row(name)
        assert not row.ok and row.metrics == {}
        line = [ln for ln in res.to_markdown().splitlines() if ln.startswith(f"| {name} |")][0]
        assert "failed 1/1" in line and " - |" in line
    assert res.row("identity").ok


def test_trajopt_is_registered_lazily():
    assert "trajopt" in bench.CLEANERS
    code = "import motionfix.app.bench, sys; print('trajopt' in sys.modules, 'torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]


def test_estimates_mode_without_ground_truth():
    res = bench.bench_estimates([mf.example_path("walk")], ["identity", "gaussian"])
    assert res.mode == "estimates"
    for r in res.rows:
        assert r.ok and "mpjpe_mm" not in r.metrics and "jitter_m_per_s3" in r.metrics
    assert res.row("gaussian").metrics["jitter_m_per_s3"] < res.row("identity").metrics["jitter_m_per_s3"]
    with pytest.raises(ValueError, match="at least one"):
        bench.bench_estimates([])


def test_cli(tmp_path, capsys):
    out = tmp_path / "b.json"
    md = tmp_path / "b.md"
    assert main(["bench", "--clips", "walk", "--cleaners", "identity", "--json", str(out),
                 "--markdown", str(md)]) == 0
    printed = capsys.readouterr().out
    assert "| identity | ok |" in printed and md.read_text() == printed
    assert json.loads(out.read_text())["rows"][1]["cleaner"] == "identity"
    assert main(["bench", "--clips", "walk", "--estimates", "x.txt"]) == 1
    assert main(["bench", "--cleaners", "nope"]) == 1
    assert "unknown cleaner 'nope'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["bench", "--help"])
    assert e.value.code == 0


def test_trajopt_row_follows_the_solver_status():
    """The real optimizer: its row is scored exactly when ``trajopt.clean`` reports convergence."""
    import trajopt

    from motionfix.noise import corrupt
    from motionfix.resample import resample

    res = bench.bench(["trajopt"], clips=["walk"], reference=False)
    status = trajopt.clean(corrupt(resample(mf.load("example:walk"), 30.0), seed=0)).status
    row = res.row("trajopt")
    assert row.ok == (status == "converged")
    if row.ok:
        assert np.isfinite(row.metrics["mpjpe_mm"])
    else:
        assert f"status '{status}'" in row.status and row.metrics == {}


def test_failed_runs_keep_their_time():
    import time as _time

    def slow_fail(motion):
        _time.sleep(0.05)
        raise ValueError("gave up")

    res = bench.bench({"slow": slow_fail}, clips=["walk"], reference=False)
    (run,) = res.runs
    assert not run.ok and "ValueError: gave up" in run.error and run.seconds >= 0.05


def test_short_clip_adaptations_are_shown(tmp_path):
    short = mf.load("example:walk").slice(0, 12)
    path = mf.save(short, tmp_path / "short.txt")
    res = bench.bench(["savgol", "butterworth"], clips=[str(path)], reference=False)
    assert all(r.ok for r in res.rows)
    md = res.to_markdown()
    assert "- savgol: savgol: window 31 -> 11" in md
    assert "- butterworth: butterworth: edge padding" in md


def test_independent_noise_model_and_its_header():
    res = bench.bench(["identity"], ["walk"], seeds=1, noise="independent")
    assert res.noise == "independent" and res.calibration_line() == ""
    calibrated = bench.bench(["identity"], ["walk"], seeds=1)
    a, b = res.row("identity").metrics, calibrated.row("identity").metrics
    assert a["mpjpe_mm"] > 20 and a["mpjpe_mm"] != b["mpjpe_mm"]  # another noise, not the calibrated one
    assert "independent noise model" in res.to_markdown()
    with pytest.raises(ValueError, match="unknown noise model"):
        bench.bench(["identity"], ["walk"], noise="pink")


def test_cli_estimates_scores_filters_and_the_cleaner(tmp_path, capsys):
    """``bench --estimates``: the input, every baseline filter and the cleaned motion side by side, with the
    best-filter / cleaned ratios and the verdict."""
    out = tmp_path / "e.json"
    assert main(["bench", "--estimates", "example:walk", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| example:walk | input |" in printed and "| example:walk | cleaned |" in printed
    doc = json.loads(out.read_text())
    (clip,) = doc.values()
    assert set(clip["rows"]) >= {"input", "butterworth", "savgol", "gaussian", "one_euro", "cleaned"}
    assert clip["best_filter"] in clip["rows"] and clip["status"] == "converged"
    assert clip["verdict"]["level"] in ("ok", "warn", "bad")
    assert main(["bench", "--estimates", "example:walk", "--cleaners", "identity"]) == 1


@pytest.mark.slow
def test_speed_against_an_older_revision_times_each_checkout_with_its_own_code(tmp_path):
    """``bench_clean_speed.py --against``: each side imports its own checkout (the child refuses otherwise), both
    clean the same input, and the temporary worktree is removed."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "speed"
    before = subprocess.run(["git", "worktree", "list"], cwd=root, capture_output=True, text=True).stdout
    proc = subprocess.run([sys.executable, str(root / "benchmarks" / "bench_clean_speed.py"), "--against", "HEAD~1",
                           "--rounds", "1", "--out", str(out)], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads(Path(str(out) + "_against.json").read_text())
    assert res["old"] != res["new"] and set(res["modes"]) == {"kinematic", "default"}
    for m in res["modes"].values():
        assert m["status"]["old"] == m["status"]["new"] == ["converged"] * 3
        assert m["ratio"] == pytest.approx(m["median_s"]["new"] / m["median_s"]["old"]) and m["ratio"] > 0
    assert "new / old time" in Path(str(out) + "_against.md").read_text()
    assert subprocess.run(["git", "worktree", "list"], cwd=root, capture_output=True, text=True).stdout == before
    # a child given a checkout that is not where its trajopt comes from refuses to time it
    bad = subprocess.run([sys.executable, str(root / "benchmarks" / "bench_clean_speed.py"), "--throughput-child",
                          str(tmp_path), "kinematic", "none.txt", "1"], capture_output=True, text=True, cwd=tmp_path)
    assert bad.returncode != 0 and "not the checkout" in bad.stderr
