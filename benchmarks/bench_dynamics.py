"""The dynamics stage's targets (issue 6), measured side by side in one run on this machine.

Run: ``OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_dynamics.py`` (writes ``bench_dynamics.md``
and ``bench_dynamics.json`` beside this file; ``--quick`` uses four clips and skips the PyBullet section).

1. **Scoreboard** (:func:`motionfix.app.bench.bench`, ground-truth mode: every shipped clip at 30 fps, corrupted with
   ``motionfix.noise.corrupt`` seed 0, scored against the clean clip with contacts detected on it): the noisy input,
   the kinematic stage alone (``CleanConfig(dynamics=False)``) and kinematic + dynamics (the default), with the clean
   clips' own row. Targets: mean ``dynamics_residual_bw`` of the cleaned motion <= 0.05; kinematic metrics kept.
   The residual's contacts are the ground truth's and the scored motion's own (:mod:`motionfix.metrics`);
   ``dynamics_residual_labelled_bw`` (the ground truth's alone) is beside it.
2. **Per clip**: the stage's own status, residual with its contact schedule, flight-phase parabola error.
3. **Flight** on the clean clips with flight phases (jump, backflip, cartwheel and others) at their own frame rate:
   largest CoM distance from a ballistic parabola before and after the stage (target <= 1 cm).
4. **Speed**: the noisy walk tiled to 150, 300, 600 frames: frames/s of the kinematic stage and of kinematic +
   dynamics (target >= 200 frames/s at 300 frames; linear growth).
5. **PyBullet** (``rl.track.track``: stable-PD tracking plus a root helper wrench): mean helper force as a share of
   body weight on ground truth, noisy input, kinematic and kinematic + dynamics references.
6. **The quality gate's trade-off** (the scoreboard of 1. again with the gate of ``trajopt.clean``'s dynamics stage at
   its default, at twice its limits and off, and the default without the ballistic flight pass, beside the best
   filter, Butterworth): how much residual the gate keeps, what removing it costs in MPJPE and acceleration error
   against the ground truth (issue 5's kinematic target: beat every baseline on both at once), and what the pass
   (root translation only in flight, which the gate's root-aligned measures do not see) adds.
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np


HERE = Path(__file__).resolve().parent
FLIGHT_CLIPS = ("jump", "backflip", "cartwheel", "run", "spinkick", "dance_b")
TRACK_CLIPS = ("walk", "jump", "run")


def _kept(d) -> str:
    """What the quality gate and the IK re-fit check kept: the full correction, a scaled one, or the kinematic
    result (from the stage's warnings)."""
    if any(("kinematic result" in w or "input motion" in w) and "kept" in w for w in d.warnings):
        return "kinematic kept"
    for w in d.warnings:
        if "scaled to" in w:
            return "scaled " + w.split("scaled to ")[1].split(" ")[0]
    return "full"


def _cleaners(per_clip: list):
    import trajopt
    from motionfix.errors import SolveError

    def kinematic(m):
        r = trajopt.clean(m, trajopt.CleanConfig(dynamics=False))
        if r.status != "converged":
            raise SolveError(f"kinematic stage {r.status}", status=r.status)
        return r.motion

    def full(m):
        r = trajopt.clean(m)
        if r.status != "converged":
            raise SolveError(f"kinematic stage {r.status}", status=r.status)
        d = r.dynamics
        clip = Path(str(m.metadata.get("source", "?"))).stem.replace("humanoid3d_", "")
        per_clip.append({"clip": clip, "frames": m.n_frames, "status": d.status,
                         "residual_bw_own": d.mean_residual_share,
                         "input_residual_bw_own": d.mean_input_residual_share, "flight_error_m": d.flight_error,
                         "flight_phases": len(d.flight), "seconds": d.seconds, "kept": _kept(d)})
        return r.motion

    return {"noisy input": lambda m: m, "trajopt kinematic": kinematic, "trajopt + dynamics": full}


def scoreboard(clips):
    from motionfix.app.bench import bench

    per_clip: list = []
    result = bench(_cleaners(per_clip), clips=clips, seeds=1)
    return result, per_clip


def flight_table(names):
    import motionfix as mf
    from trajopt.dynamics import flight_phases, solve_dynamics

    rows = []
    for name in names:
        m = mf.load(f"example:{name}")
        r = solve_dynamics(m)
        before = max((f.error for f in flight_phases(m.kinematics.com, r.contacts.flight, m.dt)), default=0.0)
        rows.append({"clip": name, "fps": m.fps, "frames": m.n_frames, "flight_frames": int(r.contacts.flight.sum()),
                     "status": r.status, "before_m": before, "after_m": r.flight_error,
                     "residual_in_bw": r.mean_input_residual_share, "residual_out_bw": r.mean_residual_share,
                     "seconds": r.seconds})
    return rows


def tiled_walk(n_frames: int, seed: int = 0):
    """The shipped walk at 30 fps repeated to ``n_frames`` (root advancing one cycle per repetition), and its
    corrupted copy: ``(ground_truth, noisy)``."""
    import motionfix as mf
    from motionfix.noise import corrupt
    from motionfix.resample import resample, tile

    gt = tile(resample(mf.load("example:walk"), 30.0), n_frames)
    return gt, corrupt(gt, seed=seed)


def _cpu_times() -> np.ndarray | None:
    """The machine's CPU time counters from ``/proc/stat`` (user, nice, system, idle, iowait, irq, softirq, steal;
    clock ticks), or ``None`` where there is no such file (not Linux)."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    return np.array([float(v) for v in fields[1:9]])


def steal_share(before: np.ndarray | None, after: np.ndarray | None) -> float | None:
    """Share of the CPU time between two :func:`_cpu_times` readings that the hypervisor gave to other guests
    (``steal``: on a virtual machine, time this one wanted to run but could not); ``None`` where unknown."""
    if before is None or after is None:
        return None
    d = after - before
    return float(d[7] / d.sum()) if d.sum() > 0 else None


def speed_table(lengths=(150, 300, 600), repeats: int = 3):
    """Wall time of ``trajopt.clean`` on the tiled noisy walk, kinematic only and with the dynamics stage, the best
    of ``repeats`` runs each (this machine's speed wanders between runs; the best run is the least disturbed), and
    the share of CPU time the host stole from this virtual machine meanwhile (:func:`steal_share`)."""
    import trajopt

    rows = []
    trajopt.clean(tiled_walk(60)[1])  # warm imports and caches
    for n in lengths:
        _, noisy = tiled_walk(n)
        t_kin = t_full = np.inf
        cpu0 = _cpu_times()
        for _ in range(repeats):
            t0 = time.perf_counter()
            kin = trajopt.clean(noisy, trajopt.CleanConfig(dynamics=False))
            t_kin = min(t_kin, time.perf_counter() - t0)
            t0 = time.perf_counter()
            run = trajopt.clean(noisy)
            if time.perf_counter() - t0 < t_full:
                t_full, full = time.perf_counter() - t0, run
        rows.append({"frames": n, "kinematic_s": t_kin, "full_s": t_full, "dynamics_s": full.dynamics.seconds,
                     "kinematic_fps": n / t_kin, "full_fps": n / t_full, "status": kin.status, "repeats": repeats,
                     "dynamics_status": full.dynamics.status, "residual_bw_own": full.dynamics.mean_residual_share,
                     "steal_share": steal_share(cpu0, _cpu_times())})
    return rows


def track_table(names):
    import trajopt
    from motionfix.app.bench import load_clips
    from motionfix.noise import corrupt
    from rl.track import track

    rows = []
    for name, gt in load_clips(names):
        noisy = corrupt(gt, seed=0)
        refs = {"ground truth": gt, "noisy input": noisy,
                "trajopt kinematic": trajopt.clean(noisy, trajopt.CleanConfig(dynamics=False)).motion,
                "trajopt + dynamics": trajopt.clean(noisy).motion}
        for label, ref in refs.items():
            t = track(ref)
            rows.append({"clip": name, "reference": label, "mean_force_bw": t.mean_force_bw,
                         "mean_torque_bw_m": t.mean_torque_bw_m, "root_error_m": t.root_position_error_m})
    return rows


#: Gate settings of section 6: (label, max_pose_change m, max_accel_change m/s^2, ballistic flight pass);
#: ``None``: the stage's default.
GATES = (("default gate (15 mm, 1.8 m/s^2)", None, None, True),
         ("default gate, no ballistic flight pass", None, None, False),
         ("gate x2 (30 mm, 3.6 m/s^2)", 0.030, 3.6, True), ("no gate", float("inf"), float("inf"), True))


def gate_table(clips):
    """Section 6: per gate setting, the bench's mean MPJPE, acceleration error and residual (ground-truth contacts)
    and the stage's own residual (its schedule), with the Butterworth filter's row for the kinematic target."""
    import dataclasses

    import trajopt
    from motionfix.app.bench import bench, get_cleaner
    from trajopt.pipeline import apply_to_clean

    own: dict[str, list] = {}

    def cleaner(label, pose, accel, ballistic):
        def run(m):
            kin = trajopt.clean(m, trajopt.CleanConfig(dynamics=False))
            cfg = dataclasses.replace(kin.config.dynamics_options, ballistic=ballistic)
            if pose is not None:
                cfg = dataclasses.replace(cfg, max_pose_change=pose, max_accel_change=accel)
            out = apply_to_clean(kin, cfg)
            own.setdefault(label, []).append(out.dynamics.mean_residual_share)
            return out.motion
        return run

    table = {"butterworth": get_cleaner("butterworth")}
    table.update({gate[0]: cleaner(*gate) for gate in GATES})
    board = bench(table, clips=clips, seeds=1, reference=False)
    rows = []
    for row in board.rows:
        m = row.metrics
        rows.append({"row": row.cleaner, "mpjpe_mm": m.get("mpjpe_mm"), "accel_mm": m.get("accel_error_mm_per_frame2"),
                     "residual_bw": m.get("dynamics_residual_bw"),
                     "labelled_residual_bw": m.get("dynamics_residual_labelled_bw"),
                     "own_residual_bw": float(np.mean(own[row.cleaner])) if row.cleaner in own else None})
    return rows


def _md_table(headers, rows):
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="four clips, no PyBullet section")
    ap.add_argument("--default-allocator", action="store_true",
                    help="leave glibc's malloc thresholds as they are (the motionfix command line raises them)")
    args = ap.parse_args(argv)
    from motionfix.allocator import keep_freed_memory

    tuned = False if args.default_allocator else keep_freed_memory()
    t_start = time.perf_counter()
    clips = ["walk", "jump", "run", "kick"] if args.quick else None
    board, per_clip = scoreboard(clips)
    flights = flight_table(FLIGHT_CLIPS[:3] if args.quick else FLIGHT_CLIPS)
    speed = speed_table((150, 300) if args.quick else (150, 300, 600))
    tracks = [] if args.quick else track_table(TRACK_CLIPS)
    gates = gate_table(clips)

    lines = ["# Dynamics stage benchmark (issue 6)", "",
             f"Command: `OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_dynamics.py"
             f"{' --quick' if args.quick else ''}`; {platform.machine()}, "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
             f"total {time.perf_counter() - t_start:.0f} s. All numbers from this one run. Allocator: "
             + ("glibc's trim and mmap thresholds raised, as the `motionfix` command line does "
                "(`motionfix.allocator.keep_freed_memory`)" if tuned else "glibc's defaults") + ".", "",
             "## 1. Scoreboard (`motionfix.app.bench.bench`, ground truth and own contacts, level floor)", "",
             board.to_markdown(), ""]
    keys = ["dynamics_residual_bw", "dynamics_residual_labelled_bw", "mpjpe_mm", "accel_error_mm_per_frame2",
            "foot_skating_mm_per_frame", "penetration_mean_mm"]
    summary = [[row.cleaner] + [f"{row.metrics.get(k, float('nan')):.4g}" if row.ok else row.status for k in keys]
               + [f"{row.frames_per_s:.0f}"] for row in board.rows]
    lines += ["Selected columns:", "", _md_table(["row"] + keys + ["frames/s"], summary), ""]
    lines += ["## 2. The stage per clip (its own contact schedule after timing shifts)", "",
              _md_table(["clip", "frames", "status", "kept", "residual in (bw)", "residual out (bw)", "flight phases",
                         "parabola error (cm)", "stage s"],
                        [[r["clip"], r["frames"], r["status"], r["kept"], f"{r['input_residual_bw_own']:.3f}",
                          f"{r['residual_bw_own']:.3f}", r["flight_phases"], f"{100 * r['flight_error_m']:.2f}",
                          f"{r['seconds']:.2f}"] for r in per_clip]), ""]
    lines += ["## 3. Flight phases of the clean clips (own frame rate), CoM vs ballistic parabola", "",
              _md_table(["clip", "fps", "frames", "flight frames", "status", "before (cm)", "after (cm)",
                         "residual in (bw)", "residual out (bw)"],
                        [[r["clip"], f"{r['fps']:.0f}", r["frames"], r["flight_frames"], r["status"],
                          f"{100 * r['before_m']:.2f}", f"{100 * r['after_m']:.3f}", f"{r['residual_in_bw']:.3f}",
                          f"{r['residual_out_bw']:.3f}"] for r in flights]), ""]
    lines += ["## 4. Speed (noisy walk tiled; wall time of `trajopt.clean` in-process, best of "
              f"{speed[0]['repeats'] if speed else 0} runs; only a length's first run builds its derivative operators, "
              "about 15 ms each)", "",
              _md_table(["frames", "kinematic s", "kinematic + dynamics s", "of which dynamics s", "kinematic fps",
                         "kinematic + dynamics fps", "dynamics stage fps", "dynamics status", "residual (bw)",
                         "CPU stolen by the host"],
                        [[r["frames"], f"{r['kinematic_s']:.2f}", f"{r['full_s']:.2f}", f"{r['dynamics_s']:.2f}",
                          f"{r['kinematic_fps']:.0f}", f"{r['full_fps']:.0f}", f"{r['frames'] / r['dynamics_s']:.0f}",
                          r["dynamics_status"],
                          f"{r['residual_bw_own']:.3f}",
                          "-" if r["steal_share"] is None else f"{100 * r['steal_share']:.0f} %"] for r in speed]), ""]
    if tracks:
        lines += ["## 5. PyBullet: `rl.track.track` mean root helper force (share of body weight)", "",
                  _md_table(["clip", "reference", "helper force (bw)", "helper torque (bw m)", "root error (m)"],
                            [[r["clip"], r["reference"], f"{r['mean_force_bw']:.3f}", f"{r['mean_torque_bw_m']:.3f}",
                              f"{r['root_error_m']:.3f}"] for r in tracks]), ""]
    def num(v, fmt):
        return "-" if v is None else format(v, fmt)

    lines += ["## 6. The quality gate's trade-off (the clips of 1., contacts as there)", "",
              _md_table(["row", "MPJPE [mm]", "accel err [mm/frame^2]", "residual [bw]", "labelled residual [bw]",
                         "stage's own residual [bw]"],
                        [[r["row"], num(r["mpjpe_mm"], ".1f"), num(r["accel_mm"], ".2f"), num(r["residual_bw"], ".3f"),
                          num(r["labelled_residual_bw"], ".3f"), num(r["own_residual_bw"], ".3f")] for r in gates]),
              ""]
    text = "\n".join(lines) + "\n"
    print(text)
    from motionfix.fileio import atomic_write

    data = {"scoreboard": [{"cleaner": r.cleaner, "ok": r.ok, "metrics": r.metrics, "frames_per_s": r.frames_per_s}
                           for r in board.rows],
            "per_clip": per_clip, "flight": flights, "speed": speed, "track": tracks, "gates": gates}
    suffix = "_quick" if args.quick else ""
    atomic_write(HERE / f"bench_dynamics{suffix}.md", text)
    atomic_write(HERE / f"bench_dynamics{suffix}.json", json.dumps(data, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
