"""Root recovery (issue #26 part 1): root-relative estimates cleaned with and without :mod:`motionfix.root`.

    python benchmarks/bench_root_recovery.py [--clips walk,jump] [--no-real] [--out benchmarks/bench_root_recovery]

Synthetic: each of the 15 shipped clips made root-relative as a 3D-keypoint lifter gives it
(:func:`motionfix.root.relative_root`: the root translation replaced by the first frame's horizontal position and
the mean height, metadata ``"root": "absent"``), then

* ``recovered``: :func:`motionfix.root.recover_root` alone;
* ``cleaned``: ``trajopt.clean`` with the default config (root recovery hook, kinematic and dynamics stages);
* ``no recovery``: ``trajopt.clean`` with ``recover_root=False`` (the behaviour the issue reports).

Scores against the clip itself (the ground truth): ``pos cm`` mean root position error after aligning the first
frame (target <= 10), ``height cm`` mean root height error (target <= 3), ``flight %`` share of frames whose lowest
collision point is more than 3 cm above the floor y = 0 vs the ground truth's (target within 5 points; no invented
flight where the truth never leaves the ground). Clips supported by hands, knees or back are reported separately.

Real root-relative estimates (no ground truth): VideoPose3D dance (video2bvh's ``3d_pose.npy``, z-up joints the
reader tells from camera axes), MHFormer turn, MotionBERT cycling (no ground contact): recovery applied
or not, its contact evidence, flight share and mean lowest-point height after cleaning, with and without recovery,
and the warnings.

Writes ``OUT.md`` and ``OUT.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import motionfix as mf
from motionfix.root import recover_root, relative_root
import trajopt

BODY_SUPPORTED = ("crawl", "roll", "getup_facedown", "getup_faceup", "cartwheel")
FLIGHT_HEIGHT = 0.03
DATA = Path(__file__).resolve().parents[2] / "shared" / "data"  # the shared/ folder beside the checkout
REAL = {"videopose3d_dance": DATA / "video2bvh_dance/3d_pose.npy",
        "mhformer_turnbody": DATA / "mhformer_turnbody/output_keypoints_3d.npz",
        "motionbert_cycling": DATA / "motionbert_cycling/X3D_unsmoothed.npy"}


def flight_share(m: mf.Motion) -> float:
    return float((np.asarray(m.kinematics.lowest_points).min(axis=1) > FLIGHT_HEIGHT).mean())


def ballistic_share(m: mf.Motion) -> float:
    """Share of frames off the floor (lowest point above 3 cm) whose CoM also falls with at least g / 2: the mocap's
    own flight, without the frames where its feet float above the floor while the body is supported."""
    from motionfix.derivatives import acceleration

    low = np.asarray(m.kinematics.lowest_points).min(axis=1)
    acc = acceleration(np.asarray(m.kinematics.com), m.dt, method="smoothed")[:, 1]
    return float(((low > FLIGHT_HEIGHT) & (acc < -0.5 * mf.conventions.G)).mean())


def stance_slide(m: mf.Motion) -> float:
    """Mean horizontal step of the lowest foot point between frames where it is within 3 cm of the floor, mm/frame:
    how far the mocap's own planted feet slide (root recovery assumes they do not)."""
    fp = np.asarray(m.kinematics.foot_points)
    k = np.argmin(fp[:-1, :, 1], axis=1)
    t = np.arange(len(k))
    step = np.linalg.norm((fp[t + 1, k] - fp[t, k])[:, [0, 2]], axis=-1)
    low = fp[t, k, 1] < FLIGHT_HEIGHT
    return 1e3 * float(step[low].mean()) if low.any() else float("nan")


def scores(out: mf.Motion, truth: mf.Motion) -> dict[str, float]:
    r, g = np.asarray(out.root_position), np.asarray(truth.root_position)
    return {"pos_cm": 100 * float(np.linalg.norm((r - r[0]) - (g - g[0]), axis=1).mean()),
            "height_cm": 100 * float(np.abs(r[:, 1] - g[:, 1]).mean()),
            "flight_pct": 100 * flight_share(out)}


def _load_real(name: str, path: Path) -> mf.Motion:
    """The estimate as its reader reads it (video2bvh's z-up ``3d_pose.npy`` is told from camera axes by the
    VideoPose3D reader; MHFormer's ``.npz`` has its own reader)."""
    return mf.load(path)


def _real(name: str, path: Path) -> dict:
    m = _load_real(name, path)
    row: dict = {"frames": m.n_frames, "root_key": m.metadata.get("root", "world")}
    _, info = recover_root(m)
    row.update(applied=info.applied, evidence=info.evidence, recovered_flight_pct=100 * info.flight_share)
    for label, on in (("cleaned", True), ("no_recovery", False)):
        t = time.perf_counter()
        res = trajopt.clean(m, trajopt.CleanConfig(recover_root=on))
        low = np.asarray(res.motion.kinematics.lowest_points).min(axis=1)
        row[label] = {"status": str(res.status), "flight_pct": 100 * float((low > FLIGHT_HEIGHT).mean()),
                      "lowest_mean_cm": 100 * float(low.mean()), "lowest_p95_cm": 100 * float(np.percentile(low, 95)),
                      "root_height_range_cm": 100 * float(np.ptp(res.motion.root_position[:, 1])),
                      "contact_share": float(res.contacts.contact_share), "warnings": list(res.warnings),
                      "seconds": time.perf_counter() - t}
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", default=",".join(mf.example_clips()))
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--markdown-only", action="store_true", help="rewrite OUT.md from OUT.json")
    ap.add_argument("--out", default=str(Path(__file__).with_name("bench_root_recovery")))
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.markdown_only:
        data = json.loads(out.with_suffix(".json").read_text())
        for clip, row in data["clips"].items():
            row.setdefault("gt_ballistic_pct", 100 * ballistic_share(mf.load(f"example:{clip}")))
            row.setdefault("gt_slide_mm", stance_slide(mf.load(f"example:{clip}")))
        out.with_suffix(".json").write_text(json.dumps(data, indent=2) + "\n")
        out.with_suffix(".md").write_text(_markdown(data["clips"], data["real"]))
        return 0
    rows = {}
    for clip in args.clips.split(","):
        truth = mf.load(f"example:{clip}")
        rel = relative_root(truth)
        rec, info = recover_root(rel)
        row = {"gt_flight_pct": 100 * flight_share(truth), "gt_ballistic_pct": 100 * ballistic_share(truth),
               "gt_slide_mm": stance_slide(truth),
               "applied": info.applied, "evidence": info.evidence,
               "recovered": scores(rec if info.applied else rel, truth)}
        for label, on in (("cleaned", True), ("no_recovery", False)):
            t = time.perf_counter()
            res = trajopt.clean(rel, trajopt.CleanConfig(recover_root=on))
            row[label] = scores(res.motion, truth)
            row[label].update(status=str(res.status), seconds=time.perf_counter() - t)
        rows[clip] = row
        print(clip, json.dumps(row), flush=True)
    real = {}
    if not args.no_real:
        for name, path in REAL.items():
            if path.exists():
                real[name] = _real(name, path)
                print(name, json.dumps(real[name])[:400], flush=True)
    out.with_suffix(".json").write_text(json.dumps({"clips": rows, "real": real}, indent=2) + "\n")
    out.with_suffix(".md").write_text(_markdown(rows, real))
    return 0


def _markdown(rows: dict, real: dict) -> str:
    lines = ["# Root recovery (`benchmarks/bench_root_recovery.py`, issue #26 part 1)", "",
             "The 15 shipped clips made root-relative (root translation replaced by a constant height), then recovered "
             "(`motionfix.root.recover_root`), cleaned (`trajopt.clean`, default: recovery hook + kinematic + dynamics "
             "stage) and cleaned without recovery (`recover_root=False`). Targets: pos <= 10 cm (root position error "
             "after aligning the first frame), height <= 3 cm, flight share within 5 points of the ground truth's "
             f"(lowest collision point > {100 * FLIGHT_HEIGHT:g} cm above the floor), no invented flight.", "",
             "GT ballistic %: the ground truth's frames off the floor whose CoM also falls with at least g/2 (the mocap "
             "floats 4-6 cm above the floor in some supported frames, e.g. dance_b, which the plain flight share "
             "counts).", "",
             "GT slide: how far the ground truth's lowest foot point moves horizontally per frame while within 3 cm of the "
             "floor (the mocap's own foot skating; the recovery keeps planted points still, so the root drifts from "
             "the mocap's by about that much per frame).", "",
             "| clip | GT flight % (ballistic %) | GT slide mm/frame | recovered pos / height cm, flight % | cleaned pos / height cm, flight % | "
             "no recovery pos / height cm, flight % | meets targets (cleaned; flight vs plain or ballistic) |",
             "|---|---:|---:|---|---|---|---|"]

    def cell(s):
        return f"{s['pos_cm']:.1f} / {s['height_cm']:.1f}, {s['flight_pct']:.1f}"

    def ok(r):  # flight share within 5 points of the ground truth's, plain or ballistic
        s = r["cleaned"]
        near = min(abs(s["flight_pct"] - r["gt_flight_pct"]), abs(s["flight_pct"] - r.get("gt_ballistic_pct", 1e9)))
        return s["pos_cm"] <= 10 and s["height_cm"] <= 3 and near <= 5

    for group, members in (("feet", [c for c in rows if c not in BODY_SUPPORTED]),
                           ("hands, knees, back", [c for c in rows if c in BODY_SUPPORTED])):
        for c in members:
            r = rows[c]
            lines.append(f"| {c} | {r['gt_flight_pct']:.1f} ({r.get('gt_ballistic_pct', float('nan')):.1f}) | "
                         f"{r.get('gt_slide_mm', float('nan')):.1f} | {cell(r['recovered'])}"
                         f"{'' if r['applied'] else ' (not applied)'} | {cell(r['cleaned'])} | "
                         f"{cell(r['no_recovery'])} | {'yes' if ok(r) else 'no'} |")
        if members:
            m = {k: {q: np.mean([rows[c][k][q] for c in members]) for q in ("pos_cm", "height_cm")}
                 for k in ("recovered", "cleaned", "no_recovery")}
            fl = {k: np.mean([abs(rows[c][k]["flight_pct"] - rows[c]["gt_flight_pct"]) for c in members])
                  for k in ("recovered", "cleaned", "no_recovery")}
            lines.append(f"| **mean, {group}** ({len(members)}) | | | "
                         + " | ".join(f"{m[k]['pos_cm']:.1f} / {m[k]['height_cm']:.1f}, abs diff {fl[k]:.1f}"
                                      for k in ("recovered", "cleaned", "no_recovery"))
                         + f" | {sum(ok(rows[c]) for c in members)} of {len(members)} |")
    ground = [c for c in rows if rows[c]["gt_flight_pct"] < 3.0]
    if ground:
        lines += ["", "Ground-bound clips (ground truth flight share < 3 %): flight share after cleaning with recovery "
                  "vs ground truth: " + ", ".join(f"{c} {rows[c]['cleaned']['flight_pct']:.1f} vs "
                                                  f"{rows[c]['gt_flight_pct']:.1f}" for c in ground) + "."]
    if real:
        lines += ["", "## Real root-relative estimates (no ground truth)", "",
                  "| estimate | frames | recovery applied (evidence) | cleaned: flight %, lowest point mean / p95 cm, "
                  "root height range cm, contact share | without recovery: the same |", "|---|---:|---|---|---|"]
        for name, r in real.items():
            def rc(s):
                return (f"{s['flight_pct']:.1f}, {s['lowest_mean_cm']:.1f} / {s['lowest_p95_cm']:.1f}, "
                        f"{s['root_height_range_cm']:.1f}, {s['contact_share']:.2f} ({s['status']})")
            lines.append(f"| {name} | {r['frames']} | {'yes' if r['applied'] else 'no'} ({r['evidence']:.2f}) | "
                         f"{rc(r['cleaned'])} | {rc(r['no_recovery'])} |")
        lines += [""] + [f"- {name}, cleaned: " + "; ".join(r["cleaned"]["warnings"])
                         for name, r in real.items() if r["cleaned"]["warnings"]]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
