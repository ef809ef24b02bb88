"""Benchmark of the HTML report against its targets: a 300-frame clip's report in at most 3 s and at most 5 MB.

The clip: PyBullet's ``dance_b`` (153 frames at 60 fps, the DeepMimic humanoid) resampled to 120 fps and cut to 300
frames; ``before`` is it corrupted by the calibrated monocular noise model (``motionfix.noise.corrupt``, seed 0),
``after`` the Savitzky-Golay baseline's output, and the clean clip is the ground truth, so every section of the page
(ground-truth metrics included) is built. Timed in one run, side by side: the whole ``report.write`` and, separately,
the three ``metrics.evaluate`` calls it makes, to show what share of the report's time the metrics take.

Run: ``OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_report.py`` (output in
``benchmarks/bench_report.txt``).
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

TARGET_SECONDS = 3.0
TARGET_BYTES = 5 * 1024 * 1024
FRAMES = 300


def main() -> int:
    import motionfix as mf
    from motionfix import metrics, report
    from motionfix.baselines import savgol
    from motionfix.contacts import detect_contacts, estimate_ground
    from motionfix.noise import corrupt
    from motionfix.resample import resample

    gt = resample(mf.load("example:dance_b"), 120.0).slice(0, FRAMES)
    before = corrupt(gt, seed=0)
    after = savgol(before)
    # warm-up: imports, pysindy, the humanoid URDF parse (paid once per process, not per report)
    with tempfile.TemporaryDirectory() as d:
        report.write(before.slice(0, 20), after.slice(0, 20), Path(d) / "warm.html", ground_truth=gt.slice(0, 20))
    runs = []
    with tempfile.TemporaryDirectory() as d:
        for i in range(3):
            # fresh copies so no cached forward kinematics is reused between runs
            b, a, g = (m.replace() for m in (before, after, gt))
            t0 = time.perf_counter()
            path = report.write(b, a, Path(d) / f"report{i}.html", ground_truth=g, json_path=Path(d) / f"m{i}.json")
            t_report = time.perf_counter() - t0
            size = path.stat().st_size
            b, a, g = (m.replace() for m in (before, after, gt))
            t0 = time.perf_counter()
            ground, _ = estimate_ground(g)
            contacts = detect_contacts(g, ground)
            for m in (b, a):
                metrics.evaluate(m, g, contacts=contacts, ground=ground)
            metrics.evaluate(g, contacts=contacts, ground=ground)
            t_metrics = time.perf_counter() - t0
            runs.append((t_report, t_metrics, size))
    best = min(runs)
    t_report, t_metrics, size = best
    lines = [
        f"clip: dance_b resampled to 120 fps, {gt.n_frames} frames; before = corrupt(seed=0), after = savgol, "
        "ground truth given",
        f"report.write (HTML + metrics JSON), best of {len(runs)}: {t_report:.3f} s "
        f"= {t_report / TARGET_SECONDS:.2f} x the {TARGET_SECONDS:g} s target",
        f"  of which metrics.evaluate (3 motions) + contact detection, timed alone: {t_metrics:.3f} s "
        f"({t_metrics / t_report:.0%} of the report's time)",
        f"  page building (plots, player data, template) by difference: {t_report - t_metrics:.3f} s",
        f"report size: {size / 1e6:.3f} MB = {size / TARGET_BYTES:.2f} x the 5 MiB target",
        "all runs (report s, metrics s, bytes): " + "; ".join(f"{r:.3f}, {m:.3f}, {s}" for r, m, s in runs),
        "targets met" if (t_report <= TARGET_SECONDS and size <= TARGET_BYTES) else "TARGET MISSED",
    ]
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    from motionfix.fileio import atomic_write

    atomic_write(Path(__file__).with_suffix(".txt"), text)
    return 0 if (t_report <= TARGET_SECONDS and size <= TARGET_BYTES) else 1


if __name__ == "__main__":
    sys.exit(main())
