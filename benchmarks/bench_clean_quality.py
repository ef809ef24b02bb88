"""Quality of ``trajopt.clean`` against the filter baselines on ``motionfix bench`` (ground-truth mode).

Run: ``OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_clean_quality.py [--seeds N] [--noise
independent]``; writes ``bench_clean_quality.md`` / ``.json`` (``bench_clean_quality_independent.*`` for the second
noise model) beside this file: the bench table (every clip shipped with PyBullet, resampled to 30 fps, corrupted by
the noise model of :data:`motionfix.noise.NOISE_MODELS`, scored against the clean clip with its contacts and the floor
``y = 0``) and a check of the issues' quality targets (5 and 26), measured side by side in the same run.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
CLEANERS = ("identity", "savgol", "gaussian", "one_euro_vibe", "one_euro_smoothnet", "butterworth", "trajopt",
            "trajopt_kinematic")


def _kinematic(motion):
    """``trajopt.clean`` without the dynamics stage; a non-converged status fails the run, as for ``trajopt``."""
    import trajopt
    from motionfix.errors import SolveError

    r = trajopt.clean(motion, trajopt.CleanConfig(dynamics=False))
    if r.status != "converged":
        raise SolveError(f"trajopt did not converge (status {r.status!r})", status=r.status, result=r)
    return r.motion


def targets(table: dict, name: str = "trajopt") -> list[tuple[str, bool, str]]:
    """The issue's quality targets checked on the aggregate rows (cleaner -> metrics) for cleaner ``name``."""
    t = table[name]
    ref = table["(clean reference)"]
    baselines = [k for k in table if not k.startswith("trajopt") and k not in ("(clean reference)", "identity")]
    best_mpjpe = min(table[b]["mpjpe_mm"] for b in baselines)
    best_acc = min(table[b]["accel_error_mm_per_frame2"] for b in baselines)
    return [
        ("MPJPE below every baseline", t["mpjpe_mm"] < best_mpjpe,
         f"{t['mpjpe_mm']:.1f} mm vs best baseline {best_mpjpe:.1f} mm"),
        ("acceleration error below every baseline", t["accel_error_mm_per_frame2"] < best_acc,
         f"{t['accel_error_mm_per_frame2']:.2f} vs best baseline {best_acc:.2f} mm/frame^2"),
        ("foot skating within 1 mm/frame of the ground truth's",
         abs(t["foot_skating_mm_per_frame"] - ref["foot_skating_mm_per_frame"]) <= 1.0,
         f"{t['foot_skating_mm_per_frame']:.2f} vs ground truth {ref['foot_skating_mm_per_frame']:.2f} mm/frame"),
        ("mean penetration <= 1 mm", t["penetration_mean_mm"] <= 1.0, f"{t['penetration_mean_mm']:.2f} mm"),
        ("no frame deeper than 1 cm", t["penetration_max_mm"] <= 10.0, f"max {t['penetration_max_mm']:.2f} mm"),
        ("no joint-limit violation", t["joint_limit_violation_share"] == 0.0,
         f"share {t['joint_limit_violation_share']:.3f}, max excess {t['joint_limit_violation_rad']:.4f} rad"),
        ("angular speed p95 within 10 % of the ground truth's (issue 26)",
         abs(t["angular_velocity_p95_rad_per_s"] / ref["angular_velocity_p95_rad_per_s"] - 1) <= 0.10,
         f"{t['angular_velocity_p95_rad_per_s']:.2f} vs ground truth {ref['angular_velocity_p95_rad_per_s']:.2f} rad/s"),
        ("label-free skating <= ground truth + 1 mm/frame (issue 26)",
         t["foot_skating_label_free_mm_per_frame"] <= ref["foot_skating_label_free_mm_per_frame"] + 1.0,
         f"{t['foot_skating_label_free_mm_per_frame']:.2f} vs ground truth "
         f"{ref['foot_skating_label_free_mm_per_frame']:.2f} mm/frame"),
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--clips", nargs="*", default=None)
    ap.add_argument("--noise", choices=("calibrated", "independent"), default="calibrated")
    ap.add_argument("--out", default=None, help="output base path (default: bench_clean_quality[_independent])")
    args = ap.parse_args(argv)
    if args.out is None:
        args.out = str(HERE / ("bench_clean_quality" + ("" if args.noise == "calibrated" else "_" + args.noise)))
    from motionfix.app.bench import bench, register_cleaner

    register_cleaner("trajopt_kinematic", _kinematic)
    result = bench(cleaners=list(CLEANERS), clips=args.clips, seeds=args.seeds, noise=args.noise)
    md = result.to_markdown() if hasattr(result, "to_markdown") else str(result)
    rows = {r.cleaner: r.metrics for r in result.rows}
    lines = [md, "", "## Quality targets (issues 5 and 26)", ""]
    for cleaner in ("trajopt", "trajopt_kinematic"):
        lines.append(f"{cleaner}:")
        if rows.get(cleaner):
            for name, ok, detail in targets(rows, cleaner):
                lines.append(f"- {'PASS' if ok else 'FAIL'}: {name} ({detail})")
        else:
            failed = next((r for r in result.rows if r.cleaner == cleaner), None)
            lines.append(f"- row failed: {failed.first_error if failed else 'missing'}")
        lines.append("")
    text = "\n".join(lines) + "\n"
    Path(args.out + ".md").write_text(text)
    Path(args.out + ".json").write_text(json.dumps({r.cleaner: {"metrics": r.metrics, "runs": r.runs,
                                                                "failures": r.failures, "first_error": r.first_error,
                                                                "frames_per_s": r.frames_per_s, "peak_mb": r.peak_mb}
                                                    for r in result.rows}, indent=2) + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
