"""Real estimates, no ground truth: label-free figures of the raw input, each baseline filter and ``trajopt.clean``.

For every shared real clip (the ASAP/TRAM SMPL estimates, the treadmill network output, the MotionBERT SMPL mesh),
:func:`motionfix.figures.score_estimate` scores the raw input, Butterworth, Savitzky-Golay (its best window),
Gaussian and One-Euro, and the cleaned motion on label-free skating, penetration, the dynamics residual with each
motion's own contacts and jitter, with the plausibility checks against the input; the verdict is that of
:func:`motionfix.figures.compute` (the report's). Target (issue 26): label-free skating, penetration and dynamics
residual at least 3x lower than the best filter's, and no verdict OK on a clip whose plausibility checks fail.

    python benchmarks/bench_estimates.py [--json benchmarks/bench_estimates.json] [--md benchmarks/bench_estimates.md]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

DATA = Path("/work/shared/data")
CLIPS = {
    "tram_squat": DATA / "asap_tram_smpl/video_squat_level1_filter_amass.npz",
    "tram_walk": DATA / "asap_tram_smpl/video_walk_level1_filter_amass.npz",
    "tram_jump_forward": DATA / "asap_tram_smpl/video_jump_forward_level1_filter_amass.npz",
    "tram_balance": DATA / "asap_tram_smpl/video_single_foot_balance_level1_filter_amass.npz",
    "tram_kick": DATA / "asap_tram_smpl/video_kick_level1_filter_amass.npz",
    "tram_kobe": DATA / "asap_tram_smpl/video_Kobe_level1_amass.npz",
    "tram_bolt": DATA / "asap_tram_smpl/video_Bolt_level1_amass.npz",
    "treadmill_raw": DATA / "openpose_treadmill/demo_video_1/raw.bvh",
}
TARGET = ("foot_skating_label_free_mm_per_frame", "penetration_mean_mm", "dynamics_residual_bw")


def main(argv=None) -> int:
    import motionfix as mf
    import trajopt
    from motionfix import figures

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default="benchmarks/bench_estimates.json")
    ap.add_argument("--md", default="benchmarks/bench_estimates.md")
    ap.add_argument("--clips", nargs="*", default=list(CLIPS))
    args = ap.parse_args(argv)
    out = {}
    for name in args.clips:
        m = mf.load(CLIPS[name])
        t0 = time.perf_counter()
        result = trajopt.clean(m)
        seconds = time.perf_counter() - t0
        s = figures.score_estimate(m, result=result)
        figs = figures.compute(m, result.motion, result)
        out[name] = {"frames": m.n_frames, "fps": m.fps, "status": result.status, "clean_seconds": seconds,
                     **s.to_json(), "verdict": figs.verdict.to_dict(),
                     "plausibility": figs.plausibility.to_dict(),
                     "dynamics_stage": figs.to_json()["dynamics_stage"]}
        print(f"{name}: {m.n_frames} frames, {result.status}, best filter {s.best_filter}, ratios "
              + ", ".join(f"{k} {v:.3g}" for k, v in (s.ratios or {}).items())
              + f"; verdict {figs.verdict.level}", flush=True)
    Path(args.json).write_text(json.dumps(out, indent=1, allow_nan=False) + "\n")
    Path(args.md).write_text(markdown(out))
    return 0


def _f(v, digits=3) -> str:
    if v is None:
        return "-"
    if v == 0:
        return "0"
    return f"{v:.{digits}g}"


def markdown(out: dict) -> str:
    lines = ["# Real estimates: label-free figures, input vs filters vs trajopt.clean", "",
             "Written by `benchmarks/bench_estimates.py` (library: `motionfix.figures.score_estimate`, "
             "`motionfix.figures.compute`). No ground truth; every motion scored alike: skating where a foot point "
             "is below 2.5 cm in two consecutive frames (mm/frame), penetration of the lowest body point (mean mm), "
             "dynamics residual with the contacts the motion itself shows (body weight), jitter (m/s^3). "
             "`plausible`: the plausibility checks against the input (`motionfix.plausibility`).", ""]
    lines += ["| clip | motion | skating lf | pen. mean | pen. max | dyn. res. | jitter | plausible |",
              "|---|---|---:|---:|---:|---:|---:|---|"]
    for clip, d in out.items():
        for row, r in d["rows"].items():
            label = row + (f" (window {d['savgol_window']})" if row == "savgol" else "") + \
                (" **best filter**" if row == d["best_filter"] else "")
            lines.append(f"| {clip} | {label} | {_f(r['foot_skating_label_free_mm_per_frame'])} | "
                         f"{_f(r['penetration_mean_mm'])} | {_f(r['penetration_max_mm'])} | "
                         f"{_f(r['dynamics_residual_bw'])} | {_f(r['jitter_m_per_s3'])} | "
                         f"{'yes' if r['plausible'] else 'NO: ' + '; '.join(r['reasons'])} |")
    lines += ["", "## Best filter / cleaned (target: >= 3 on each) and the verdict", "",
              "| clip | frames | best filter | skating lf | penetration | dyn. residual | verdict | plausible | "
              "dyn. stage's own residual |", "|---|---:|---|---:|---:|---:|---|---|---:|"]
    met = {k: 0 for k in TARGET}
    for clip, d in out.items():
        r = d["ratios"] or {}
        for k in TARGET:
            met[k] += int((r.get(k) is None and d["rows"]["cleaned"][k] == 0) or (r.get(k) or 0) >= 3)
        ratio = [("inf" if r.get(k) is None else _f(r[k])) for k in TARGET]
        ds = d.get("dynamics_stage") or {}
        lines.append(f"| {clip} | {d['frames']} | {d['best_filter']} | " + " | ".join(ratio) +
                     f" | {d['verdict']['level']} | {'yes' if d['plausibility']['passed'] else 'NO'} | "
                     f"{_f(ds.get('residual_bw'))} |")
    n = len(out)
    lines += ["", "Clips meeting the 3x target: " + ", ".join(f"{k} {met[k]}/{n}" for k in TARGET) + ". "
              "`inf`: the cleaned value is 0. The dynamics stage's own residual is what the stage reported for its "
              "solution with its own contacts and forces; the dyn. residual columns are the metric, the same "
              "function for every motion.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
