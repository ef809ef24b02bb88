"""Training throughput by rollout layout, side by side in one run (issue 8: the 2-hour learning budget).

PPO's samples come from stepping environments with the current policy. Three layouts, each collecting rollouts of
the cleaned walk's imitation environment (velocity targets on, 2 environments, a fresh policy), interleaved in
rounds so that load from other processes falls on all alike:

* ``per-step messages``: the learner evaluates the policy and a Gymnasium ``AsyncVectorEnv`` steps each environment
  in its own subprocess (one message pair per environment per step; motionfix's layout until this benchmark);
* ``rollout workers``: :class:`rl.rollout.CollectorPool` with one worker process per core, each stepping its
  environments with its own copy of the policy (weights sent once per update, rollouts returned once);
* ``in-process``: one :class:`rl.rollout.Collector` in the learner's process (no parallelism).

Also timed: the learner's update (10 epochs x 16 minibatches of the long run's 4096 samples) on one thread and on
every core. The training rate of a layout is then ``4096 / (collection time of 4096 samples + update time)``.

Run: ``python benchmarks/bench_rl_collect.py`` (writes ``rl_collect.md`` / ``.json`` beside it).
"""
from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

ROUNDS = 4
STEPS = 512  # steps per environment per round
NUM_ENVS = 2
BATCH, EPOCHS, MINIBATCHES = 4096, 10, 16


def _learner_seconds(obs_dim: int, act_dim: int, threads: int, repeats: int = 2) -> float:
    """Best wall time of one PPO update (EPOCHS x MINIBATCHES on BATCH random samples) on ``threads`` threads."""
    import torch

    from rl.agent import Agent
    from rl.ppo import ppo_loss

    torch.set_num_threads(threads)
    agent = Agent(obs_dim, act_dim, (256, 256), -1.6)
    opt = torch.optim.Adam(agent.parameters(), lr=3e-4, eps=1e-5)
    g = torch.Generator().manual_seed(0)
    x, a = torch.randn(BATCH, obs_dim, generator=g), torch.randn(BATCH, act_dim, generator=g)
    lp, adv, ret = (torch.randn(BATCH, generator=g) for _ in range(3))
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        for _epoch in range(EPOCHS):
            perm = torch.randperm(BATCH, generator=g)
            for s in range(0, BATCH, BATCH // MINIBATCHES):
                mb = perm[s:s + BATCH // MINIBATCHES]
                _, new_lp, ent, new_v = agent.act(x[mb], a[mb])
                loss, _ = ppo_loss(new_lp, lp[mb], adv[mb], new_v, ret[mb], ret[mb], ent, 0.2, 0.5, 0.0)
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
                opt.step()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> dict:
    import gymnasium as gym
    import torch

    from bench_rl_learning import references
    from motionfix.fileio import atomic_write
    from data_formats import deepmimic
    from rl.agent import Agent
    from rl.config import EnvConfig
    from rl.imitate import EnvFactory
    from rl.rollout import Collector, CollectorPool, rollout_seed

    work = Path(os.environ.get("TMPDIR", "/tmp")) / "motionfix_bench_rl_collect"
    work.mkdir(parents=True, exist_ok=True)
    ref = work / "cleaned_walk.txt"
    atomic_write(ref, deepmimic.dumps(references()["cleaned"]))
    factory = EnvFactory(str(ref), EnvConfig(velocity_targets=True))
    torch.set_num_threads(1)
    layouts = {
        "per-step messages (AsyncVectorEnv from the learner)": Collector([factory] * NUM_ENVS, 0,
                                                                        vector_env=gym.vector.AsyncVectorEnv),
        "rollout workers (CollectorPool, one per core)": CollectorPool([factory] * NUM_ENVS, 0, 0,
                                                                       ((256, 256), -1.6, True)),
        "in-process (one Collector)": Collector([factory] * NUM_ENVS, 0),
    }
    probe = layouts["in-process (one Collector)"]
    obs_dim = int(np.prod(probe.observation_space.shape))
    act_dim = int(np.prod(probe.action_space.shape))
    torch.manual_seed(0)
    agent = Agent(obs_dim, act_dim, (256, 256), -1.6)
    seconds = dict.fromkeys(layouts, 0.0)
    try:
        for r in range(ROUNDS):
            for name, layout in layouts.items():
                t = time.perf_counter()
                if isinstance(layout, CollectorPool):
                    layout.collect(agent, STEPS, 0.99, 0, r)
                else:
                    layout.collect(agent, STEPS, 0.99, torch.Generator().manual_seed(rollout_seed(0, r, 0)))
                seconds[name] += time.perf_counter() - t
    finally:
        for layout in layouts.values():
            layout.close()
    cores = os.cpu_count() or 1
    learn = {1: _learner_seconds(obs_dim, act_dim, 1), cores: _learner_seconds(obs_dim, act_dim, cores)}
    samples = ROUNDS * STEPS * NUM_ENVS
    rows = []
    for name, s in seconds.items():
        rate = samples / s
        threads = 1 if name.startswith("per-step") else cores  # (the old layout's learner ran on one thread)
        rows.append({"layout": name, "collect_steps_per_s": rate, "learner_threads": threads,
                     "update_s": learn[threads], "train_steps_per_s": BATCH / (BATCH / rate + learn[threads])})
    base = rows[0]["train_steps_per_s"]
    out = {"rows": rows, "samples_per_layout": samples, "rounds": ROUNDS, "num_envs": NUM_ENVS,
           "learner_s": {str(k): v for k, v in learn.items()},
           "machine": f"{platform.machine()}, {cores} cores, "
                      f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}"}
    atomic_write(HERE / "rl_collect.json", json.dumps(out, indent=1) + "\n")
    md = ["# Training throughput by rollout layout (issue 8)", "",
          f"`python benchmarks/bench_rl_collect.py`: the cleaned walk, velocity targets, {NUM_ENVS} environments, "
          f"{ROUNDS} interleaved rounds of {STEPS} steps per environment per layout; the learner's update of "
          f"{BATCH} samples ({EPOCHS} epochs x {MINIBATCHES} minibatches) timed apart; {out['machine']}; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
          "| layout | collection steps/s | learner threads | update s | training steps/s | relative |",
          "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        md.append(f"| {r['layout']} | {r['collect_steps_per_s']:.0f} | {r['learner_threads']} | {r['update_s']:.2f} "
                  f"| {r['train_steps_per_s']:.0f} | {r['train_steps_per_s'] / base:.2f}x |")
    md += ["", "Training steps/s = 4096 / (time to collect 4096 samples + one update). With per-step messages the "
           "learner's process evaluates the policy while the workers wait and the workers step while it waits; "
           "rollout workers evaluate their own copy, so each core alternates simulation and a small network "
           "evaluation without messages, and the learner then uses every core while the workers wait.", ""]
    atomic_write(HERE / "rl_collect.md", "\n".join(md))
    print("\n".join(md))
    return out


if __name__ == "__main__":
    main()
