"""Rollout collection for :func:`rl.ppo.train`: environments and a copy of the policy side by side.

A :class:`Collector` owns some environments (a Gymnasium ``SyncVectorEnv`` with same-step autoreset) and their
episode state, and steps them ``T`` times with a given policy (:meth:`Collector.collect`), returning a
:class:`Rollout` of arrays. A :class:`CollectorPool` runs one collector in this process, or one per worker process
(``spawn``: environment factories must be picklable) with the environments split between them; each update it sends
the policy's weights and observation statistics to every worker once and gets the rollouts back once, so a control
step costs one simulation step and one small network evaluation in the same process and no message between
processes, and the learner has every core while the workers wait (``benchmarks/rl_collect.md``: 1.44x the training
rate of stepping subprocess environments from the learner, one message pair per step, on the 2-core machine).

Actions are sampled from a ``torch.Generator`` per collector and update, seeded from the run's seed, the update and
the collector's index, so a run is reproducible and a resumed run samples what the uninterrupted one would have.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from dataclasses import dataclass, field
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np
import torch

from .agent import Agent
from .reward import TERMS

__all__ = ["Rollout", "Collector", "CollectorPool", "rollout_seed", "resolve_workers"]

#: Reward terms averaged per update when the environment reports them in ``info`` (``reward_<term>``).
TERM_KEYS = tuple(f"reward_{t}" for t in TERMS)


@dataclass
class Rollout:
    """``T`` steps of ``n`` environments under one policy.

    Attributes:
        obs: (T, n, obs_dim) float32 network inputs (observations normalised with the frozen statistics).
        raw_obs: (T, n, obs_dim) float32 raw observations (for the statistics' update after the rollout).
        actions: (T, n, act_dim) float32 sampled actions (before clipping to the action space).
        log_probs: (T, n) float32 log-probabilities of the actions.
        values: (T, n) float32 values of the observations the steps started from.
        rewards: (T, n) float32 rewards, time-limit truncations bootstrapped with ``gamma * V(final observation)``.
        dones: (T, n) float32, 1 where the episode ended at the step (terminated or truncated).
        last_values: (n,) float32 values of the observations after the last step.
        episode_returns, episode_lengths: of the episodes that ended during the rollout.
        falls: how many of those ended in a fall (the environment's ``info["fell"]``; where it gives none, a
            terminated episode): a non-looping clip's end terminates an episode without a fall.
        term_sums, term_counts: per reward term (:data:`TERM_KEYS`), sum and count of the logged values.
    """

    obs: np.ndarray
    raw_obs: np.ndarray
    actions: np.ndarray
    log_probs: np.ndarray
    values: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    last_values: np.ndarray
    episode_returns: list = field(default_factory=list)
    episode_lengths: list = field(default_factory=list)
    falls: int = 0
    term_sums: dict = field(default_factory=dict)
    term_counts: dict = field(default_factory=dict)

    @staticmethod
    def concatenate(parts: Sequence["Rollout"]) -> "Rollout":
        """The rollouts of several collectors as one, environments in order."""
        if len(parts) == 1:
            return parts[0]

        def cat(name, axis):
            return np.concatenate([getattr(p, name) for p in parts], axis=axis)

        keys = {k for p in parts for k in p.term_sums}
        return Rollout(cat("obs", 1), cat("raw_obs", 1), cat("actions", 1), cat("log_probs", 1), cat("values", 1),
                       cat("rewards", 1), cat("dones", 1), cat("last_values", 0),
                       [r for p in parts for r in p.episode_returns], [n for p in parts for n in p.episode_lengths],
                       sum(p.falls for p in parts), {k: sum(p.term_sums.get(k, 0.0) for p in parts) for k in keys},
                       {k: sum(p.term_counts.get(k, 0) for p in parts) for k in keys})


def rollout_seed(seed: int, update: int, index: int) -> int:
    """Seed of collector ``index``'s action sampling in ``update`` of a run seeded ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(update), int(index)]).generate_state(1)[0])


def resolve_workers(workers: int, num_envs: int) -> int:
    """Worker processes for :attr:`PPOConfig.workers <rl.config.PPOConfig.workers>`: 0 = one per core (at most one
    per environment), 1 = none (collect in this process), n = n (at most one per environment)."""
    if workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    n = (os.cpu_count() or 1) if workers == 0 else workers
    return max(1, min(n, num_envs))


class Collector:
    """Environments made by ``env_fns`` and their episode state (seeded ``seed``, ``seed + 1``, ...), stepped in
    this process (``vector_env``: the Gymnasium vector-env class, default ``SyncVectorEnv``; ``AsyncVectorEnv``
    steps each environment in a subprocess with one message pair per step, the comparison layout of
    ``benchmarks/bench_rl_collect.py``)."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], seed: int, vector_env=None):
        make = gym.vector.SyncVectorEnv if vector_env is None else vector_env
        self.envs = make(list(env_fns), autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        self.observation_space = self.envs.single_observation_space
        self.action_space = self.envs.single_action_space
        self.next_obs, _ = self.envs.reset(seed=int(seed))
        n = len(env_fns)
        self.ep_return, self.ep_length = np.zeros(n), np.zeros(n, dtype=int)

    def collect(self, agent, steps: int, gamma: float, generator: torch.Generator) -> Rollout:
        """Step every environment ``steps`` times with ``agent`` (an :class:`rl.agent.Agent`; its observation
        statistics are not updated here)."""
        n = self.envs.num_envs
        obs_dim = int(np.prod(self.observation_space.shape))
        act_dim = int(np.prod(self.action_space.shape))
        obs = np.zeros((steps, n, obs_dim), np.float32)
        raw = np.zeros((steps, n, obs_dim), np.float32)
        actions = np.zeros((steps, n, act_dim), np.float32)
        log_probs, values, rewards, dones = (np.zeros((steps, n), np.float32) for _ in range(4))
        out = Rollout(obs, raw, actions, log_probs, values, rewards, dones, np.zeros(n, np.float32))
        low, high = self.action_space.low, self.action_space.high
        for t in range(steps):
            raw[t] = self.next_obs
            x = agent.prepare(self.next_obs)
            with torch.no_grad():
                action, logp, _, value = agent.act(x, generator=generator)
            obs[t], actions[t], log_probs[t], values[t] = x.numpy(), action.numpy(), logp.numpy(), value.numpy()
            self.next_obs, reward, terminated, truncated, info = self.envs.step(np.clip(action.numpy(), low, high))
            reward = np.asarray(reward, dtype=np.float64)
            done = np.logical_or(terminated, truncated)
            self.ep_return += reward
            self.ep_length += 1
            # bootstrap the time limit: the episode would have gone on from the final observation
            if np.any(truncated & ~terminated):
                idx = np.flatnonzero(truncated & ~terminated)
                final = np.stack([info["final_obs"][i] for i in idx])
                with torch.no_grad():
                    v_final = agent.value(agent.prepare(final)).numpy()
                reward[idx] += gamma * v_final
            for key in TERM_KEYS:
                vals = _step_values(info, done, key)
                out.term_sums[key] = out.term_sums.get(key, 0.0) + float(np.nansum(vals))
                out.term_counts[key] = out.term_counts.get(key, 0) + int(np.sum(~np.isnan(vals)))
            fell = _step_values(info, done, "fell")  # a clip's end terminates too, and is no fall
            for i in np.flatnonzero(done):
                out.episode_returns.append(float(self.ep_return[i]))
                out.episode_lengths.append(int(self.ep_length[i]))
                out.falls += int(terminated[i]) if np.isnan(fell[i]) else int(fell[i] > 0)
                self.ep_return[i], self.ep_length[i] = 0.0, 0
            rewards[t], dones[t] = reward, done
        with torch.no_grad():
            out.last_values[:] = agent.value(agent.prepare(self.next_obs)).numpy()
        return out

    def close(self) -> None:
        self.envs.close()


def _step_values(info: dict, done: np.ndarray, key: str) -> np.ndarray:
    """(N,) values of step-info ``key`` for every sub-environment (NaN where absent); for the environments whose
    episode ended, Gymnasium's same-step autoreset moved the step's info to ``final_info``."""
    vals = np.full(done.shape, np.nan)
    for src in (info, info.get("final_info") if done.any() else None):
        if src and key in src:
            mask = np.asarray(src.get("_" + key, np.ones(done.shape, bool)), bool)
            vals[mask] = np.asarray(src[key], dtype=float)[mask]
    return vals


def _worker(conn, env_fns, seed: int, agent_args: tuple) -> None:
    """A worker process (one torch thread): one :class:`Collector`; answers ``("collect", state, steps, gamma,
    rng_seed)`` with ``("ok", rollout)`` until ``("close",)``; any error is sent back as ``("error", traceback)``."""
    collector = None
    try:
        torch.set_num_threads(1)
        collector = Collector(env_fns, seed)
        agent = Agent(int(np.prod(collector.observation_space.shape)), int(np.prod(collector.action_space.shape)),
                      *agent_args)
        conn.send(("ready", (collector.observation_space, collector.action_space)))
        while True:
            msg = conn.recv()
            if msg[0] == "close":
                break
            _, state, steps, gamma, rng_seed = msg
            agent.load_state_dict(state)
            conn.send(("ok", collector.collect(agent, steps, gamma, torch.Generator().manual_seed(rng_seed))))
    except (EOFError, KeyboardInterrupt):
        pass
    except BaseException:  # noqa: BLE001 - reported to the learner, which raises it
        try:
            conn.send(("error", traceback.format_exc()))
        except (OSError, EOFError):
            pass
    finally:
        if collector is not None:
            collector.close()
        conn.close()


class CollectorPool:
    """The collectors of a training run: ``env_fns`` split over ``resolve_workers(workers, len(env_fns))`` worker
    processes, or one :class:`Collector` in this process.

    Args:
        env_fns: environment factories (picklable when there are workers).
        workers: :attr:`PPOConfig.workers <rl.config.PPOConfig.workers>`.
        seed: the first environment's reset seed (environment ``i`` gets ``seed + i``).
        agent_args: ``(hidden, init_log_std, normalize_obs)`` of the :class:`rl.agent.Agent` the workers rebuild.
    """

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], workers: int, seed: int, agent_args: tuple):
        self.num_envs = len(env_fns)
        self.workers = resolve_workers(workers, self.num_envs)
        self._local: Collector | None = None
        self._conns: list = []
        self._procs: list = []
        if self.workers == 1:
            self._local = Collector(env_fns, seed)
            self.observation_space = self._local.observation_space
            self.action_space = self._local.action_space
            return
        ctx = mp.get_context("spawn")
        try:
            for part in np.array_split(np.arange(self.num_envs), self.workers):
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_worker, daemon=True,
                                   args=(child, [env_fns[i] for i in part], seed + int(part[0]), tuple(agent_args)))
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
            spaces = [self._receive(k, "ready") for k in range(self.workers)]
        except BaseException:
            self.close()
            raise
        self.observation_space, self.action_space = spaces[0]

    def _receive(self, k: int, expect: str):
        try:
            kind, payload = self._conns[k].recv()
        except EOFError:
            raise RuntimeError(f"rollout worker {k} exited (exit code {self._procs[k].exitcode}); workers are spawned "
                               "and import the main module, so a script that trains with workers must guard its "
                               "entry point with `if __name__ == \"__main__\":`") from None
        if kind == "error":
            raise RuntimeError(f"rollout worker {k} failed:\n{payload}")
        if kind != expect:
            raise RuntimeError(f"rollout worker {k} answered {kind!r}, expected {expect!r}")
        return payload

    def collect(self, agent, steps: int, gamma: float, seed: int, update: int) -> Rollout:
        """One rollout of ``steps`` steps per environment with ``agent``; action sampling seeded by
        :func:`rollout_seed` (``seed``, ``update``, collector index)."""
        if self._local is not None:
            return self._local.collect(agent, steps, gamma, torch.Generator().manual_seed(
                rollout_seed(seed, update, 0)))
        state = agent.state_dict()
        for k, conn in enumerate(self._conns):
            conn.send(("collect", state, steps, gamma, rollout_seed(seed, update, k)))
        return Rollout.concatenate([self._receive(k, "ok") for k in range(self.workers)])

    def close(self) -> None:
        if self._local is not None:
            self._local.close()
            self._local = None
        for conn in self._conns:
            try:
                conn.send(("close",))
            except (OSError, BrokenPipeError):
                pass
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
        for conn in self._conns:
            conn.close()
        self._conns, self._procs = [], []
