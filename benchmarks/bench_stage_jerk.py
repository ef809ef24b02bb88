"""What each stage of ``trajopt.clean`` does to jerk on the shared real estimates (issue 26, "do no harm": the
dynamics stage's CoM correction must not add oscillation).

    python benchmarks/bench_stage_jerk.py [--clips tram_kobe tram_bolt] [--out benchmarks/bench_stage_jerk]

For every clip of ``bench_estimates.CLIPS``: the jitter (:func:`motionfix.physical_metrics.jitter`, mean jerk norm
of the keypoints, m/s^3) of the input, of the kinematic stage alone (``dynamics=False``), of the default clean
(kinematic + dynamics stage), of the default clean with the dynamics stage's final ballistic pass off
(``DynamicsConfig(ballistic=False)``) and with its pose re-fit's frames coupled (``refit_smooth_hz=2``), over
all keypoints and per body part (arms: elbows and wrists; legs: knees, ankles and the foot points; trunk: root,
chest, neck, hips, shoulders); the dynamics stage's mean residual force; and the largest one-frame step of the root's
change by the dynamics stage (full minus kinematic, mm: the ballistic pass translates a flight run as a whole).
Every clean runs with the dynamics stage's time limit raised to 600 s, so that the numbers do not depend on how busy
the machine is (the default 30 s can cut a long clip's second, tightened solve). Writes ``OUT.md`` and ``OUT.json``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import motionfix as mf  # noqa: E402
import trajopt  # noqa: E402
from motionfix.fileio import atomic_write  # noqa: E402
from motionfix.physical_metrics import jitter  # noqa: E402

from bench_estimates import CLIPS  # noqa: E402

#: The dynamics stage's time limit in every clean here, s (the default's 30 s depends on the machine's load).
TIME_LIMIT = 600.0

PARTS = {"arms": ("elbow", "wrist"), "legs": ("knee", "ankle", "heel", "toe"),
         "trunk": ("root", "chest", "neck", "hip", "shoulder")}


def part_columns(motion: mf.Motion) -> dict[str, np.ndarray]:
    """Keypoint columns (:func:`motionfix.physical_metrics.keypoints` order: joints, then foot points) per body
    part, by name."""
    names = list(motion.skeleton.names) + [p.name for p in motion.skeleton.foot_points]
    return {part: np.array([i for i, n in enumerate(names) if any(n == w or n.endswith("_" + w) or n.startswith(w)
                                                                  for w in words)])
            for part, words in PARTS.items()}


def jerk_row(motion: mf.Motion, cols: dict[str, np.ndarray]) -> dict[str, float]:
    j = jitter(motion)
    return {"all": j.mean_m_per_s3, **{p: float(j.per_joint_m_per_s3[c].mean()) for p, c in cols.items()}}


def measure(path: Path) -> dict:
    m = mf.load(path)
    cols = part_columns(m)
    kin = trajopt.clean(m, trajopt.CleanConfig(dynamics=False))
    dyn_cfg = dataclasses.replace(trajopt.CleanConfig().dynamics_options, time_limit=TIME_LIMIT)
    full = trajopt.clean(m, trajopt.CleanConfig(dynamics_options=dyn_cfg))
    nob = trajopt.clean(m, trajopt.CleanConfig(dynamics_options=dataclasses.replace(dyn_cfg, ballistic=False)))
    smoothed = trajopt.clean(m, trajopt.CleanConfig(dynamics_options=dataclasses.replace(dyn_cfg, refit_smooth_hz=2.0)))
    step = {k: 1e3 * float(np.abs(np.diff(r.motion.root_position - kin.motion.root_position, axis=0)).max())
            for k, r in (("full", full), ("ballistic_off", nob))}
    return {"frames": m.n_frames, "input": jerk_row(m, cols), "kinematic": jerk_row(kin.motion, cols),
            "full": jerk_row(full.motion, cols), "ballistic_off": jerk_row(nob.motion, cols),
            "refit_smoothed": jerk_row(smoothed.motion, cols),
            "status": {"kinematic": str(kin.status), "full": str(full.status), "ballistic_off": str(nob.status),
                       "refit_smoothed": str(smoothed.status)},
            "residual_bw": {k: float(r.dynamics.mean_residual_share)
                            for k, r in (("full", full), ("ballistic_off", nob), ("refit_smoothed", smoothed))},
            "root_step_mm": step}


def render(rows: dict) -> str:
    lines = ["# Jerk by stage on the real estimates (`benchmarks/bench_stage_jerk.py`)", "",
             "Jitter (mean jerk norm of the keypoints, m/s^3), all / arms / legs / trunk; *ballistic off*: the default "
             "clean with the dynamics stage's ballistic pass off; *re-fit smoothed*: the default clean with the pose "
             "re-fit's frames coupled (`refit_smooth_hz=2`; the default re-fits frame by frame). Root step: the "
             "largest one-frame step of the root's change by the dynamics stage (full minus kinematic), mm. Residual: "
             "the dynamics stage's mean residual force, bw.", "",
             "| clip | frames | input | kinematic | full | full, ballistic off | full, re-fit smoothed | "
             "full / kinematic, arms (re-fit smoothed) | residual bw full / re-fit smoothed | root step mm "
             "(full / ballistic off) |", "|---|---:|---|---|---|---|---|---:|---|---|"]

    def f(r):
        return f"{r['all']:.0f} / {r['arms']:.0f} / {r['legs']:.0f} / {r['trunk']:.0f}"
    for name, r in rows.items():
        lines.append(f"| {name} | {r['frames']} | {f(r['input'])} | {f(r['kinematic'])} | {f(r['full'])} | "
                     f"{f(r['ballistic_off'])} | {f(r['refit_smoothed'])} | "
                     f"{r['full']['arms'] / max(r['kinematic']['arms'], 1e-12):.2f} "
                     f"({r['refit_smoothed']['arms'] / max(r['kinematic']['arms'], 1e-12):.2f}) | "
                     f"{r['residual_bw']['full']:.4f} / {r['residual_bw']['refit_smoothed']:.4f} | "
                     f"{r['root_step_mm']['full']:.0f} / {r['root_step_mm']['ballistic_off']:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", nargs="*", choices=list(CLIPS), default=list(CLIPS))
    ap.add_argument("--out", default=str(HERE / "bench_stage_jerk"))
    args = ap.parse_args(argv)
    rows = {}
    for name in args.clips:
        rows[name] = measure(CLIPS[name])
        print(name, json.dumps(rows[name]), flush=True)
    out = Path(args.out)
    atomic_write(out.with_suffix(".json"), json.dumps(rows, indent=1) + "\n")
    text = render(rows)
    atomic_write(out.with_suffix(".md"), text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
