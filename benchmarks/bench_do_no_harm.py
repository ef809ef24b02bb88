"""Do no harm (issue #26 part 2): how much ``trajopt.clean`` changes input that needs no cleaning.

    python benchmarks/bench_do_no_harm.py [--clips walk,run] [--no-kinematic | --no-full] [--out OUT]

For each of the 15 shipped (noise-free mocap) clips, cleaned with the default config, with and without the dynamics
stage:

* ``rel_mm``: mean over frames and joints of the change of joint positions relative to the root joint, mm
  (target <= 5 mm);
* ``abs_mm``: mean change of world joint positions, mm (target <= 10 mm);
* ``ang_p95``: the 95th percentile of all joints' angular speeds (:func:`motionfix.metrics.angular_speeds`, pooled),
  cleaned / input - 1, percent (target within +-5 %);
* ``root_mm`` / ``com_mm``: mean change of the root position / whole-body CoM, mm.

Held pose: the walk's first frame repeated for 5 s at 30 fps plus 1 mm Gaussian jitter (seed 0) on the root position
and about 1 mm (2 mrad) on every joint rotation; reported is the RMS and the largest deviation of the root and the CoM
from the exact held pose, input and cleaned (target: the cleaned gains <= 1 mm over the input).

``--set KEY=VALUE`` applies a CleanConfig option to every run (to measure a proposed change). Writes ``OUT.md``
and ``OUT.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import motionfix as mf
from motionfix import rotations as rot
from motionfix.metrics import angular_speeds
import trajopt


def _positions(m: mf.Motion) -> np.ndarray:
    return np.asarray(m.kinematics.positions)


def change(before: mf.Motion, after: mf.Motion) -> dict[str, float]:
    """Change of ``after`` relative to ``before`` (same frames), see the module docstring."""
    pb, pa = _positions(before), _positions(after)
    rb, ra = pb - pb[:, :1], pa - pa[:, :1]
    sb = np.concatenate([v for v in angular_speeds(before).values()])
    sa = np.concatenate([v for v in angular_speeds(after).values()])
    return {"rel_mm": 1e3 * float(np.linalg.norm(ra - rb, axis=-1).mean()),
            "abs_mm": 1e3 * float(np.linalg.norm(pa - pb, axis=-1).mean()),
            "root_mm": 1e3 * float(np.linalg.norm(after.root_position - before.root_position, axis=-1).mean()),
            "com_mm": 1e3 * float(np.linalg.norm(after.kinematics.com - before.kinematics.com, axis=-1).mean()),
            "ang_p95_in": float(np.percentile(sb, 95)), "ang_p95_out": float(np.percentile(sa, 95)),
            "ang_p95_pct": 100.0 * (float(np.percentile(sa, 95)) / max(float(np.percentile(sb, 95)), 1e-12) - 1.0)}


def held_pose(seconds: float = 5.0, fps: float = 30.0, jitter_m: float = 1e-3, seed: int = 0
              ) -> tuple[mf.Motion, mf.Motion]:
    """(exact held pose, jittered held pose): the walk's first frame repeated ``seconds`` at ``fps``."""
    walk = mf.load("example:walk")
    n = int(round(seconds * fps)) + 1
    poses = np.repeat(walk.to_array()[:1], n, axis=0)
    exact = mf.Motion.from_array(walk.skeleton, fps, poses, metadata={"source": "held walk frame 0"})
    rng = np.random.default_rng(seed)
    layout = walk.skeleton.pose_layout()
    noisy = poses.copy()
    noisy[:, layout["root_position"]] += rng.normal(0.0, jitter_m, (n, 3))
    rad = jitter_m / 0.5  # about 1 mm at a half-metre lever
    for j in walk.skeleton.movable:
        sl = layout[j.name]
        if j.kind == "spherical":
            dq = rot.from_rotvec(rng.normal(0.0, rad, (n, 3)))
            noisy[:, sl] = rot.multiply(noisy[:, sl], dq)
        else:
            noisy[:, sl] += rng.normal(0.0, rad, (n, 1))
    return exact, mf.Motion.from_array(walk.skeleton, fps, noisy, metadata={"source": "held walk frame 0 + jitter"})


def _deviation(m: mf.Motion, exact: mf.Motion) -> dict[str, float]:
    r = np.linalg.norm(m.root_position - exact.root_position, axis=-1)
    c = np.linalg.norm(m.kinematics.com - exact.kinematics.com, axis=-1)
    own_r = np.linalg.norm(m.root_position - m.root_position.mean(axis=0), axis=-1)
    own_c = np.linalg.norm(m.kinematics.com - m.kinematics.com.mean(axis=0), axis=-1)
    return {"root_motion_mm": 1e3 * float(np.sqrt(np.mean(own_r ** 2))),
            "com_motion_mm": 1e3 * float(np.sqrt(np.mean(own_c ** 2))),
            "root_rms_mm": 1e3 * float(np.sqrt(np.mean(r ** 2))), "root_max_mm": 1e3 * float(r.max()),
            "com_rms_mm": 1e3 * float(np.sqrt(np.mean(c ** 2))), "com_max_mm": 1e3 * float(c.max()),
            "root_range_mm": 1e3 * float(np.ptp(m.root_position, axis=0).max()),
            "com_range_mm": 1e3 * float(np.ptp(m.kinematics.com, axis=0).max())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", default=",".join(mf.example_clips()))
    ap.add_argument("--no-kinematic", action="store_true", help="skip the kinematic-only (--no-dynamics) runs")
    ap.add_argument("--no-full", action="store_true", help="skip the full (kinematic + dynamics) runs")
    ap.add_argument("--out", default=str(Path(__file__).with_name("bench_do_no_harm")))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a CleanConfig option for every run (JSON value), e.g. --set max_stance_slide=0.03")
    args = ap.parse_args(argv)
    overrides = {k: json.loads(v) for k, v in (kv.split("=", 1) for kv in args.set)}
    if "dynamics" in overrides:
        ap.error("the stages are chosen with --no-full / --no-kinematic, not --set dynamics=...")
    stages = ([] if args.no_full else [("full", True)]) + ([] if args.no_kinematic else [("kinematic", False)])
    if not stages:
        ap.error("--no-full and --no-kinematic leave nothing to run")
    rows = {}
    for clip in args.clips.split(","):
        m = mf.load(f"example:{clip}")
        for name, dyn in stages:
            t = time.perf_counter()
            res = trajopt.clean(m, trajopt.CleanConfig(dynamics=dyn, **overrides))
            row = change(m, res.motion)
            row.update(status=str(res.status), seconds=time.perf_counter() - t)
            rows[f"{clip}/{name}"] = row
            print(clip, name, {k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
    exact, noisy = held_pose()
    held = {"input": _deviation(noisy, exact)}
    for name, dyn in stages:
        res = trajopt.clean(noisy, trajopt.CleanConfig(dynamics=dyn, **overrides))
        held[name] = _deviation(res.motion, exact)
        held[name]["status"] = str(res.status)
        print("held", name, held[name], flush=True)
    print("held input", held["input"], flush=True)
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps({"clips": rows, "held": held}, indent=2) + "\n")
    lines = ["# Do no harm: trajopt.clean on noise-free input (`benchmarks/bench_do_no_harm.py`)", "",
             f"Config: defaults{''.join(', ' + kv for kv in args.set)}.", "",
             "Targets: rel <= 5 mm, abs <= 10 mm (mean over the 15 clips), angular speed p95 within 5 %; held pose "
             "gains <= 1 mm of root or CoM motion.", "",
             "| clip | stage | rel mm | abs mm | root mm | CoM mm | ang p95 in rad/s | ang p95 change % | status |",
             "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for k, r in rows.items():
        clip, stage = k.split("/")
        lines.append(f"| {clip} | {stage} | {r['rel_mm']:.1f} | {r['abs_mm']:.1f} | {r['root_mm']:.1f} | "
                     f"{r['com_mm']:.1f} | {r['ang_p95_in']:.2f} | {r['ang_p95_pct']:+.1f} | {r['status']} |")
    for stage, _ in stages:
        sel = [r for k, r in rows.items() if k.endswith("/" + stage)]
        lines.append(f"| **mean** | {stage} | {np.mean([r['rel_mm'] for r in sel]):.1f} | "
                     f"{np.mean([r['abs_mm'] for r in sel]):.1f} | {np.mean([r['root_mm'] for r in sel]):.1f} | "
                     f"{np.mean([r['com_mm'] for r in sel]):.1f} | | "
                     f"{np.mean([abs(r['ang_p95_pct']) for r in sel]):.1f} (mean abs) | |")
    lines += ["", "Held pose (walk frame 0 for 5 s at 30 fps, 1 mm jitter), deviation from the exact held pose:", "",
              "motion = RMS about its own mean (what the motion does), deviation = from the exact held pose (includes a "
              "constant offset, e.g. the floor placement).", "",
              "| | root motion mm | CoM motion mm | root RMS dev mm | root max dev mm | root range mm | CoM RMS dev mm "
              "| CoM max dev mm | CoM range mm |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for k, d in held.items():
        lines.append(f"| {k} | {d['root_motion_mm']:.2f} | {d['com_motion_mm']:.2f} | {d['root_rms_mm']:.2f} | "
                     f"{d['root_max_mm']:.2f} | {d['root_range_mm']:.2f} | "
                     f"{d['com_rms_mm']:.2f} | {d['com_max_mm']:.2f} | {d['com_range_mm']:.2f} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
