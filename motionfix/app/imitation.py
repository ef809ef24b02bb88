"""Imitation of an estimate: the reference made from it, raw or cleaned, then PPO on it (``motionfix imitate
ESTIMATE [--clean] --steps N --out RUN``, and ``benchmarks/bench_rl_real.py``).

A *raw* reference is the estimate as its reader gives it (retargeted onto the DeepMimic humanoid), moved vertically so
that the ground fitted to its own stance points is the floor ``y = 0`` (:func:`place_on_floor`, the same placement
``trajopt.clean`` applies before it cleans), and nothing else. A *cleaned* reference is ``trajopt.clean`` of the
estimate, written as ``motionfix clean`` writes it (:func:`clean_reference`). This module is on the application floor:
it imports both ``trajopt`` and ``rl``.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

import motionfix as mf
from motionfix import Motion
from motionfix.fileio import atomic_write

__all__ = ["place_on_floor", "clean_reference", "imitate_estimate"]


def place_on_floor(motion: Motion) -> tuple[Motion, dict]:
    """``motion`` moved vertically so that the level ground fitted to its stance points
    (:func:`motionfix.contacts.estimate_ground`) is the floor ``y = 0``; and ``{"offset_m", "notes"}``. A tilted fit
    leaves the motion where it is (a note says so), as ``trajopt.clean`` does."""
    from motionfix.contacts import ContactConfig, estimate_ground
    from trajopt.problem import ground_plane

    ground, notes = estimate_ground(motion, ContactConfig())
    normal, offset = ground_plane(ground)
    if not np.allclose(normal, [0.0, 1.0, 0.0], atol=1e-9):
        return motion, {"offset_m": 0.0, "notes": [*notes, "the fitted ground is tilted: the motion was not moved"]}
    return motion.translated([0.0, -float(offset), 0.0]), {"offset_m": -float(offset), "notes": list(notes)}


def clean_reference(motion: Motion, out_dir: str | Path, config=None, *, name: str = "cleaned",
                    report: bool = True) -> tuple[Motion, dict]:
    """``trajopt.clean`` of ``motion`` (``config``: a :class:`trajopt.CleanConfig`, default ``motionfix clean``'s),
    written as ``motionfix clean`` writes it: ``out_dir/NAME.txt`` (DeepMimic), ``NAME.txt.config.toml`` (the
    resolved config), ``NAME.txt.clean.json`` (the summary); with ``report`` also the quality report
    ``NAME.report.html`` and its metrics ``NAME.report.metrics.json``. Returns ``(cleaned motion, summary)``.

    Raises :class:`motionfix.errors.SolveError` for a solve that did not converge (after writing the report, which
    says why), as ``motionfix clean`` does without ``--allow-unconverged``."""
    import trajopt

    from .commands.clean import clean_to_files

    config = config if config is not None else trajopt.CleanConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    target = out / f"{name}.txt"
    _, summary = clean_to_files(motion, config, target, out / f"{name}.report.html" if report else None,
                                input_name=str(motion.metadata.get("source", "")))
    return mf.load(target), summary


def imitate_estimate(estimate: str | Path | Motion, out_dir: str | Path, *, clean: bool = True,
                     frames: tuple[int, int] | None = None, clean_config=None, env_config=None, ppo_config=None,
                     resume: bool = False, report: bool = True,
                     callback: Callable[[dict], None] | None = None):
    """``motionfix imitate ESTIMATE [--clean] --steps N --out RUN``: make the reference, then train on it.

    Args:
        estimate: a file any reader accepts (or ``example:NAME``), or a :class:`Motion`.
        out_dir: the run folder ``RUN``.
        clean: clean first (``trajopt.clean`` with ``clean_config``): ``RUN/cleaned.txt`` with its
            ``.config.toml`` and ``.clean.json`` and, with ``report``, ``RUN/cleaned.report.html``; else the raw
            estimate placed on the floor (:func:`place_on_floor`).
        frames: ``(start, stop)`` frames of the estimate to use.
        clean_config: :class:`trajopt.CleanConfig` (default: ``motionfix clean``'s).
        env_config, ppo_config: :class:`rl.EnvConfig` and :class:`rl.PPOConfig` (default: ``rl.imitate``'s,
            PD target velocities from the reference and :meth:`PPOConfig.imitation`).
        resume: continue the run in ``RUN`` from its checkpoint, on the reference it holds (nothing is cleaned
            again; ``estimate`` is not read).
        callback: ``rl.imitate``'s per-update callback.

    Returns:
        :class:`rl.ppo.TrainResult`.

    Raises:
        motionfix.errors.SolveError: the clean did not converge (its report, if asked for, is written).
        ValueError: the reference cannot be imitated (``rl.imitate``'s checks).
    """
    from rl.config import EnvConfig, PPOConfig
    from rl.imitate import imitate

    env_config = env_config if env_config is not None else EnvConfig(velocity_targets=True)
    ppo_config = ppo_config if ppo_config is not None else PPOConfig.imitation()
    out = Path(out_dir)
    if resume:
        return imitate(mf.load(out / "reference.txt"), out, env_config, ppo_config, resume=True, callback=callback)
    motion = estimate if isinstance(estimate, Motion) else mf.load(estimate)
    if frames is not None:
        start, stop = frames
        if not 0 <= start < stop <= motion.n_frames:
            raise ValueError(f"frames {start}:{stop} are outside the {motion.n_frames}-frame clip")
        motion = motion.slice(start, stop)
    if clean:
        reference, _ = clean_reference(motion, out, clean_config, name="cleaned", report=report)
    else:
        reference, placed = place_on_floor(motion)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write(out / "placed.json", json.dumps(placed, indent=2) + "\n")
    return imitate(reference, out, env_config, ppo_config, callback=callback)
