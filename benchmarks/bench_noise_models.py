"""The 15 shipped clips corrupted by both noise models, cleaned by the best filter and by ``trajopt.clean``.

Issue 26: a cleaner tuned on the calibrated model (:func:`motionfix.noise.corrupt`) must also be scored on the second,
independent one (:func:`motionfix.noise.corrupt_independent`); this script reports both side by side with library
functions only (:data:`motionfix.noise.NOISE_MODELS`, :func:`motionfix.baselines.butterworth`,
:func:`motionfix.metrics.evaluate` against the ground truth's contacts and ground, and
:func:`motionfix.figures.compute` for the verdict and the plausibility checks against the noisy input).

    python benchmarks/bench_noise_models.py [--seeds 1] [--clips walk run ...]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

COLUMNS = ("mpjpe_mm", "accel_error_mm_per_frame2", "foot_skating_mm_per_frame",
           "foot_skating_label_free_mm_per_frame", "penetration_mean_mm", "dynamics_residual_bw")


def main(argv=None) -> int:
    import motionfix as mf
    import trajopt
    from motionfix import baselines, figures, metrics, plausibility
    from motionfix.contacts import detect_contacts, estimate_ground
    from motionfix.noise import NOISE_MODELS
    from motionfix.resample import resample

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--clips", nargs="*", default=list(mf.example_clips()))
    ap.add_argument("--json", default="benchmarks/bench_noise_models.json")
    ap.add_argument("--md", default="benchmarks/bench_noise_models.md")
    args = ap.parse_args(argv)
    rows = []
    for clip in args.clips:
        gt = resample(mf.load(mf.example_path(clip)), 30.0)
        ground, _ = estimate_ground(gt)
        contacts = detect_contacts(gt, ground)
        for model, corrupt in NOISE_MODELS.items():
            for seed in range(args.seeds):
                noisy = corrupt(gt, seed=seed)
                t0 = time.perf_counter()
                result = trajopt.clean(noisy)
                seconds = time.perf_counter() - t0
                figs = figures.compute(noisy, result.motion, result)
                for cleaner, m in (("input", noisy), ("butterworth", baselines.butterworth(noisy)),
                                   ("trajopt", result.motion)):
                    # the cleaner moved its input onto y = 0: score it in the ground truth's frame like the others
                    g = result.ground if cleaner == "trajopt" else ground
                    s = metrics.evaluate(m, None, contacts=contacts, ground=g)
                    err = metrics.evaluate(m, gt, contacts=contacts, ground=g)
                    row = {"clip": clip, "model": model, "seed": seed, "cleaner": cleaner,
                           **{k: err[k] if k in err else s[k] for k in COLUMNS}}
                    if cleaner == "trajopt":
                        # the same checks against the ground truth: does the clean invent what the truth lacks?
                        # (pose change against the truth is the MPJPE column: left out)
                        vs_gt = plausibility.check(m, gt, ground=result.ground, before_ground=ground)
                        row.update(status=result.status, seconds=seconds, verdict=figs.verdict.level,
                                   implausible=[c.name for c in figs.plausibility.failed],
                                   implausible_vs_ground_truth=[c.name for c in vs_gt.failed
                                                                if c.name != "pose_change"])
                    rows.append(row)
                print(f"{clip} {model} seed {seed}: {result.status} in {seconds:.1f} s, verdict "
                      f"{figs.verdict.level}, implausible {[c.name for c in figs.plausibility.failed]}", flush=True)
    Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    Path(args.md).write_text(markdown(rows, args.seeds))
    return 0


def markdown(rows, seeds: int) -> str:
    lines = ["# Both noise models: input, Butterworth 3 Hz, trajopt.clean (means over clips)", "",
             f"Written by `benchmarks/bench_noise_models.py`: the shipped clips at 30 fps, seeds 0-{seeds - 1}. "
             "Errors against the ground truth (root-aligned MPJPE, acceleration error); skating on the ground "
             "truth's contacts and label-free; penetration; dynamics residual. `CHECK`: clips whose verdict "
             "(`motionfix.figures.compute`) is not OK; `implausible`: clips failing a plausibility check against "
             "the noisy input (what the report sees), and, last column, the same checks of the cleaned motion "
             "against the ground truth instead, pose change left out (that is the MPJPE column; a clip in both "
             "columns: the clean invented something the truth lacks too).", "",
             "| noise model | cleaner | " + " | ".join(COLUMNS) + " | CHECK / implausible vs input | "
             "implausible vs ground truth |",
             "|---|---|" + "---:|" * len(COLUMNS) + "---|---|"]
    for model in dict.fromkeys(r["model"] for r in rows):
        for cleaner in ("input", "butterworth", "trajopt"):
            sel = [r for r in rows if r["model"] == model and r["cleaner"] == cleaner]
            if not sel:
                continue
            vals = " | ".join(f"{np.mean([r[k] for r in sel]):.3g}" for k in COLUMNS)
            extra = " | "
            if cleaner == "trajopt":
                bad = sorted({f"{r['clip']}: {'+'.join(r['implausible'])}" for r in sel if r.get("implausible")})
                gt = sorted({f"{r['clip']}: {'+'.join(r['implausible_vs_ground_truth'])}" for r in sel
                             if r.get("implausible_vs_ground_truth")})
                extra = (f"{sum(r['verdict'] != 'ok' for r in sel)} / {len(bad)}"
                         + (f" ({', '.join(bad)})" if bad else "") + f" | {len(gt)}"
                         + (f" ({', '.join(gt)})" if gt else ""))
            lines.append(f"| {model} | {cleaner} | {vals} | {extra} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
