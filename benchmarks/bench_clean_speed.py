"""Speed of ``trajopt.clean``: throughput at 300 frames (load to save, in-process), scaling with clip length, peak
memory, the solver comparison (IPOPT + MUMPS on the same problem) and window sizes.

Run: ``OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_clean_speed.py [--quick]`` (writes
``benchmarks/bench_clean_speed.md`` and ``.json`` beside this file). Against older code:
``... bench_clean_speed.py --against REV [--rounds N]`` checks REV out into a temporary git worktree and times the
300-frame throughput (kinematic and default) of both checkouts in fresh processes, alternating which goes first in
each round, on the same input file; it writes ``bench_clean_speed_against.{md,json}`` (the ratio of the medians).
Inputs: the shipped walk resampled to 30 fps, repeated to length (the root advancing one cycle per repetition), then
corrupted with ``motionfix.noise.corrupt`` (seed 0), so the noise is not periodic. Every number comes from this one
run on this machine; ratios compare numbers measured side by side.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def tiled_walk(n_frames: int, seed: int = 0):
    """The shipped walk at 30 fps repeated to ``n_frames`` (root advancing one cycle per repetition), and its
    corrupted copy: ``(ground_truth, noisy)``."""
    import motionfix as mf
    from motionfix.noise import corrupt
    from motionfix.resample import resample, tile

    gt = tile(resample(mf.load("example:walk"), 30.0), n_frames)
    return gt, corrupt(gt, seed=seed)


def load_clean_save(path: Path, out: Path, config=None):
    """The timed unit: ``motionfix.load`` -> ``trajopt.clean`` -> ``motionfix.save``. Returns (seconds, result)."""
    import motionfix as mf
    import trajopt

    t0 = time.perf_counter()
    motion = mf.load(path)
    result = trajopt.clean(motion, config or trajopt.CleanConfig())
    mf.save(result.motion, out)
    return time.perf_counter() - t0, result


def _input_file(tmp: Path, n_frames: int) -> Path:
    import motionfix as mf

    p = tmp / f"walk_{n_frames}.txt"
    if not p.exists():
        mf.save(tiled_walk(n_frames)[1], p)
    return p


def kinematic():
    """The kinematic stage alone (the dynamics stage, :mod:`trajopt.dynamics`, is timed separately)."""
    import trajopt

    return trajopt.CleanConfig(dynamics=False)


def throughput(tmp: Path, n_frames: int = 300, repeats: int = 5, config=None) -> dict:
    path = _input_file(tmp, n_frames)
    load_clean_save(path, tmp / "warmup.txt", config)  # imports, CasADi stage build / compiled-library load
    times, statuses, iters = [], [], []
    for k in range(repeats):
        s, r = load_clean_save(path, tmp / f"out_{k}.txt", config)
        times.append(s)
        statuses.append(r.status)
        iters.append(r.stats.iterations)
    best = float(np.median(times))
    return {"frames": n_frames, "seconds_median": best, "seconds": times, "frames_per_s": n_frames / best,
            "status": statuses, "iterations": iters}


def scaling(tmp: Path, sizes=(300, 1000, 3000, 9000)) -> dict:
    rows = []
    for n in sizes:
        s, r = load_clean_save(_input_file(tmp, n), tmp / f"scale_{n}.txt", kinematic())
        rows.append({"frames": n, "seconds": s, "frames_per_s": n / s, "status": r.status,
                     "iterations": r.stats.iterations, "windows": r.stats.windows})
    x = np.log([r["frames"] for r in rows])
    y = np.log([r["seconds"] for r in rows])
    slope = float(np.polyfit(x, y, 1)[0])
    return {"rows": rows, "fitted_exponent": slope}


def peak_memory(tmp: Path, n_frames: int = 18000) -> dict:
    """Peak resident memory (``ru_maxrss``, native allocations included) of a fresh process that cleans
    ``n_frames`` frames, and of one that only imports and loads (the baseline)."""
    path = _input_file(tmp, n_frames)
    out = {}
    for mode in ("load", "clean"):
        proc = subprocess.run([sys.executable, str(Path(__file__)), "--memory-child", mode, str(path),
                               str(tmp / "mem_out.txt")], capture_output=True, text=True, check=True,
                              env={**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
        out[mode] = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"frames": n_frames, "peak_rss_mb_clean": out["clean"]["peak_mb"],
            "peak_rss_mb_load_only": out["load"]["peak_mb"], "seconds": out["clean"]["seconds"],
            "status": out["clean"]["status"]}


def _memory_child(mode: str, path: str, out: str) -> None:
    import motionfix as mf

    t0 = time.perf_counter()
    status = "-"
    if mode == "clean":
        import trajopt

        r = trajopt.clean(mf.load(path), trajopt.CleanConfig(dynamics=False))
        mf.save(r.motion, out)
        status = r.status
    else:
        mf.load(path)
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"peak_mb": peak_kb / 1024.0, "seconds": time.perf_counter() - t0, "status": status}))


def _throughput_child(checkout: str, mode: str, path: str, repeats: str) -> None:
    """One side of ``--against``: the 300-frame throughput with the ``motionfix`` / ``trajopt`` of ``checkout``."""
    sys.path.insert(0, checkout)
    import trajopt

    if not Path(trajopt.__file__).resolve().is_relative_to(Path(checkout).resolve()):
        raise RuntimeError(f"imported {trajopt.__file__}, not the checkout {checkout}")
    config = trajopt.CleanConfig(dynamics=False) if mode == "kinematic" else trajopt.CleanConfig()
    with tempfile.TemporaryDirectory() as d:
        load_clean_save(Path(path), Path(d, "warmup.txt"), config)
        runs = [load_clean_save(Path(path), Path(d, f"out_{k}.txt"), config) for k in range(int(repeats))]
    print(json.dumps({"seconds": [s for s, _ in runs], "status": [r.status for _, r in runs]}))


def against(rev: str, rounds: int, n_frames: int = 300, repeats: int = 3) -> dict:
    """This checkout and git revision ``rev`` side by side: per mode (kinematic, default), the median load-clean-save
    time of each over ``rounds`` rounds of fresh processes (each: a warm-up, then ``repeats`` timed runs), the order
    alternating per round; ``ratio`` is this checkout's median over ``rev``'s (above 1: slower now)."""
    repo = HERE.parent
    sha, head = subprocess.run(["git", "rev-parse", rev, "HEAD"], cwd=repo, capture_output=True, text=True,
                               check=True).stdout.split()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        old = tmp / "old"
        subprocess.run(["git", "worktree", "add", "--detach", str(old), sha], cwd=repo, check=True,
                       capture_output=True)
        try:
            path = _input_file(tmp, n_frames)
            sides = {"new": str(repo), "old": str(old)}
            times = {m: {k: [] for k in sides} for m in ("kinematic", "default")}
            status = {m: {k: [] for k in sides} for m in times}
            for r in range(rounds):
                for mode in times:
                    for side in (("old", "new") if r % 2 == 0 else ("new", "old")):
                        proc = subprocess.run([sys.executable, str(Path(__file__)), "--throughput-child", sides[side],
                                               mode, str(path), str(repeats)], capture_output=True, text=True,
                                              check=True, env=env, cwd=tmp)
                        out = json.loads(proc.stdout.strip().splitlines()[-1])
                        times[mode][side] += out["seconds"]
                        status[mode][side] += out["status"]
                        print(f"round {r} {mode} {side}: {np.median(out['seconds']):.3f} s", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=repo, capture_output=True)
    res = {"old": sha, "new": head, "rounds": rounds, "repeats": repeats, "frames": n_frames, "modes": {},
           "load_average_1min_start_end": [load0, os.getloadavg()[0]], "cores": os.cpu_count()}
    for mode in times:
        med = {k: float(np.median(v)) for k, v in times[mode].items()}
        res["modes"][mode] = {"seconds": times[mode], "status": status[mode], "median_s": med,
                              "frames_per_s": {k: n_frames / v for k, v in med.items()},
                              "ratio": med["new"] / med["old"]}
    return res


def render_against(res: dict) -> str:
    load0, load1 = res["load_average_1min_start_end"]
    lines = ["# trajopt.clean speed against older code (`bench_clean_speed.py --against`)", "",
             f"This checkout (`{res['new'][:10]}`, plus any uncommitted change) and `{res['old'][:10]}`, side by side "
             f"on one {res['frames']}-frame input (load -> clean -> save), {res['rounds']} rounds of fresh processes "
             f"alternating which goes first, each a warm-up and {res['repeats']} timed runs. Target (issue 26): the "
             f"new time at most 1.2x the old. Machine: {res['cores']} cores, 1-minute load average {load0:.1f} at the "
             f"start and {load1:.1f} at the end (other work on the machine slows both sides alike).", "",
             "| config | old s (median) | new s (median) | old frames/s | new frames/s | new / old time | statuses |",
             "|---|---:|---:|---:|---:|---:|---|"]
    for mode, m in res["modes"].items():
        st = sorted(set(m["status"]["old"] + m["status"]["new"]))
        lines.append(f"| {mode} | {m['median_s']['old']:.3f} | {m['median_s']['new']:.3f} | "
                     f"{m['frames_per_s']['old']:.0f} | {m['frames_per_s']['new']:.0f} | **{m['ratio']:.2f}** | "
                     f"{', '.join(st)} |")
    return "\n".join(lines) + "\n"


def ipopt_versus_lm(n_frames: int = 60) -> dict:
    """The same problem (plain least squares: Huber off) solved by this package's Levenberg-Marquardt and by IPOPT
    (MUMPS, exact Hessian) through CasADi: objective, constraint violations and time."""
    import casadi as ca

    import trajopt
    from motionfix.contacts import detect_contacts, estimate_ground
    from trajopt.problem import build_problem
    from trajopt.solver import SolverOptions, solve
    from trajopt import symbolic

    _, noisy = tiled_walk(n_frames)
    config = trajopt.CleanConfig(huber=1e6, dynamics=False)
    ground, _ = estimate_ground(noisy)
    contacts = detect_contacts(noisy, ground)
    problem = build_problem(noisy, config, contacts, ground)
    t0 = time.perf_counter()
    rep = solve(problem, SolverOptions(max_iterations=200))
    lm_s = time.perf_counter() - t0

    os.environ["MOTIONFIX_NO_COMPILE"] = "1"
    try:
        sx = symbolic.stage_function.__wrapped__(noisy.skeleton, False)
    finally:
        del os.environ["MOTIONFIX_NO_COMPILE"]
    t, n = problem.n_frames, problem.variables.size
    x = ca.MX.sym("x", n, t)
    feats = sx.values.map(t)(x, ca.DM(problem.poses.T), ca.DM(np.repeat(problem.globals[:, None], t, 1)))
    obj = 0
    g, lbg, ubg = [], [], []
    for term in problem.terms:
        k = len(term.stencil)
        n_out = t - k + 1
        v = sum(c * feats[term.rows.tolist(), a:a + n_out] for a, c in enumerate(term.stencil)) - ca.DM(term.target.T)
        if term.kind == "cost":
            obj += ca.sum1(ca.sum2(ca.DM(term.weight.T) * v ** 2))
            continue
        idx = np.flatnonzero(term.weight.T.reshape(-1, order="F") > 0)
        if idx.size == 0:
            continue
        g.append(ca.vec(v)[idx.tolist()])
        lbg += [0.0] * idx.size
        ubg += [0.0 if term.kind == "equality" else np.inf] * idx.size
    nlp = {"x": ca.vec(x), "f": obj, "g": ca.vertcat(*g)}
    t_build = time.perf_counter()
    solver = ca.nlpsol("ipopt", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": 300,
                                               "ipopt.linear_solver": "mumps", "ipopt.tol": 1e-8})
    build_s = time.perf_counter() - t_build
    t0 = time.perf_counter()
    sol = solver(x0=np.zeros(n * t), lbg=lbg, ubg=ubg)
    ipopt_s = time.perf_counter() - t0
    stats = solver.stats()
    x_ip = np.asarray(sol["x"]).reshape(t, n)
    gv = np.asarray(sol["g"]).ravel()
    lb, ub = np.array(lbg), np.array(ubg)
    viol = float(np.max(np.maximum(lb - gv, 0) + np.maximum(gv - ub, 0))) if gv.size else 0.0

    def cost_of(xv):
        f = symbolic.evaluate_stages(problem.stage, xv, problem.poses, problem.globals, jacobian=False)
        from trajopt.solver import _term_cost, _term_values

        return sum(_term_cost(tm, _term_values(tm, f)) for tm in problem.terms if tm.kind == "cost")

    return {"frames": t, "variables": t * n,
            "lm": {"seconds": lm_s, "iterations": rep.iterations, "status": rep.status, "cost": cost_of(rep.x),
                   "max_violation": max(rep.violations.values(), default=0.0)},
            "ipopt": {"seconds": ipopt_s, "build_seconds": build_s, "iterations": int(stats["iter_count"]),
                      "status": stats["return_status"], "cost": cost_of(x_ip), "max_violation": viol},
            "speedup_ipopt_over_lm": ipopt_s / lm_s}


def window_sizes(tmp: Path, n_frames: int = 3000, sizes=(150, 300, 600, 1200)) -> list[dict]:
    import trajopt

    rows = []
    for w in sizes:
        s, r = load_clean_save(_input_file(tmp, n_frames), tmp / f"win_{w}.txt",
                               trajopt.CleanConfig(window=w, overlap=min(30, w // 4), dynamics=False))
        rows.append({"window": w, "seconds": s, "frames_per_s": n_frames / s, "status": r.status,
                     "iterations": r.stats.iterations, "windows": r.stats.windows})
    return rows


def render(res: dict) -> str:
    lines = ["# trajopt.clean speed (this 2-core machine, one run; see bench_clean_speed.py)", ""]
    for key, label, target in (("throughput", "kinematic stage (`dynamics=False`)", "500 (issue 5)"),
                               ("throughput_with_dynamics", "default config (kinematic + dynamics stage)",
                                "200 (issue 6)")):
        tp = res[key]
        lines += [f"Throughput, {label}, {tp['frames']}-frame clip, load -> clean -> save in-process (median of "
                  f"{len(tp['seconds'])}, after a warm-up): **{tp['frames_per_s']:.0f} frames/s** "
                  f"({tp['seconds_median']:.3f} s; status {', '.join(tp['status'])}; iterations {tp['iterations']}). "
                  f"Target: >= {target} frames/s.", ""]
    lines += ["Scaling, peak memory, solver comparison and window sizes below: kinematic stage.", ""]
    sc = res["scaling"]
    lines += ["| frames | seconds | frames/s | windows | iterations | status |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['frames']} | {r['seconds']:.2f} | {r['frames_per_s']:.0f} | {r['windows']} | {r['iterations']} | "
              f"{r['status']} |" for r in sc["rows"]]
    lines += ["", f"Fitted exponent of time vs frames: **{sc['fitted_exponent']:.3f}** (target <= 1.1).", ""]
    if "memory" in res:
        mem = res["memory"]
        lines += [f"Peak resident memory cleaning {mem['frames']} frames in a fresh process: "
                  f"**{mem['peak_rss_mb_clean']:.0f} MB** (load only: {mem['peak_rss_mb_load_only']:.0f} MB; "
                  f"{mem['seconds']:.1f} s, status {mem['status']}). Target: <= 2048 MB.", ""]
    if "solvers" in res:
        s = res["solvers"]
        lines += [f"Solver comparison on one {s['frames']}-frame problem ({s['variables']} variables, plain least "
                  "squares, same terms and constraints):", "",
                  "| solver | seconds | iterations | status | cost | max constraint violation |",
                  "|---|---|---|---|---|---|"]
        for k in ("lm", "ipopt"):
            r = s[k]
            extra = f" (+{r['build_seconds']:.1f} s to build)" if "build_seconds" in r else ""
            lines.append(f"| {k} | {r['seconds']:.2f}{extra} | {r['iterations']} | {r['status']} | {r['cost']:.6g} | "
                         f"{r['max_violation']:.2g} |")
        lines += ["", f"IPOPT / LM time ratio: **{s['speedup_ipopt_over_lm']:.1f}x**.", ""]
    if "windows" in res:
        lines += ["Window size at 3000 frames:", "", "| window | seconds | frames/s | windows | iterations | status |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {r['window']} | {r['seconds']:.2f} | {r['frames_per_s']:.0f} | {r['windows']} | "
                  f"{r['iterations']} | {r['status']} |" for r in res["windows"]]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--memory-child", nargs=3, metavar=("MODE", "IN", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--throughput-child", nargs=4, metavar=("CHECKOUT", "MODE", "IN", "REPEATS"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--against", metavar="REV", default=None,
                    help="time this checkout and git revision REV side by side (300 frames, kinematic and default)")
    ap.add_argument("--rounds", type=int, default=4, help="--against: rounds of fresh processes (default 4)")
    ap.add_argument("--quick", action="store_true", help="throughput and scaling to 3000 frames only")
    ap.add_argument("--out", default=str(HERE / "bench_clean_speed"), help="output path without extension")
    args = ap.parse_args(argv)
    if args.memory_child:
        _memory_child(*args.memory_child)
        return 0
    if args.throughput_child:
        _throughput_child(*args.throughput_child)
        return 0
    from motionfix.fileio import atomic_write  # not before the children: each imports the code it is to time

    if args.against:
        if args.rounds < 1:
            ap.error(f"--rounds must be >= 1, got {args.rounds}")
        res = against(args.against, args.rounds)
        text = render_against(res)
        atomic_write(Path(args.out + "_against.md"), text)
        atomic_write(Path(args.out + "_against.json"), json.dumps(res, indent=2) + "\n")
        print(text)
        return 0
    res = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        res["throughput"] = throughput(tmp, config=kinematic())
        print(json.dumps(res["throughput"]), flush=True)
        res["throughput_with_dynamics"] = throughput(tmp)
        print(json.dumps(res["throughput_with_dynamics"]), flush=True)
        res["scaling"] = scaling(tmp, (300, 1000, 3000) if args.quick else (300, 1000, 3000, 9000))
        print(json.dumps(res["scaling"]), flush=True)
        if not args.quick:
            res["memory"] = peak_memory(tmp)
            print(json.dumps(res["memory"]), flush=True)
            res["solvers"] = ipopt_versus_lm()
            print(json.dumps(res["solvers"]), flush=True)
            res["windows"] = window_sizes(tmp)
            print(json.dumps(res["windows"]), flush=True)
    text = render(res)
    atomic_write(Path(args.out + ".md"), text)
    atomic_write(Path(args.out + ".json"), json.dumps(res, indent=2) + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
