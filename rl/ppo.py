"""Proximal policy optimisation, readable top to bottom (the cleanrl ``ppo_continuous_action`` recipe), importable and
tested: :func:`compute_gae`, :func:`ppo_loss` and :func:`train`, the loop, on the network of :mod:`rl.agent`
(:class:`Agent`, re-exported here). Rollouts come from :mod:`rl.rollout` (environments stepped beside a copy of the
policy, in this process or in worker processes).

Episode ends are typed: on ``terminated`` (a fall) the value after the step is 0; on ``truncated`` (time limit) the
reward is bootstrapped with ``gamma * V(final observation)``, then the episode boundary cuts the GAE recursion.

A run folder holds ``config.json`` (the :class:`~rl.config.RunConfig`), ``checkpoint.pt`` (written atomically, read
with ``torch.load(weights_only=True)``), ``log.csv`` and ``log.json`` (one row per update) and ``learning_curve.png``.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from motionfix.errors import FormatError
from motionfix.fileio import atomic_write

from .agent import Agent, RunningMeanStd
from .config import PPOConfig, to_dict
from .rollout import TERM_KEYS, CollectorPool

__all__ = ["Agent", "RunningMeanStd", "compute_gae", "ppo_loss", "train", "TrainResult", "adapt_learning_rate",
           "save_checkpoint", "load_checkpoint", "check_identity", "CHECKPOINT_FORMAT", "LOG_FIELDS",
           "plot_learning_curve"]

CHECKPOINT_FORMAT = "motionfix-rl-checkpoint-1"
#: Identity entries that describe a run (a plot title) and are not checked when a checkpoint is loaded: a run resumed
#: from its folder's ``reference.txt`` must not be refused for the file's other name.
DESCRIPTIVE_IDENTITY_KEYS = ("title",)

#: Columns of ``log.csv``.
LOG_FIELDS = ("update", "global_step", "seconds", "steps_per_s", "episodes", "mean_return", "mean_length",
              "mean_length_s", "falls", "step_reward", *TERM_KEYS, "pg_loss", "v_loss", "entropy", "approx_kl",
              "clipfrac", "learning_rate")


# ---- the two formulas ----------------------------------------------------------------------------------------------
def compute_gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, last_values: torch.Tensor,
                gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation (Schulman et al. 2016).

    Args:
        rewards: (T, N) rewards of steps t (truncations already bootstrapped into them).
        values: (T, N) values of the observations the steps started from.
        dones: (T, N) 1 where the episode ended at step t (terminated or truncated), else 0.
        last_values: (N,) values of the observations after the last step.
        gamma, lam: discount and GAE parameter.

    Returns:
        ``(advantages (T, N), returns (T, N))`` with ``returns = advantages + values``.
    """
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(last_values)
    for t in reversed(range(T)):
        next_values = last_values if t == T - 1 else values[t + 1]
        nonterminal = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_values * nonterminal - values[t]
        last = delta + gamma * lam * nonterminal * last
        adv[t] = last
    return adv, adv + values


def ppo_loss(new_log_prob: torch.Tensor, old_log_prob: torch.Tensor, advantages: torch.Tensor,
             new_values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor, entropy: torch.Tensor,
             clip_coef: float, vf_coef: float, ent_coef: float, clip_vloss: bool = False,
             normalize_advantages: bool = True) -> tuple[torch.Tensor, dict[str, float]]:
    """The clipped PPO objective on one minibatch (all arguments (B,)).

    ``loss = -mean(min(ratio A, clip(ratio, 1 - c, 1 + c) A)) + vf_coef * 0.5 * mean((V - R)^2) - ent_coef * H``
    with ``ratio = exp(new_log_prob - old_log_prob)`` and A normalised to zero mean and unit std in the minibatch.
    ``clip_vloss`` uses the max of the plain and the clipped value error. Returns ``(loss, stats)``.
    """
    log_ratio = new_log_prob - old_log_prob
    ratio = log_ratio.exp()
    if normalize_advantages and advantages.numel() > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    pg_loss = torch.max(-advantages * ratio, -advantages * torch.clamp(ratio, 1 - clip_coef, 1 + clip_coef)).mean()
    if clip_vloss:
        v_clipped = old_values + torch.clamp(new_values - old_values, -clip_coef, clip_coef)
        v_loss = 0.5 * torch.max((new_values - returns) ** 2, (v_clipped - returns) ** 2).mean()
    else:
        v_loss = 0.5 * ((new_values - returns) ** 2).mean()
    ent = entropy.mean()
    loss = pg_loss - ent_coef * ent + vf_coef * v_loss
    with torch.no_grad():
        stats = {"pg_loss": float(pg_loss), "v_loss": float(v_loss), "entropy": float(ent),
                 "approx_kl": float(((ratio - 1) - log_ratio).mean()),
                 "clipfrac": float(((ratio - 1.0).abs() > clip_coef).float().mean())}
    return loss, stats


# ---- checkpoints ---------------------------------------------------------------------------------------------------
def adapt_learning_rate(lr: float, kl: float, desired_kl: float, base_lr: float) -> float:
    """The KL-adaptive step size (:attr:`PPOConfig.desired_kl`): ``lr / 1.5`` if ``kl > 2 desired_kl``, ``lr * 1.5`` if
    ``kl < desired_kl / 2``, else ``lr``; kept within ``base_lr`` x [1e-3, 10]."""
    if kl > 2.0 * desired_kl:
        lr = lr / 1.5
    elif kl < 0.5 * desired_kl:
        lr = lr * 1.5
    return float(min(max(lr, 1e-3 * base_lr), 10.0 * base_lr))


def save_checkpoint(path: str | Path, agent: Agent, optimizer: torch.optim.Optimizer | None, *, update: int,
                    global_step: int, config: PPOConfig, identity: dict) -> Path:
    """Write a checkpoint atomically. ``identity`` says what the policy controls (e.g. skeleton joint names and the
    observation/action sizes); :func:`load_checkpoint` checks it."""
    doc = {"format": CHECKPOINT_FORMAT, "model": agent.state_dict(),
           "optimizer": None if optimizer is None else optimizer.state_dict(), "update": int(update),
           "global_step": int(global_step), "config": to_dict(config), "identity": dict(identity),
           "torch_rng": torch.get_rng_state()}
    buf = io.BytesIO()
    torch.save(doc, buf)
    return atomic_write(path, buf.getvalue())


def load_checkpoint(path: str | Path, identity: dict | None = None) -> dict:
    """Read a checkpoint safely (``weights_only=True``: tensors and plain containers only, no code).

    Raises:
        FileNotFoundError: no such file.
        FormatError: not a readable checkpoint, or (with ``identity``) one made for another skeleton, observation
            or action size; the message names the file and the field that differs.
    """
    from motionfix.fileio import check_input_file

    p = check_input_file(path)
    try:
        doc = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, garbage bytes, a pickle of code objects ...
        raise FormatError(p, f"not a readable checkpoint ({type(e).__name__}: {str(e).splitlines()[0][:200]})") \
            from None
    if not isinstance(doc, dict) or doc.get("format") != CHECKPOINT_FORMAT:
        raise FormatError(p, f"not a motionfix checkpoint (expected format {CHECKPOINT_FORMAT!r})", field="format")
    for k in ("model", "config", "identity", "update", "global_step"):
        if k not in doc:
            raise FormatError(p, "missing field", field=k)
    if identity is not None:
        check_identity(doc, identity, p)
    return doc


def check_identity(doc: dict, identity: dict, path: str | Path) -> None:
    """Raise :class:`FormatError` (naming ``path`` and the field) where checkpoint ``doc`` was made for another
    ``identity`` (every key either side has, except :data:`DESCRIPTIVE_IDENTITY_KEYS`)."""
    have = doc["identity"]
    for k in dict.fromkeys([*identity, *have]):  # both ways: a key only one side has differs too
        if k in DESCRIPTIVE_IDENTITY_KEYS:
            continue
        if _plain(have.get(k)) != _plain(identity.get(k)):
            raise FormatError(path, f"checkpoint was made for {k} = {_short(have.get(k))}, this environment has "
                                    f"{_short(identity.get(k))}", field=f"identity.{k}")


def _plain(v):
    return list(v) if isinstance(v, (tuple, list)) else v


def _short(v) -> str:
    s = repr(_plain(v))
    return s if len(s) < 160 else s[:157] + "..."


def plot_learning_curve(rows: list[dict], path: str | Path, title: str = "", labels: dict | None = None,
                        length_points: dict[str, list[tuple[float, float]]] | None = None) -> Path:
    """A PNG of mean episode return and length against environment steps (one line per run in ``labels``:
    ``{label: rows}``; else the single run ``rows``). ``length_points``: ``{label: [(step, seconds), ...]}`` drawn as
    markers on the length panel (e.g. evaluations of checkpoints)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = labels or {"run": rows}
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for label, rs in runs.items():
        rs = [r for r in rs if r.get("mean_return") is not None and not math.isnan(float(r["mean_return"]))]
        x = [r["global_step"] for r in rs]
        axes[0].plot(x, [r["mean_return"] for r in rs], label=label)
        axes[1].plot(x, [r["mean_length_s"] for r in rs], label=label)
    for (label, points), marker in zip((length_points or {}).items(), "ox^sv"):
        if points:
            axes[1].plot(*zip(*points), marker, ms=4, ls="none", label=label)
    axes[0].set(xlabel="environment steps", ylabel="mean episode return")
    axes[1].set(xlabel="environment steps", ylabel="mean episode length (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    handles = dict(zip(*reversed(axes[1].get_legend_handles_labels())))  # {label: handle}, every run and marker
    if len(handles) > 1:  # below the panels, where it hides no curve
        fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=2, fontsize=8, frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.06 * ((len(handles) + 1) // 2) if len(handles) > 1 else 0, 1, 1))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return atomic_write(path, buf.getvalue())


# ---- the loop ------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` did. ``rows``: the log rows (dicts with :data:`LOG_FIELDS`)."""

    out_dir: Path
    global_step: int
    updates: int
    seconds: float
    rows: tuple[dict, ...]

    @property
    def final(self) -> dict:
        return self.rows[-1] if self.rows else {}


def train(env_fns: Sequence[Callable[[], gym.Env]], config: PPOConfig, out_dir: str | Path, *,
          identity: dict | None = None, resume: bool = False, dt: float = 1.0,
          callback: Callable[[dict], None] | None = None) -> TrainResult:
    """Train a policy with PPO.

    Args:
        env_fns: ``config.num_envs`` picklable factories of Gymnasium environments with Box spaces.
        config: :class:`~rl.config.PPOConfig`.
        out_dir: run folder (created); holds the checkpoint and the logs.
        identity: what the policy controls, stored in and checked against the checkpoint.
        resume: continue from ``out_dir/checkpoint.pt`` (same identity required) up to ``config.total_steps``.
        dt: seconds per environment step (episode lengths are also logged in seconds).
        callback: called with each log row (progress bars).
    """
    if len(env_fns) != config.num_envs:
        raise ValueError(f"train: got {len(env_fns)} environment factories for num_envs = {config.num_envs}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path, csv_path, json_path = out / "checkpoint.pt", out / "log.csv", out / "log.json"
    torch.set_num_threads(config.torch_threads or os.cpu_count() or 1)
    torch.manual_seed(config.seed)
    np.random.seed(config.seed)

    pool = None
    try:
        doc = load_checkpoint(ckpt_path) if resume else None  # (its identity is checked below)
        start_update, global_step = (int(doc["update"]), int(doc["global_step"])) if doc is not None else (0, 0)
        # the collectors: environments and a policy copy, in this process or in worker processes
        pool = CollectorPool(env_fns, config.workers, config.seed + 1000 * start_update,
                             (config.hidden, config.init_log_std, config.normalize_obs))
        obs_dim = int(np.prod(pool.observation_space.shape))
        act_dim = int(np.prod(pool.action_space.shape))
        identity = {**(identity or {}), "obs_dim": obs_dim, "act_dim": act_dim}
        agent = Agent(obs_dim, act_dim, config.hidden, config.init_log_std, config.normalize_obs)
        optimizer = torch.optim.Adam(agent.parameters(), lr=config.learning_rate, eps=1e-5)
        rows = []
        if doc is not None:
            check_identity(doc, identity, ckpt_path)
            agent.load_state_dict(doc["model"])
            if doc.get("optimizer") is not None:
                optimizer.load_state_dict(doc["optimizer"])
            torch.set_rng_state(doc["torch_rng"])
            if json_path.exists():
                rows = [r for r in json.loads(json_path.read_text())["rows"] if r["update"] <= start_update]

        T, N = config.rollout_steps, config.num_envs
        t0 = time.perf_counter()
        for update in range(start_update + 1, config.num_updates + 1):
            if config.anneal_lr and config.desired_kl is None:  # (with desired_kl: adapted after every epoch)
                optimizer.param_groups[0]["lr"] = config.learning_rate * (1.0 - (update - 1) / config.num_updates)
            t_update = time.perf_counter()
            # 1. collect a rollout with the current policy (observation statistics frozen)
            ro = pool.collect(agent, T, config.gamma, config.seed, update)
            global_step += T * N
            advantages, returns = compute_gae(torch.as_tensor(ro.rewards), torch.as_tensor(ro.values),
                                              torch.as_tensor(ro.dones), torch.as_tensor(ro.last_values),
                                              config.gamma, config.gae_lambda)

            # 2. optimise the clipped objective for a few epochs of minibatches
            b_obs = torch.as_tensor(ro.obs).reshape(T * N, obs_dim)
            b_act = torch.as_tensor(ro.actions).reshape(T * N, act_dim)
            b_logp, b_adv = torch.as_tensor(ro.log_probs).reshape(-1), advantages.reshape(-1)
            b_ret, b_val = returns.reshape(-1), torch.as_tensor(ro.values).reshape(-1)
            stats_acc: dict[str, list[float]] = {}
            for _epoch in range(config.epochs):
                perm = torch.randperm(T * N)
                for start in range(0, T * N, config.minibatch_size):
                    mb = perm[start:start + config.minibatch_size]
                    _, new_logp, entropy, new_val = agent.act(b_obs[mb], b_act[mb])
                    loss, stats = ppo_loss(new_logp, b_logp[mb], b_adv[mb], new_val, b_val[mb], b_ret[mb],
                                           entropy, config.clip_coef, config.vf_coef, config.ent_coef,
                                           config.clip_vloss)
                    optimizer.zero_grad()
                    loss.backward()
                    nn.utils.clip_grad_norm_(agent.parameters(), config.max_grad_norm)
                    optimizer.step()
                    for k, v in stats.items():
                        stats_acc.setdefault(k, []).append(v)
                epoch_kl = float(np.mean(stats_acc["approx_kl"][-config.minibatches:]))
                if config.desired_kl is not None:
                    optimizer.param_groups[0]["lr"] = adapt_learning_rate(
                        optimizer.param_groups[0]["lr"], epoch_kl, config.desired_kl, config.learning_rate)
                if config.target_kl is not None and epoch_kl > config.target_kl:
                    break
            # 3. fold this rollout into the observation statistics (used from the next rollout on)
            if config.normalize_obs:
                agent.obs_rms.update(torch.as_tensor(ro.raw_obs.reshape(T * N, obs_dim)))

            elapsed = time.perf_counter() - t0
            row = {"update": update, "global_step": global_step, "seconds": round(elapsed, 3),
                   "steps_per_s": round(T * N / (time.perf_counter() - t_update), 1),
                   "episodes": len(ro.episode_returns),
                   "mean_return": float(np.mean(ro.episode_returns)) if ro.episode_returns else float("nan"),
                   "mean_length": float(np.mean(ro.episode_lengths)) if ro.episode_lengths else float("nan"),
                   "mean_length_s": (float(np.mean(ro.episode_lengths)) * dt if ro.episode_lengths
                                     else float("nan")),
                   "falls": ro.falls, "step_reward": float(ro.rewards.mean()),
                   **{k: ro.term_sums[k] / ro.term_counts[k] if ro.term_counts.get(k) else float("nan")
                      for k in TERM_KEYS},
                   **{k: float(np.mean(v)) for k, v in stats_acc.items()},
                   "learning_rate": optimizer.param_groups[0]["lr"]}
            rows.append(row)
            if callback is not None:
                callback(row)
            if update % config.checkpoint_every == 0 or update == config.num_updates:
                save_checkpoint(ckpt_path, agent, optimizer, update=update, global_step=global_step, config=config,
                                identity=identity)
                _write_logs(rows, csv_path, json_path)
        _write_logs(rows, csv_path, json_path)
        if rows:
            plot_learning_curve(rows, out / "learning_curve.png", title=str(identity.get("title", "")))
        return TrainResult(out, global_step, len(rows), time.perf_counter() - t0, tuple(rows))
    finally:
        if pool is not None:
            pool.close()


def _write_logs(rows: list[dict], csv_path: Path, json_path: Path) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(LOG_FIELDS), extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    atomic_write(csv_path, buf.getvalue())
    clean = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()} for r in rows]
    atomic_write(json_path, json.dumps({"fields": list(LOG_FIELDS), "rows": clean}, indent=1) + "\n")
