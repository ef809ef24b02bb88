"""Learning benchmark: does a cleaned reference learn faster than the noisy estimate it came from?

Three 10 s walk references on the DeepMimic humanoid, built in this script from the shipped walk clip:

* ``mocap``: the shipped (motion-capture) walk, repeated to 10 s;
* ``noisy``: ``motionfix.noise.corrupt(mocap, seed=0)``, the calibrated monocular-estimate noise, lifted so that its
  first frame is not below the ground (the environment rejects references that start more than 5 cm under it);
* ``cleaned``: ``trajopt.clean(noisy).motion``.

Each is imitated by PPO (``rl.imitate``) with the same environment and learner settings (``motionfix imitate``'s
defaults: :meth:`rl.config.PPOConfig.imitation`, reference joint velocities as PD targets) and the same sample budget;
the learning curves (mean episode return and length per update), a deterministic evaluation from frame 0 and the
helper force that ``rl.track`` needs are written beside this script as ``rl_learning.{md,json,csv,png}``.

Run: ``python benchmarks/bench_rl_learning.py --steps 250000 --variants cleaned,noisy,mocap``.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import motionfix as mf  # noqa: E402
from motionfix.fileio import atomic_write  # noqa: E402
from rl.config import EnvConfig, PPOConfig, TrackConfig, to_dict  # noqa: E402
from rl.imitate import evaluate, imitate  # noqa: E402
from rl.ppo import LOG_FIELDS, TrainResult, plot_learning_curve  # noqa: E402
from rl.reference import _tile_cycles  # noqa: E402
from rl.track import track  # noqa: E402


def references(seconds: float = 10.0) -> dict[str, mf.Motion]:
    """The three references (module docstring)."""
    import trajopt
    from motionfix.noise import corrupt

    walk = mf.load("example:walk")
    cycles = int(np.ceil(seconds / walk.duration))
    mocap = _tile_cycles(walk, cycles).with_note("assumptions", f"walk repeated {cycles} times")
    noisy = corrupt(mocap, seed=0)
    low = float(noisy.kinematics.lowest_points[0].min())
    if low < 0:
        noisy = noisy.translated([0.0, -low, 0.0]).with_note("assumptions", f"lifted by {-low:.3f} m")
    result = trajopt.clean(noisy)
    if result.status != "converged":
        raise RuntimeError(f"trajopt.clean did not converge on the noisy walk: {result.status}")
    return {"mocap": mocap, "noisy": noisy, "cleaned": result.motion}


def running_mean(rows: list[dict], key: str, window: int = 5) -> np.ndarray:
    """(updates,) mean of ``key`` over the last ``window`` updates up to each one (updates without episodes skipped)."""
    v = np.array([np.nan if r[key] is None else r[key] for r in rows], dtype=float)
    return np.array([np.nanmean(v[max(0, i - window + 1):i + 1]) if np.isfinite(v[max(0, i - window + 1):i + 1]).any()
                     else np.nan for i in range(len(v))])


def compare(cleaned_rows: list[dict], noisy_rows: list[dict], cleaned: dict, noisy: dict) -> str:
    """The equal-budget reading, computed: cleaned vs noisy return and episode length, at the end and along the way."""
    n = min(len(cleaned_rows), len(noisy_rows))
    parts = []
    for key, unit, label in (("mean_return", "", "return"), ("mean_length_s", " s", "episode length")):
        c, z = running_mean(cleaned_rows[:n], key), running_mean(noisy_rows[:n], key)
        ok = np.isfinite(c) & np.isfinite(z)
        share = float(np.mean(c[ok] > z[ok])) if ok.any() else float("nan")
        parts.append(f"{label} {c[-1]:.2f}{unit} vs {z[-1]:.2f}{unit} over the last 5 updates, and the cleaned "
                     f"run's 5-update running mean above the noisy run's at {share:.0%} of the {n} updates")
    force = (f"`rl.track` needs {cleaned['track_mean_force_bw']:.2f} x body weight of helper force on the cleaned "
             f"reference, {noisy['track_mean_force_bw']:.2f} on the noisy one")
    return "Cleaned vs noisy at the same sample budget: " + "; ".join(parts) + "; " + force + "."


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000, help="environment steps per reference")
    ap.add_argument("--variants", default="noisy,cleaned,mocap")
    ap.add_argument("--envs", type=int, default=2)
    ap.add_argument("--work", default="/tmp/motionfix_rl_learning", help="run folders (not committed)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reuse", action="store_true",
                    help="reuse finished run folders in --work (same steps) instead of training again; the "
                         "evaluation and track columns are recomputed")
    args = ap.parse_args(argv)
    names = [v for v in args.variants.split(",") if v]
    refs = references() if not args.reuse or any(
        not (Path(args.work) / n / "reference.txt").exists() for n in names) else {}
    env_cfg = EnvConfig(episode_seconds=10.0, velocity_targets=True)
    ppo_cfg = PPOConfig.imitation(total_steps=args.steps, num_envs=args.envs, seed=args.seed, checkpoint_every=5,
                                  minibatches=args.envs * 8)
    work = Path(args.work)
    results, curves = {}, {}
    for name in names:
        t = time.perf_counter()
        log = work / name / "log.json"
        if args.reuse and log.exists() and json.loads(log.read_text())["rows"][-1]["global_step"] >= \
                ppo_cfg.num_updates * ppo_cfg.batch_size:
            rows = json.loads(log.read_text())["rows"]
            res = TrainResult(work / name, rows[-1]["global_step"], len(rows), rows[-1]["seconds"], tuple(rows))
            train_s = rows[-1]["seconds"]
        else:
            refs = refs or references()
            res = imitate(refs[name], work / name, env_cfg, ppo_cfg)
            train_s = time.perf_counter() - t
        ev = evaluate(work / name, episodes=3, deterministic=True)
        # the reference the policy was trained on (the run folder's copy: trajopt may have changed since)
        tr = track(mf.load(work / name / "reference.txt"), TrackConfig(seconds=4.0))
        last = [r for r in res.rows[-5:] if r["episodes"] and r["mean_return"] is not None]
        results[name] = {
            "steps": res.global_step, "train_seconds": round(train_s, 1),
            "final_mean_return_last5": float(np.mean([r["mean_return"] for r in last])) if last else None,
            "final_mean_episode_s_last5": float(np.mean([r["mean_length_s"] for r in last])) if last else None,
            "eval_mean_episode_s": ev.mean_episode_seconds, "eval_falls": ev.falls, "eval_episodes": len(ev.returns),
            "eval_mean_return": float(np.mean(ev.returns)), **{f"eval_{k}": v for k, v in ev.terms.items()},
            "track_mean_force_bw": tr.mean_force_bw, "track_reward": tr.reward["total"],
        }
        curves[name] = list(res.rows)
        print(name, json.dumps(results[name]), flush=True)
    out = {"steps_per_reference": args.steps, "envs": args.envs, "seed": args.seed,
           "env": to_dict(env_cfg), "ppo": to_dict(ppo_cfg),
           "machine": f"{os.cpu_count()} cores shared with other engineers' jobs", "results": results}
    atomic_write(HERE / "rl_learning.json", json.dumps(out, indent=2) + "\n")
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["variant", *LOG_FIELDS], extrasaction="ignore")
    w.writeheader()
    for name, rows in curves.items():
        for r in rows:
            w.writerow({"variant": name, **r})
    atomic_write(HERE / "rl_learning.csv", buf.getvalue())
    plot_learning_curve([], HERE / "rl_learning.png", title=f"PPO on the 10 s walk, {args.steps} steps each",
                        labels=curves)
    md = ["# Learning: cleaned vs noisy reference (equal sample budgets)", "",
          f"`python benchmarks/bench_rl_learning.py --steps {args.steps} --variants "
          f"{args.variants}` ({args.envs} environments in rollout worker processes, {os.cpu_count()} cores; "
          "`PPOConfig.imitation()`, reference velocities as PD targets; "
          "`--reuse` re-evaluates finished runs without training again). "
          "Curves: `rl_learning.png`, rows: `rl_learning.csv`.", "",
          "| reference | steps | train s | return (last 5 updates) | episode s (last 5) | eval episode s (frame 0, "
          "deterministic) | eval falls | eval pose reward | track helper force (x body weight) |",
          "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in results.items():
        fmt = lambda v, f: "n/a" if v is None else format(v, f)  # noqa: E731
        md.append(f"| {name} | {r['steps']} | {r['train_seconds']:.0f} | {fmt(r['final_mean_return_last5'], '.2f')} | "
                  f"{fmt(r['final_mean_episode_s_last5'], '.2f')} | {r['eval_mean_episode_s']:.2f} | "
                  f"{r['eval_falls']}/{r['eval_episodes']} | {r['eval_reward_pose']:.3f} | "
                  f"{r['track_mean_force_bw']:.2f} |")
    md.append("")
    first = {n: float(np.nanmean([r["mean_return"] if r["mean_return"] is not None else np.nan
                                  for r in rows[:5]])) for n, rows in curves.items()}
    md.append("Return over the first 5 updates -> last 5: " + "; ".join(
        f"{n} {first[n]:.2f} -> {r['final_mean_return_last5']:.2f}" for n, r in results.items()
        if r["final_mean_return_last5"] is not None) + ".")
    md.append("")
    if "cleaned" in results and "noisy" in results:
        md.append(compare(curves["cleaned"], curves["noisy"], results["cleaned"], results["noisy"]))
        md.append("")
    md.append("The 10 s target itself (a policy that walks the whole reference from frame 0 without a fall) needs "
              "millions of samples; it is the long benchmark's (`rl_long.md`).")
    md.append("")
    atomic_write(HERE / "rl_learning.md", "\n".join(md))
    print("\n".join(md))
    return out


if __name__ == "__main__":
    main()
