"""Full baseline benchmark: every shipped clip, three noise seeds, every filter baseline (issue 4).

Run from the repository root::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_baselines.py [--seeds 3] [--with-trajopt]

Writes ``benchmarks/bench_baselines.md`` (the table, throughput ratios measured side by side in this run, and per-joint
angular-speed percentiles, the seed paper's Fig. 10 comparison) and ``benchmarks/bench_baselines.json`` (every run).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def angular_speed_table(clips, cleaners, seed: int = 0) -> str:
    """Markdown: per joint, the 95th percentile of angular speed (rad/s) over all clips, per motion variant."""
    from motionfix.metrics import angular_speeds
    from motionfix.noise import corrupt

    columns = {"clean": [], **{name: [] for name in cleaners}}
    for _, gt in clips:
        noisy = corrupt(gt, seed=seed)
        columns["clean"].append(angular_speeds(gt))
        for name, cleaner in cleaners.items():
            columns[name].append(angular_speeds(cleaner(noisy)))
    joints = list(columns["clean"][0])
    head = "| joint | " + " | ".join(columns) + " |"
    lines = [head, "|---|" + "---:|" * len(columns)]
    for j in joints:
        vals = [np.percentile(np.concatenate([d[j] for d in columns[c]]), 95) for c in columns]
        lines.append(f"| {j} | " + " | ".join(f"{v:.2f}" for v in vals) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    from motionfix.app import bench
    from motionfix.baselines import BASELINES
    from motionfix.fileio import atomic_write

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--with-trajopt", action="store_true", help="add the trajopt cleaner (slow)")
    p.add_argument("--out", default=str(HERE / "bench_baselines"), help="output path without extension")
    args = p.parse_args(argv)
    names = list(BASELINES) + (["trajopt"] if args.with_trajopt else [])
    result = bench.bench(names, seeds=args.seeds, show_progress=True)
    ok = [r for r in result.rows if r.ok and r.cleaner != bench.REFERENCE_ROW]
    ref = max(ok, key=lambda r: r.frames_per_s if r.cleaner != "identity" else 0.0)
    ratios = ["| cleaner | frames/s | relative to " + ref.cleaner + " |", "|---|---:|---:|"]
    for r in ok:
        if r.cleaner != "identity":
            ratios.append(f"| {r.cleaner} | {r.frames_per_s:.0f} | {r.frames_per_s / ref.frames_per_s:.3f} |")
    clips = bench.load_clips(None)
    speeds = angular_speed_table(clips, {k: BASELINES[k] for k in ("identity", "gaussian", "butterworth")})
    text = "\n".join([
        "# Baseline benchmark", "",
        f"Command: `OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_baselines.py --seeds {args.seeds}"
        + (" --with-trajopt" if args.with_trajopt else "") + "`",
        f"Machine: {platform.machine()}, Python {platform.python_version()}, {platform.system()}", "",
        result.to_markdown(), "",
        "Throughput (cleaning only, same run, same machine):", "", *ratios, "",
        "95th percentile of joint angular speed, rad/s, over all clips (seed 0): clean mocap vs. noisy vs. filtered",
        "", speeds, ""])
    atomic_write(args.out + ".md", text)
    atomic_write(args.out + ".json", json.dumps(result.to_dict(), indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
