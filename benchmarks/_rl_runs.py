"""What the imitation benchmarks (``bench_rl_long``, ``bench_rl_real``) share about a run folder of ``rl.imitate``:
its log rows with the training time summed over the updates, and the per-update callback that evaluates checkpoints
from frame 0 (``RUN/evals.json``) and stops an invocation's share of a run.
"""
from __future__ import annotations

import json
from pathlib import Path

from motionfix.fileio import atomic_write
from rl.config import PPOConfig
from rl.imitate import evaluate

__all__ = ["CheckpointEvals", "EVAL_EPISODES", "StopRun", "log_rows"]

#: Deterministic episodes from frame 0 per checkpoint evaluation.
EVAL_EPISODES = 3


def log_rows(run: Path) -> list[dict]:
    """The log rows of a run folder (empty if none), each with ``global_step_delta`` and cumulative ``train_s``
    (training time summed over the updates, s: a resumed run counts only the time it trained)."""
    log = Path(run) / "log.json"
    if not log.exists():
        return []
    rows = json.loads(log.read_text())["rows"]
    prev, total = 0, 0.0
    for r in rows:
        r["global_step_delta"], prev = r["global_step"] - prev, r["global_step"]
        total += r["global_step_delta"] / max(r["steps_per_s"], 1e-9)
        r["train_s"] = total
    return rows


class StopRun(Exception):
    """Raised by :class:`CheckpointEvals` to end this invocation's share of a run (right after a checkpoint)."""


class CheckpointEvals:
    """``rl.imitate``'s per-update callback.

    Every ``eval_every`` updates (a multiple of ``ppo.checkpoint_every``; 0: never) the checkpoint on disk is run
    deterministically from frame 0 for :data:`EVAL_EPISODES` episodes; the rows go to ``RUN/evals.json`` (kept across
    resumes; called after the row's rate was measured, so evaluation time is not training time). :class:`StopRun` is
    raised after ``budget_s`` of training in this invocation or, with ``until_completed``, at the first evaluation
    that completes every episode (that checkpoint is then the run's).

    The row of update ``u`` comes before update ``u``'s checkpoint is written, so the checkpoint on disk then is the
    one of update ``u - 1``: that is the one evaluated, and a stop is made only where ``u - 1`` was a checkpoint (the
    work of update ``u`` is dropped; its log row is cut on resume). A resumed run (``start_update``) never stops
    before it has written a checkpoint of its own."""

    def __init__(self, run: Path, eval_every: int, ppo: PPOConfig, budget_s: float | None = None,
                 start_update: int = 0, until_completed: bool = False):
        if eval_every < 0 or eval_every % ppo.checkpoint_every:
            raise ValueError(f"eval_every must be a multiple of checkpoint_every={ppo.checkpoint_every}, "
                             f"got {eval_every}")
        self.run, self.eval_every, self.checkpoint_every = Path(run), eval_every, ppo.checkpoint_every
        self.batch, self.until_completed = ppo.batch_size, until_completed
        self.budget_s, self.start_update, self.spent_s = budget_s, start_update, 0.0
        self.path = self.run / "evals.json"
        self.rows = json.loads(self.path.read_text()) if self.path.exists() else []

    def __call__(self, row: dict) -> None:
        self.spent_s += self.batch / max(row["steps_per_s"], 1e-9)
        done = row["update"] - 1  # the checkpoint on disk was written after update `done`
        on_disk = done >= 1 and done % self.checkpoint_every == 0
        if (on_disk and self.eval_every and done % self.eval_every == 0
                and not any(e["update"] == done for e in self.rows)):
            ev = evaluate(self.run, episodes=EVAL_EPISODES, deterministic=True)  # nothing writes it between updates
            self.rows.append({"update": done, "global_step": row["global_step"] - self.batch,
                              "completed": ev.mean_completed, "frame0_s": ev.mean_episode_seconds,
                              "falls": ev.falls, "all_completed": ev.all_completed, "episodes": EVAL_EPISODES})
            atomic_write(self.path, json.dumps(self.rows, indent=1) + "\n")
            if self.until_completed and ev.all_completed:
                raise StopRun(f"{self.run.name}: update {done} completes {EVAL_EPISODES}/{EVAL_EPISODES} episodes "
                              "from frame 0")
        if self.budget_s is not None and on_disk and done > self.start_update and self.spent_s >= self.budget_s:
            raise StopRun(f"{self.run.name}: {self.spent_s / 3600:.2f} h of training in this invocation")
