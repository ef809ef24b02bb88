"""Throughput of ``motionfix batch``: local engine with 1 and 2 workers, and Ray (local cluster of 2 workers), side by
side in one run on the same clips, and whether the three give the same output bytes (issue 9).

Run from the repository root::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_batch.py --clips 200 --frames 300 \\
        --cleaner motionfix.baselines:savgol --name savgol
    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_batch.py --clips 24 --frames 300 --name trajopt

Engines: ``local1``/``local2`` (process pool of 1/2 workers), ``ray2`` (Ray, a local cluster of 2 CPUs started by
the run and counted in its time), ``ray2up`` (the same cluster started before the clock starts, as when joining a
running cluster with ``--ray-address``).

Clips: the shipped walk, run and jump clips tiled (looped, root advanced each cycle) to ``--frames`` frames at their
own frame rate and corrupted by :func:`motionfix.noise.corrupt` with one seed per clip. One clip is cleaned in the
benchmark's own process first (trajopt compiles and caches its stage library on first use). Wall time per engine
includes starting its workers (and, for Ray, its local cluster). Appends ``benchmarks/bench_batch.md`` and writes
``benchmarks/bench_batch_<name>.json``.

The machine is shared: ``os.getloadavg()`` before and after each engine is printed; other processes' load lowers the
2-worker speed-up (2 cores), so compare the ratios of one run only. The packages are copied to a temporary directory
first and every engine runs that copy (others edit the working tree during a run).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SOURCES = ("walk", "run", "jump")


def tile(motion, frames: int):
    """``motion`` (a looping clip) repeated to ``frames`` frames; the root advances by one cycle's horizontal
    displacement per repetition (the last frame of a DeepMimic loop repeats the first pose one cycle on)."""
    from motionfix.conventions import HORIZONTAL_AXES

    n = motion.n_frames - 1
    reps = -(-frames // n)
    idx = np.concatenate([np.arange(n)] * reps)[:frames]
    cycle = np.repeat(np.arange(reps), n)[:frames]
    step = np.zeros(3)
    h = list(HORIZONTAL_AXES)
    step[h] = motion.root_position[n, h] - motion.root_position[0, h]
    return motion.replace(root_position=motion.root_position[idx] + cycle[:, None] * step,
                          root_rotation=motion.root_rotation[idx],
                          joint_rotations={k: v[idx] for k, v in motion.joint_rotations.items()},
                          confidence=motion.confidence[idx], loop="none", observations=None)


def make_inputs(d: Path, clips: int, frames: int) -> list[Path]:
    import motionfix as mf
    from motionfix.noise import corrupt

    base = {name: tile(mf.load(mf.example_path(name)), frames) for name in SOURCES}
    paths = []
    for i in range(clips):
        name = SOURCES[i % len(SOURCES)]
        p = d / f"{name}_{i:04d}.txt"
        mf.save(corrupt(base[name], seed=i), p)
        paths.append(p)
    return paths


def same_outputs(a, b) -> tuple[int, int]:
    """(files compared, files that differ) between two batch results."""
    n = diff = 0
    for ra, rb in zip(a.records, b.records):
        for kind, name in ra["files"].items():
            n += 1
            if (a.out_dir / name).read_bytes() != (b.out_dir / name).read_bytes():
                diff += 1
        if ra["status"] != rb["status"]:
            diff += 1
    return n, diff


def warm_up(cleaner: str, path: Path) -> None:
    """Clean one clip in this process first: trajopt compiles its stage library once per machine (cached on disk),
    which must not be charged to whichever engine happens to run first."""
    import importlib

    import motionfix as mf

    module, _, name = cleaner.partition(":")
    t0 = time.perf_counter()
    getattr(importlib.import_module(module), name)(mf.load(path))
    print(f"warm-up: one clip in {time.perf_counter() - t0:.1f} s", flush=True)


def run_engine(label: str, inputs, out: Path, args):
    """Clean ``inputs`` into ``out`` with the engine ``label``; returns (result, wall s, load before, load after)."""
    from motionfix.app.batch import clean_many

    engine, workers = ("ray", 2) if label.startswith("ray2") else ("local", int(label.removeprefix("local")))
    ray = None
    if label == "ray2up":  # a cluster that is already running (as with --ray-address): its start is not timed
        import ray

        from motionfix.app.batch.engines import THREAD_ENV

        os.environ.update(THREAD_ENV)
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="warning")
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    res = clean_many(inputs, out, engine=engine, workers=workers, cleaner=args.cleaner, time_limit=args.time_limit,
                     show_progress=False, index=False)
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    if ray is not None:
        ray.shutdown()
    return res, wall, load0, load1


#: Packages copied into the snapshot every engine runs (the working tree may change during a long run).
PACKAGES = ("motionfix", "trajopt", "data_formats", "rl")
SNAPSHOT_ENV = "MOTIONFIX_BENCH_SNAPSHOT"


def run_on_snapshot(argv) -> int:
    """Copy the packages to a temporary directory and rerun this script with them first on ``PYTHONPATH``, so that
    all engines (workers and Ray's included) run the same code even if the working tree changes meanwhile."""
    import subprocess

    root = HERE.parent
    snap = Path(tempfile.mkdtemp(prefix="bench-batch-code-"))
    try:
        for pkg in PACKAGES:
            if (root / pkg).is_dir():
                shutil.copytree(root / pkg, snap / pkg, ignore=shutil.ignore_patterns("__pycache__"))
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", *PACKAGES],
                               capture_output=True, text=True).stdout.strip()
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(snap)] + [p for p in [os.environ.get("PYTHONPATH")]
                                                                         if p]),
                   **{SNAPSHOT_ENV: f"{head}{' + uncommitted changes' if dirty else ''}"})
        return subprocess.run([sys.executable, str(Path(__file__).resolve()), *argv], env=env).returncode
    finally:
        shutil.rmtree(snap, ignore_errors=True)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if SNAPSHOT_ENV not in os.environ:
        return run_on_snapshot(argv)
    import motionfix

    print(f"code: {Path(motionfix.__file__).parent} (commit {os.environ[SNAPSHOT_ENV]})", flush=True)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clips", type=int, default=200)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--cleaner", default="trajopt:clean")
    ap.add_argument("--name", default="trajopt", help="label of this run in the outputs")
    ap.add_argument("--engines", default="local1,local2,ray2,ray2up",
                    help="comma-separated: local1, local2, ray2 (local cluster started by the run, timed), ray2up "
                         "(local cluster started before timing, as a running cluster)")
    ap.add_argument("--time-limit", type=float, default=900.0)
    ap.add_argument("--repeat", type=int, default=1, help="passes over the engines (alternating order)")
    args = ap.parse_args(argv)

    work = Path(tempfile.mkdtemp(prefix="bench-batch-"))
    os.chdir(work)  # nothing resolves to the working tree through the current directory (Ray workers inherit it)
    try:
        (work / "in").mkdir()
        inputs = make_inputs(work / "in", args.clips, args.frames)
        warm_up(args.cleaner, inputs[0])
        labels = args.engines.split(",")
        rows = []
        first = {}  # engine -> its first result, for the byte comparison
        for rep in range(args.repeat):
            order = labels if rep % 2 == 0 else labels[::-1]  # alternate, so that drifting load favours none
            for label in order:
                res, wall, load0, load1 = run_engine(label, inputs, work / f"{label}-{rep}", args)
                if rep == 0:
                    first[label] = res  # outputs kept for the byte comparison
                rows.append({"engine": label, "pass": rep, "clips": len(res.ran), "ok": len(res.ok),
                             "failed": len(res.failed), "wall_s": round(wall, 2),
                             "clips_per_s": round(len(res.ran) / wall, 4),
                             "median_clip_s": round(float(np.median([r["seconds"] for r in res.records])), 3),
                             "median_clip_cpu_s": round(float(np.median([r["cpu_seconds"]
                                                                         for r in res.records])), 3),
                             "load_before": round(load0, 2), "load_after": round(load1, 2),
                             "reasons": sorted({str(r["reason"]) for r in res.failed})})
                print(f"pass {rep} {label}: {len(res.ran)} clips in {wall:.1f} s = {len(res.ran) / wall:.3f} clips/s "
                      f"(ok {len(res.ok)}, failed {len(res.failed)}; load {load0:.1f} -> {load1:.1f})", flush=True)
                if rep:
                    shutil.rmtree(work / f"{label}-{rep}", ignore_errors=True)
        for r in rows:  # every engine's first pass against the local engine's (2 workers) first pass
            n, diff = same_outputs(first["local2"], first[r["engine"]]) if "local2" in first else (0, 0)
            r.update(files_compared_with_local2=n, files_differing=diff)
        best = {lab: max(r["clips_per_s"] for r in rows if r["engine"] == lab) for lab in labels}
        ratios = {}
        if "local1" in best and "local2" in best:
            ratios["local2_over_local1"] = round(best["local2"] / best["local1"], 3)
        for label in ("ray2", "ray2up"):
            if "local2" in best and label in best:
                ratios[f"{label}_over_local2"] = round(best[label] / best["local2"], 3)
        doc = {"name": args.name, "code": os.environ[SNAPSHOT_ENV], "clips": args.clips, "frames": args.frames,
               "cleaner": args.cleaner,
               "cpus": os.cpu_count(), "python": platform.python_version(),
               "date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "runs": rows, "ratios": ratios}
        (HERE / f"bench_batch_{args.name}.json").write_text(json.dumps(doc, indent=2) + "\n")
        lines = [f"\n## {args.name}: {args.clips} clips x {args.frames} frames, cleaner `{args.cleaner}` "
                 f"({doc['date']}, {doc['cpus']} CPUs, {args.repeat} passes, code {doc['code']})\n",
                 "| pass | engine | clips | ok | failed | wall s | clips/s | median s/clip (CPU s) "
                 "| load before -> after | files differing from local2 |", "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['pass']} | {r['engine']} | {r['clips']} | {r['ok']} | {r['failed']} | {r['wall_s']} "
                         f"| {r['clips_per_s']} | {r['median_clip_s']} ({r['median_clip_cpu_s']}) "
                         f"| {r['load_before']} -> {r['load_after']} "
                         f"| {r['files_differing']} of {r['files_compared_with_local2']} |")
        lines.append("")
        for k, v in ratios.items():
            lines.append(f"- {k.replace('_over_', ' / ')} throughput (best pass of each): **{v}**")
        text = "\n".join(lines) + "\n"
        print(text)
        md = HERE / "bench_batch.md"
        if not md.exists():
            md.write_text("# motionfix batch throughput (benchmarks/bench_batch.py)\n\nEach section is one run; "
                          "engines measured side by side on the same clips. Load = 1-minute load average of the "
                          "shared 2-core machine.\n")
        with open(md, "a") as f:
            f.write(text)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
