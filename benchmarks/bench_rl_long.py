"""Learning benchmark, long run: how far does PPO get on the cleaned 10 s walk in about two hours on this machine?

Issue 8's learning target: a policy that completes 10 s episodes of the cleaned walk without falling within 2 hours
on the 2-core machine. One run of ``rl.imitate`` on ``bench_rl_learning.references()["cleaned"]`` with the settings in
:data:`LONG_PPO` (2 environments in rollout worker processes, the learner in this process) and the reference's joint
velocities as PD target velocities (``motionfix imitate``'s defaults). The script trains (or, with
``--resume``, continues an interrupted run folder; with ``--reuse``, only re-evaluates a finished one), then writes
``rl_long.{md,json,csv,png}`` beside itself: the learning curve, the training time summed over the updates (so a
resumed run counts only the time it trained), the first step at which the running mean episode length passed 2, 5
and 10 s, deterministic evaluations from frame 0 and from random phases, and (``--eval-every``) the first
checkpoint that ran the 10 s from frame 0 without a fall.

Run: ``python benchmarks/bench_rl_long.py --steps 6500000 --eval-every 20`` (about 2 hours here; the learner uses
every core while the rollout workers wait).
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
sys.path.insert(0, str(HERE))

import motionfix as mf  # noqa: E402
from motionfix.fileio import atomic_write  # noqa: E402
from rl.config import EnvConfig, PPOConfig, to_dict  # noqa: E402
from rl.imitate import evaluate, imitate  # noqa: E402
from rl.ppo import LOG_FIELDS, plot_learning_curve  # noqa: E402

from _rl_runs import CheckpointEvals, log_rows  # noqa: E402

#: The learner of the long run: :meth:`PPOConfig.imitation` (2048 steps per environment per update, gamma 0.99, a
#: smaller initial action noise, a KL-adaptive step) with 2 environments, 4096 samples per update in 16 minibatches.
LONG_PPO = dict(num_envs=2, minibatches=16, seed=0, checkpoint_every=10)
#: Running-mean window (updates) for the milestones.
WINDOW = 5


def train_seconds(rows: list[dict]) -> np.ndarray:
    """(updates,) training time summed over the updates up to each row, s (rows of :func:`_rl_runs.log_rows`)."""
    return np.array([r["train_s"] for r in rows], float)


def milestones(rows: list[dict], levels=(2.0, 5.0, 10.0)) -> dict[str, dict | None]:
    """First update at which the running mean (over :data:`WINDOW` updates) of the mean episode length reached each
    level (s): ``{level: {"step", "train_s"} or None}``."""
    lengths = np.array([r["mean_length_s"] if r["mean_length_s"] is not None else np.nan for r in rows], float)
    secs = train_seconds(rows)
    out = {}
    for level in levels:
        hit = None
        for i in range(len(rows)):
            if np.nanmean(lengths[max(0, i - WINDOW + 1): i + 1]) >= level:
                hit = {"step": int(rows[i]["global_step"]), "train_s": float(secs[i])}
                break
        out[f"{level:g}s"] = hit
    return out


#: Issue 8's training-time budget, s.
BUDGET_S = 2 * 3600.0


def at_budget(rows: list[dict], budget_s: float = BUDGET_S) -> dict:
    """Where the run stood when its summed training time reached ``budget_s`` (or at its end, if earlier):
    ``{"step", "train_s", "episode_s"}`` with the running mean (over :data:`WINDOW` updates) of the episode length."""
    secs = train_seconds(rows)
    i = max(int(np.searchsorted(secs, budget_s, side="right")) - 1, 0)
    lengths = [r["mean_length_s"] for r in rows[max(0, i - WINDOW + 1): i + 1] if r["mean_length_s"] is not None]
    return {"step": int(rows[i]["global_step"]), "train_s": float(secs[i]), "episode_s": float(np.mean(lengths))}


def _run_config(run: Path) -> dict:
    return json.loads((run / "config.json").read_text())


def _label(run: Path) -> str:
    """Plot label of a run folder: its PD velocity targets and PPO step size."""
    cfg = _run_config(run)
    kl = cfg["ppo"].get("desired_kl")
    return (("PD target velocities from the reference" if cfg["env"].get("velocity_targets")
             else "PD target velocities 0") + (f", KL-adaptive step (KL {kl:g})" if kl else ", fixed step"))


def _completed(e: dict) -> bool:
    """Whether a checkpoint evaluation ran the whole 10 s from frame 0 in every episode without a fall."""
    return e["falls"] == 0 and e["frame0_s"] >= 9.99


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=6_500_000, help="environment steps (default: about 2 h here)")
    ap.add_argument("--work", default="/tmp/motionfix_rl_long", help="the run folder (not committed)")
    ap.add_argument("--resume", action="store_true", help="continue the run folder up to --steps")
    ap.add_argument("--reuse", action="store_true", help="only evaluate the run folder as it is")
    ap.add_argument("--velocity-targets", action=argparse.BooleanOptionalAction, default=True,
                    help="EnvConfig(velocity_targets=...): reference joint velocities as the PD's target velocities "
                         "(default) or 0 (DeepMimic's)")
    ap.add_argument("--desired-kl", type=float, default=PPOConfig.imitation().desired_kl,
                    help="PPOConfig(desired_kl=...): the KL-adaptive step size (default: the recipe's; 0: a fixed "
                         "step, linearly annealed)")
    ap.add_argument("--eval-every", type=int, default=0,
                    help="evaluate the checkpoint from frame 0 every N updates (multiple of 10; 0: only at the end)")
    ap.add_argument("--baseline", default=None,
                    help="another run folder (same learner, the other PD setting) drawn beside it in the plot")
    args = ap.parse_args(argv)
    run = Path(args.work)
    env_cfg = EnvConfig(episode_seconds=10.0, velocity_targets=args.velocity_targets)
    ppo_cfg = PPOConfig.imitation(total_steps=args.steps, **LONG_PPO, desired_kl=args.desired_kl or None)
    evals = CheckpointEvals(run, args.eval_every, ppo_cfg) if args.eval_every else None
    t0 = time.perf_counter()
    if not args.reuse:
        if args.resume:
            imitate(mf.load(run / "reference.txt"), run, env_cfg, ppo_cfg, resume=True, callback=evals)
        else:
            from bench_rl_learning import references

            imitate(references()["cleaned"], run, env_cfg, ppo_cfg, callback=evals)
    wall = time.perf_counter() - t0
    rows = log_rows(run)
    cum_s = train_seconds(rows)
    train_s = float(cum_s[-1])
    marks = milestones(rows)
    budget = at_budget(rows)
    secs = dict(zip([r["update"] for r in rows], cum_s))
    steps = {r["update"]: r["global_step"] for r in rows}
    checkpoint_evals = [{**e, "step": steps.get(e["update"]), "train_s": float(secs.get(e["update"], np.nan))}
                        for e in (json.loads((run / "evals.json").read_text()) if (run / "evals.json").exists()
                                  else [])]
    first_10s = next((e for e in checkpoint_evals if _completed(e)), None)
    ev0 = evaluate(run, episodes=3, deterministic=True)
    evr = evaluate(run, episodes=10, deterministic=True, random_start=True)
    last = [r for r in rows[-WINDOW:] if r["mean_length_s"] is not None]
    out = {"steps": rows[-1]["global_step"], "updates": len(rows), "train_seconds": train_s,
           "this_invocation_wall_seconds": wall, "machine": f"{os.cpu_count()} cores",
           "ppo": to_dict(ppo_cfg), "env": to_dict(env_cfg), "milestones": marks, "at_2h": budget,
           "checkpoint_evals": checkpoint_evals, "first_checkpoint_10s_from_frame0": first_10s,
           "final_mean_episode_s": float(np.mean([r["mean_length_s"] for r in last])),
           "final_mean_return": float(np.mean([r["mean_return"] for r in last])),
           "final_fall_share": float(sum(r["falls"] for r in last) / max(1, sum(r["episodes"] for r in last))),
           "best_running_episode_s": float(max(np.nanmean([r["mean_length_s"] for r in rows[max(0, i - WINDOW + 1):
                                                                                           i + 1]])
                                               for i in range(len(rows)))),
           "eval_frame0": ev0.as_dict(), "eval_random_start": evr.as_dict()}
    curves = {_label(run): rows}
    if args.baseline:
        base = Path(args.baseline)
        base_rows = json.loads((base / "log.json").read_text())["rows"]
        curves[_label(base) + " (baseline run)"] = base_rows
        out["baseline"] = {"run": str(base), "steps": base_rows[-1]["global_step"],
                           "final_mean_episode_s": float(np.mean([r["mean_length_s"] for r in base_rows[-WINDOW:]])),
                           "velocity_targets": bool(_run_config(base)["env"].get("velocity_targets", False))}
    atomic_write(HERE / "rl_long.json", json.dumps(out, indent=2, default=float) + "\n")
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=LOG_FIELDS, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    atomic_write(HERE / "rl_long.csv", buf.getvalue())
    points = {f"checkpoint from frame 0, {what}": [(e["step"], e["frame0_s"]) for e in checkpoint_evals
                                                   if _completed(e) == ok and e["step"] is not None]
              for what, ok in (("10 s without a fall", True), ("fell", False))}
    plot_learning_curve([], HERE / "rl_long.png", title=f"PPO on the cleaned 10 s walk, {out['steps']} steps, "
                        f"{train_s / 3600:.2f} h of training", labels=curves, length_points=points)

    def mark(k):
        m = marks[k]
        return "not reached" if m is None else f"step {m['step']} ({m['train_s'] / 60:.0f} min)"
    md = ["# Learning, long run: the cleaned 10 s walk", "",
          f"`python benchmarks/bench_rl_long.py --steps {args.steps}"
          f"{'' if args.velocity_targets else ' --no-velocity-targets'}"
          f"{'' if args.desired_kl == ap.get_default('desired_kl') else f' --desired-kl {args.desired_kl:g}'}"
          f"{f' --eval-every {args.eval_every}' if args.eval_every else ''}` (2 environments in worker processes "
          f"and the learner on {os.cpu_count()} cores; `PPOConfig.imitation(**LONG_PPO)`, see the script). "
          "Curve: `rl_long.png`, rows: `rl_long.csv`.", "",
          "| steps | training time | episode s (last 5 updates) | best running episode s | at 2 h of training "
          "| reached 2 s | 5 s | 10 s |",
          "|---:|---:|---:|---:|---|---|---|---|",
          f"| {out['steps']} | {train_s / 3600:.2f} h | {out['final_mean_episode_s']:.2f} | "
          f"{out['best_running_episode_s']:.2f} | {budget['episode_s']:.2f} s at step {budget['step']} | "
          f"{mark('2s')} | {mark('5s')} | {mark('10s')} |", "",
          "Training episodes start at random phases of the (non-looping) 10 s reference and end at its end, so "
          "their mean length stays below 10 s without any fall; over the last "
          f"{WINDOW} updates {out['final_fall_share']:.0%} of them ended in a fall. The target is measured from "
          "frame 0:", "",
          f"Deterministic policy: from frame 0, {ev0.mean_episode_seconds:.2f} s mean over 3 episodes "
          f"({ev0.falls} falls); from 10 random phases, {evr.mean_episode_seconds:.2f} s ({evr.falls} falls; the "
          "others ran to the reference's end).", ""]
    if checkpoint_evals:
        md += [f"Checkpoints run from frame 0 (deterministic, 3 episodes) every {args.eval_every or '?'} updates: "
               + ("the first to complete 10 s in all 3 without a fall: "
                  f"update {first_10s['update']}, step {first_10s['step']}, {first_10s['train_s'] / 3600:.2f} h of "
                  "training." if first_10s else "none completed 10 s in all 3 without a fall.")
               + " Per checkpoint: " + ", ".join(f"{e['update']}: {e['frame0_s']:.1f} s" for e in checkpoint_evals)
               + ".", ""]
    if "baseline" in out:
        b = out["baseline"]
        md += [f"Baseline run in the plot ({_label(base)}): {b['steps']} steps, "
               f"episode {b['final_mean_episode_s']:.2f} s over its last {WINDOW} updates.", ""]
    atomic_write(HERE / "rl_long.md", "\n".join(md))
    print("\n".join(md))
    return out


if __name__ == "__main__":
    main()
