"""Imitation of real estimates, raw and cleaned (issue 30): does cleaning make real estimator output learnable?

For each clip of :data:`_real_refs.CLIPS` (real video estimates, 2-8 s, non-looping), two references
(``benchmarks/rl_real/refs/NAME/``, built once by :func:`_real_refs.build_references`): *raw* (retargeted and placed
on the floor, nothing else) and *cleaned* (``trajopt.clean`` with the defaults of ``motionfix clean``). Each is
learned by the same learner with the same seed at the same sample budget (``--steps``): ``rl.imitate`` with
``motionfix imitate``'s defaults (PD target velocities from the reference, ``PPOConfig.imitation`` with
:data:`REAL_PPO`). Training episodes start at random phases of the clip and end at a fall or at the clip's end (a
success: ``terminated`` without a value after it, not a truncation PPO would bootstrap).

Every ``--eval-every`` updates the checkpoint just written is run deterministically from frame 0 (3 episodes;
``RUN/evals.json``). At the end (or with ``--reuse``) every run is evaluated from frame 0 and the table (share of the
clip completed from frame 0 without a fall, return, pose and velocity reward, falls), the learning curves
(``rl_real/NAME.png``) and ``rl_real.{md,json}`` are written beside this script.

The run folders ``benchmarks/rl_real/NAME_raw`` and ``NAME_cleaned`` hold only what a resume and ``motionfix play``
need (reference, config, checkpoint, logs, evaluations: about 3 MB) and are meant to be committed: training the set
takes hours, so ``--hours-per-run`` stops each run after that much training in this invocation (right after a
checkpoint), and the next invocation, in this session or on a fresh clone, resumes every run from its checkpoint up
to ``--steps``. A resumed run is reproducible given where it was interrupted (the environments are re-seeded from the
update it resumes at), not bit-identical to an uninterrupted one.

Run: ``python benchmarks/bench_rl_real.py --steps 3000000 --hours-per-run 2 --eval-every 20`` (each run to 3M
samples or 2 h of training in this invocation, whichever comes first; run it again to go on); some clips only:
``--only kobe bolt``; only the table: ``--reuse``; a trial outside the committed folders: ``--root /tmp/trial``.

Pilot (2026-12-18 15:21 UTC, ``--root /tmp/... --only kobe --variants cleaned --hours-per-run 0.12``, the 2-core
machine shared with seven other sessions' tests): 20 updates, 81920 samples in 0.14 h of training (163 samples/s on
average; single updates 51-717 samples/s as the machine's load came and went; 8.8 min wall with the evaluations).
An earlier pilot on the cleaned walk, interrupted after 10 updates and resumed to 20, ran at 7-688 samples/s; one
on the dance (15:36 UTC, raw then cleaned, 10 updates each) at 54-735 and, once the machine was quiet, 675-711. So
3M samples take 1.2 h on a quiet machine (about 700 samples/s, as in ``rl_long.md``) and more than 2 h at the
pilot's rate: the table's training hours and the checkpoint evaluations' times say which.
"""
from __future__ import annotations

import argparse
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
from motionfix.arrays import json_default  # noqa: E402
from motionfix.fileio import atomic_write  # noqa: E402
from rl.config import EnvConfig, PPOConfig, to_dict  # noqa: E402
from rl.imitate import evaluate, imitate  # noqa: E402

import _real_refs  # noqa: E402
from _rl_runs import EVAL_EPISODES, CheckpointEvals, StopRun, log_rows  # noqa: E402
from motionfix.report.page import POLICY_EVAL, POLICY_VIDEO  # noqa: E402

#: Where the references and the run folders live (committed; ``--root`` for a trial elsewhere).
ROOT = HERE / "rl_real"
#: The learner: :meth:`PPOConfig.imitation` (2048 steps per environment per update, gamma 0.99, action noise 0.2,
#: KL-adaptive step) with 2 environments in rollout workers, 4096 samples per update in 16 minibatches (the long
#: walk benchmark's, ``bench_rl_long.LONG_PPO``).
REAL_PPO = dict(num_envs=2, minibatches=16, seed=0, checkpoint_every=10)
#: The environment: ``motionfix imitate``'s defaults (the episode also ends at the clip's end, 2-8 s here).
REAL_ENV = dict(velocity_targets=True, episode_seconds=10.0)
VARIANTS = ("cleaned", "raw")
#: Issue 30's training-time budget per run, s.
BUDGET_S = 2 * 3600.0


def checkpoint_update(run: Path) -> int:
    """The update of the run folder's checkpoint (0 without one)."""
    from rl.ppo import load_checkpoint

    path = run / "checkpoint.pt"
    return int(load_checkpoint(path)["update"]) if path.exists() else 0


def train_run(name: str, variant: str, steps: int, *, eval_every: int, budget_s: float | None,
              until_completed: bool = False) -> str:
    """Train (or resume) ``ROOT/NAME_VARIANT`` up to ``steps``; returns what happened, in words."""
    refs = ROOT / "refs" / name
    _real_refs.build_references(name, refs)
    run = ROOT / f"{name}_{variant}"
    env_cfg = EnvConfig(**REAL_ENV)
    ppo_cfg = PPOConfig.imitation(total_steps=steps, **REAL_PPO)
    start = checkpoint_update(run)
    if start >= ppo_cfg.num_updates:
        return f"{run.name}: done ({start} updates, {start * ppo_cfg.batch_size} steps)"
    if until_completed and any(e["all_completed"] for e in CheckpointEvals(run, eval_every, ppo_cfg).rows):
        return f"{run.name}: a checkpoint already completes the clip (--until-completed)"
    callback = CheckpointEvals(run, eval_every, ppo_cfg, budget_s, start, until_completed)
    try:
        if start:
            imitate(mf.load(run / "reference.txt"), run, env_cfg, ppo_cfg, resume=True, callback=callback)
        else:
            imitate(mf.load(refs / f"{variant}.txt"), run, env_cfg, ppo_cfg, callback=callback)
    except StopRun as stop:
        return f"{stop} (stopped after a checkpoint; run again to resume)"
    return f"{run.name}: trained to {steps} steps"


def summarize_run(name: str, variant: str) -> dict | None:
    """The table row of a run folder: its final evaluation from frame 0 and its training."""
    run = ROOT / f"{name}_{variant}"
    rows = log_rows(run)
    start = checkpoint_update(run)
    if not start:
        return None
    rows = [r for r in rows if r["update"] <= start]
    # the evaluation from frame 0, with the first episode beside the reference (the report's imitation section
    # shows both: motionfix report BEFORE AFTER --imitation RUN)
    ev = evaluate(run, episodes=EVAL_EPISODES, deterministic=True, video=run / POLICY_VIDEO, beside_reference=True)
    atomic_write(run / POLICY_EVAL, json.dumps({**ev.as_dict(), "video": POLICY_VIDEO, "random_start": False,
                                                "update": start}, indent=1) + "\n")
    evr = evaluate(run, episodes=10, deterministic=True, random_start=True)
    evals = json.loads((run / "evals.json").read_text()) if (run / "evals.json").exists() else []
    secs = {r["update"]: r["train_s"] for r in rows}
    for e in evals:
        e["train_s"] = secs.get(e["update"])
    first = next((e for e in evals if e["all_completed"]), None)
    within = [e for e in evals if e["train_s"] is not None and e["train_s"] <= BUDGET_S]
    last = rows[-5:]
    return {"run": os.path.relpath(run, HERE.parent), "steps": rows[-1]["global_step"], "updates": start,
            "train_s": rows[-1]["train_s"], "eval_frame0": ev.as_dict(), "eval_random_start": evr.as_dict(),
            "checkpoint_evals": evals, "first_completed": first,
            "best_completed_within_2h": max((e["completed"] for e in within), default=None),
            "last5_mean_episode_s": float(np.nanmean([r["mean_length_s"] if r["mean_length_s"] is not None
                                                      else np.nan for r in last])),
            "last5_mean_return": float(np.nanmean([r["mean_return"] if r["mean_return"] is not None else np.nan
                                                   for r in last]))}


def equal_samples(results: dict) -> dict | None:
    """The raw and cleaned checkpoint evaluations from frame 0 at the latest update both runs evaluated (equal
    samples even where one run has trained further): ``{variant: eval row}``, or ``None``."""
    if any(results.get(v) is None for v in VARIANTS):
        return None
    by = {v: {e["update"]: e for e in results[v]["checkpoint_evals"]} for v in VARIANTS}
    common = set.intersection(*(set(b) for b in by.values()))
    return {v: by[v][max(common)] for v in VARIANTS} if common else None


def plot_clip(name: str, results: dict) -> Path | None:
    """``ROOT/NAME.png``: raw and cleaned learning curves, checkpoint evaluations from frame 0 as markers."""
    from rl.ppo import plot_learning_curve

    curves, points = {}, {}
    for variant in VARIANTS:
        run = ROOT / f"{name}_{variant}"
        rows = log_rows(run)
        if not rows:
            continue
        curves[variant] = rows
        res = results.get(variant)
        clip_s = res["eval_frame0"]["clip_seconds"] if res else None
        if res and clip_s:
            points[f"{variant}: checkpoint from frame 0 (s without a fall)"] = [
                (e["global_step"], e["completed"] * clip_s) for e in res["checkpoint_evals"]]
    if not curves:
        return None
    return plot_learning_curve([], ROOT / f"{name}.png", title=f"{name}: raw vs cleaned real estimate",
                               labels=curves, length_points=points)


def write_summary(names: list[str], args) -> dict:
    """Evaluate every run of ``names`` (clips without run folders get "not trained" rows) and write
    ``rl_real.{md,json}`` and the curves."""
    out = {"machine": f"{os.cpu_count()} cores", "ppo": to_dict(PPOConfig.imitation(total_steps=args.steps,
                                                                                     **REAL_PPO)),
           "env": to_dict(EnvConfig(**REAL_ENV)), "clips": {}}
    md = ["# Imitation of real estimates: raw vs cleaned", "",
          f"`python benchmarks/bench_rl_real.py --steps {args.steps}"
          f"{f' --eval-every {args.eval_every}' if args.eval_every else ''}` ({os.cpu_count()} cores; the learner "
          "`PPOConfig.imitation(**REAL_PPO)` and `EnvConfig(**REAL_ENV)`, see the script; the same seed and sample "
          "budget for raw and cleaned). Raw: the estimate retargeted and placed on the floor; cleaned: "
          "`motionfix clean`'s defaults. Evaluation: the final checkpoint, deterministic, "
          f"{EVAL_EPISODES} episodes from frame 0; *completed* is the share of the clip run without a fall.", "",
          "| clip | reference | steps | training h | completed from frame 0 | falls | return | pose reward "
          "| velocity reward | from random phases | at equal samples | first checkpoint completing (h) |",
          "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for name in names:
        clip = _real_refs.CLIPS[name]
        meta_path = ROOT / "refs" / name / "reference.json"
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        results = {v: summarize_run(name, v) for v in VARIANTS}
        out["clips"][name] = {"source": clip.path, "frames": clip.frames, "why": clip.why,
                              "reference": meta, **results}
        plot_clip(name, results)
        equal = equal_samples(results)
        out["clips"][name]["equal_samples"] = equal
        for v in VARIANTS:
            r = results[v]
            if r is None:
                md.append(f"| {name} | {v} | not trained | | | | | | | | | |")
                continue
            e, er, f = r["eval_frame0"], r["eval_random_start"], r["first_completed"]
            at = (f"{equal[v]['completed']:.0%} ({equal[v]['falls']} falls, step {equal[v]['global_step']})"
                  if equal else "")
            md.append(f"| {name} | {v} | {r['steps']} | {r['train_s'] / 3600:.2f} | {e['mean_completed']:.0%} "
                      f"({e['mean_episode_seconds']:.2f} of {e['clip_seconds']:.2f} s) | {e['falls']}/"
                      f"{e['episodes']} | {e['mean_return']:.1f} | {e['reward_pose']:.3f} | "
                      f"{e['reward_velocity']:.3f} | {er['mean_completed']:.0%} | {at} | "
                      + (f"update {f['update']} ({f['train_s'] / 3600:.2f} h)" if f and f["train_s"] is not None
                         else "none") + " |")
    md += ["", "*At equal samples*: the checkpoint evaluations (from frame 0, every `--eval-every` updates) of raw and "
           "cleaned at the latest update both runs reached. Training logs count falls from `info[\"fell\"]` (a "
           "clip's end is no fall; runs trained before that fix counted it); the falls here are the evaluation's.",
           "", "Curves: `rl_real/NAME.png` (mean training episode return and length per update; markers: "
           "checkpoints run from frame 0). `motionfix play benchmarks/rl_real/NAME_cleaned` reproduces an "
           "evaluation. The clips:", ""]
    for name in names:
        c = _real_refs.CLIPS[name]
        frames = f", frames {c.frames[0]}-{c.frames[1]}" if c.frames else ""
        md.append(f"- **{name}** (`{c.path}`{frames}): {c.why}.")
    md.append("")
    where = HERE if ROOT == HERE / "rl_real" else ROOT
    atomic_write(where / "rl_real.json", json.dumps(out, indent=2, default=json_default) + "\n")
    atomic_write(where / "rl_real.md", "\n".join(md))
    print("\n".join(md))
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3_000_000,
                    help="environment steps per run, the same for raw and cleaned (default 3000000)")
    ap.add_argument("--only", nargs="+", choices=sorted(_real_refs.CLIPS), default=None, metavar="NAME",
                    help=f"clips to run (default: all of {', '.join(_real_refs.CLIPS)})")
    ap.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS),
                    help="references to train (default: both)")
    ap.add_argument("--hours-per-run", type=float, default=None,
                    help="stop each run after this much training in this invocation (right after a checkpoint); "
                         "run again to resume (default: train to --steps)")
    ap.add_argument("--eval-every", type=int, default=20,
                    help="evaluate the checkpoint from frame 0 every N updates (a multiple of 10; 0: never)")
    ap.add_argument("--until-completed", action="store_true",
                    help="stop a run at the first checkpoint evaluation that completes every episode from frame 0 "
                         "(needs --eval-every)")
    ap.add_argument("--reuse", action="store_true", help="train nothing: evaluate the run folders as they are")
    ap.add_argument("--root", default=None,
                    help="folder of the references and runs (default benchmarks/rl_real; the summary is written "
                         "beside the script only for the default)")
    args = ap.parse_args(argv)
    global ROOT
    if args.root is not None:
        ROOT = Path(args.root).resolve()
    if args.steps < 1:
        ap.error(f"--steps must be >= 1, got {args.steps}")
    if args.eval_every < 0 or args.eval_every % REAL_PPO["checkpoint_every"]:
        ap.error(f"--eval-every must be a multiple of {REAL_PPO['checkpoint_every']}, got {args.eval_every}")
    if args.hours_per_run is not None and not args.hours_per_run > 0:
        ap.error(f"--hours-per-run must be positive, got {args.hours_per_run}")
    if args.until_completed and not args.eval_every:
        ap.error("--until-completed needs --eval-every > 0")
    names = args.only or list(_real_refs.CLIPS)
    budget = None if args.hours_per_run is None else args.hours_per_run * 3600.0
    if not args.reuse:
        for name in names:
            for variant in args.variants:
                t0 = time.perf_counter()
                msg = train_run(name, variant, args.steps, eval_every=args.eval_every, budget_s=budget,
                                until_completed=args.until_completed)
                print(f"{msg} [{(time.perf_counter() - t0) / 60:.1f} min wall]", flush=True)
    # the summary covers every clip (a run of --only some clips keeps the others' rows)
    return write_summary(list(_real_refs.CLIPS), args)


if __name__ == "__main__":
    main()
