"""The scoreboard: corrupt clean clips, clean them with every cleaner, score them (``motionfix bench``).

**Ground-truth mode** (:func:`bench`): every clip (default: the 15 DeepMimic clips shipped with PyBullet; any file a
reader accepts may be added) is resampled to 30 fps (the rate the noise model and the published VIBE errors refer to),
corrupted with :func:`motionfix.noise.corrupt` for each seed, cleaned by each cleaner, and scored with
:func:`motionfix.metrics.evaluate` against the clean clip (contacts detected once on the clean clip, level ground
``y = 0``). **Estimates mode** (:func:`bench_estimates`): real estimates without ground truth are cleaned and scored on
the no-ground-truth metrics (ground estimated once from each input, contacts detected on each output).

A cleaner is any ``Motion -> Motion`` callable (:data:`CLEANERS`: the baselines of :mod:`motionfix.baselines` and
``"trajopt"``, which imports the optimizer lazily and maps to ``trajopt.clean(motion).motion``; a status other than
``"converged"`` counts as failed). A run **fails** when the cleaner raises, returns something that is not a
:class:`Motion` of the same skeleton, frame count and fps, or yields a non-finite metric. A cleaner row shows metrics
only when all its runs succeeded; otherwise it says ``failed`` with the first reason (nothing is silently scored).

Per cleaner the table shows the mean of every metric over runs, the throughput (frames cleaned per second of cleaning
wall time, metrics excluded) and the peak Python/numpy heap during a clean (``tracemalloc``; memory allocated inside
native solvers such as IPOPT is not counted). The ``(clean reference)`` row scores the clean clips themselves.
"""
from __future__ import annotations

import math
import time
import tracemalloc
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from motionfix.metrics import METRICS, evaluate
from motionfix.motion import Motion

__all__ = ["CLEANERS", "Cleaner", "RunRecord", "CleanerRow", "BenchResult", "bench", "bench_estimates",
           "get_cleaner", "register_cleaner", "load_clips", "run_cleaner", "CleanerFailure", "BENCH_FPS",
           "REFERENCE_ROW"]

Cleaner = Callable[[Motion], Motion]
#: Frame rate every ground-truth clip is resampled to before corruption, Hz.
BENCH_FPS: float = 30.0
#: Name of the row that scores the clean clips themselves.
REFERENCE_ROW: str = "(clean reference)"


class CleanerFailure(RuntimeError):
    """A cleaner's output cannot be scored (it raised, or returned the wrong thing).

    ``seconds`` is how long the cleaner ran before the failure showed (0 if unknown)."""

    def __init__(self, message: str, seconds: float = 0.0):
        super().__init__(message)
        self.seconds = seconds


def _trajopt(motion: Motion) -> Motion:
    """``trajopt.clean(motion).motion``; raises :class:`~motionfix.errors.SolveError` unless it converged."""
    import trajopt

    from motionfix.errors import SolveError

    result = trajopt.clean(motion)
    if result.status != "converged":
        raise SolveError(f"trajopt did not converge (status {result.status!r})", status=result.status, result=result)
    return result.motion


def _baseline_cleaners() -> dict[str, Cleaner]:
    from motionfix.baselines import BASELINES

    return dict(BASELINES)


#: name -> cleaner. The baselines, then ``"trajopt"`` (imported only when it runs).
CLEANERS: dict[str, Cleaner] = {**_baseline_cleaners(), "trajopt": _trajopt}


def register_cleaner(name: str, cleaner: Cleaner) -> None:
    """Add (or replace) a cleaner under ``name``."""
    if not callable(cleaner):
        raise TypeError(f"cleaner {name!r} must be callable (Motion -> Motion)")
    CLEANERS[name] = cleaner


def get_cleaner(name: str) -> Cleaner:
    try:
        return CLEANERS[name]
    except KeyError:
        raise KeyError(f"unknown cleaner {name!r}; known: {', '.join(CLEANERS)}") from None


# ---- records ------------------------------------------------------------------------------------------------------
@dataclass
class RunRecord:
    """One cleaner on one clip (and seed).

    Attributes:
        cleaner, clip: names. seed: noise seed (``None`` in estimates mode).
        ok: True if it was scored; ``error`` says why not.
        metrics: metric name -> value (empty when failed).
        frames: frames in the clip. seconds: cleaning wall time, s. peak_mb: peak traced heap while cleaning, MB.
        notes: what the cleaner said it assumed or adapted (new ``metadata["assumptions"]`` entries, e.g. a filter
            window shrunk for a short clip).
    """

    cleaner: str
    clip: str
    seed: int | None
    ok: bool
    error: str = ""
    metrics: dict[str, float] = field(default_factory=dict)
    frames: int = 0
    seconds: float = 0.0
    peak_mb: float = 0.0
    notes: tuple[str, ...] = ()


@dataclass
class CleanerRow:
    """Aggregate of one cleaner's runs: mean metrics (only if every run succeeded), throughput, peak memory."""

    cleaner: str
    runs: int
    failures: int
    first_error: str
    metrics: dict[str, float]
    frames_per_s: float
    peak_mb: float

    @property
    def ok(self) -> bool:
        return self.failures == 0 and self.runs > 0

    @property
    def status(self) -> str:
        if self.ok:
            return "ok"
        return f"failed {self.failures}/{self.runs}: {self.first_error}"


@dataclass
class BenchResult:
    """Everything a bench run produced. ``mode`` is ``"ground_truth"`` or ``"estimates"``."""

    mode: str
    rows: list[CleanerRow]
    runs: list[RunRecord]
    clips: list[str]
    seeds: int
    level: float
    fps: float | None
    seconds: float
    noise: str = "calibrated"

    def row(self, cleaner: str) -> CleanerRow:
        for r in self.rows:
            if r.cleaner == cleaner:
                return r
        raise KeyError(f"no row for cleaner {cleaner!r}")

    def metric_names(self) -> list[str]:
        present = {k for r in self.rows for k in r.metrics}
        return [k for k in METRICS if k in present]

    def calibration_line(self) -> str:
        """The noise model's calibration as achieved here (identity row vs. the targets), or ``""``."""
        from motionfix.noise import CALIBRATION

        if self.mode != "ground_truth" or self.noise != "calibrated":
            return ""
        try:
            ident = self.row("identity")
        except KeyError:
            return ""
        if not ident.ok:
            return ""
        parts = [f"{METRICS[k].label} {ident.metrics[k]:.1f} {METRICS[k].unit} (target {v:g})"
                 for k, v in CALIBRATION.items() if k in ident.metrics]
        return f"Noise calibration (identity row, level {self.level:g}, {self.fps:g} fps): " + ", ".join(parts)

    def to_markdown(self) -> str:
        """A markdown table: one row per cleaner, every metric, frames/s and peak memory."""
        names = self.metric_names()
        head = ["cleaner", "status"] + [f"{METRICS[k].label} [{METRICS[k].unit}]" for k in names] + [
            "frames/s", "peak MB"]
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(names) + 2)) + "|"]
        for r in self.rows:
            vals = [_fmt(r.metrics.get(k)) if r.ok else "-" for k in names]
            fps = "-" if r.cleaner == REFERENCE_ROW or not r.ok else _fmt(r.frames_per_s)
            mem = "-" if r.cleaner == REFERENCE_ROW or not r.ok else f"{r.peak_mb:.1f}"
            lines.append("| " + " | ".join([r.cleaner, r.status.replace("|", "/")] + vals + [fps, mem]) + " |")
        what = (f"{len(self.clips)} clips x {self.seeds} seed(s), {self.noise} noise model at level {self.level:g}, "
                f"{self.fps:g} fps"
                if self.mode == "ground_truth" else f"{len(self.clips)} estimate file(s), no ground truth")
        out = [f"motionfix bench ({self.mode}): {what}; {self.seconds:.1f} s", "", *lines]
        cal = self.calibration_line()
        if cal:
            out += ["", cal]
        notes: dict[tuple[str, str], int] = {}
        for u in self.runs:
            for n in u.notes:
                notes[(u.cleaner, n)] = notes.get((u.cleaner, n), 0) + 1
        if notes:
            out += ["", "Cleaner notes (adaptations to short clips and the like):", ""]
            out += [f"- {c}: {n} ({k} run{'s' if k > 1 else ''})" for (c, n), k in notes.items()]
        return "\n".join(out) + "\n"

    def to_dict(self) -> dict:
        """JSON-ready dict: settings, rows (aggregates), runs (every clip), metric descriptions."""
        return {
            "mode": self.mode, "noise": self.noise, "clips": self.clips, "seeds": self.seeds, "level": self.level,
            "fps": self.fps,
            "seconds": self.seconds, "calibration": self.calibration_line(),
            "metrics": {k: {"label": METRICS[k].label, "unit": METRICS[k].unit,
                            "lower_is_better": METRICS[k].lower_is_better,
                            "description": METRICS[k].description} for k in self.metric_names()},
            "rows": [{"cleaner": r.cleaner, "status": r.status, "ok": r.ok, "runs": r.runs, "failures": r.failures,
                      "metrics": {k: _json_float(v) for k, v in r.metrics.items()},
                      "frames_per_s": _json_float(r.frames_per_s), "peak_mb": _json_float(r.peak_mb)}
                     for r in self.rows],
            "runs": [{"cleaner": u.cleaner, "clip": u.clip, "seed": u.seed, "ok": u.ok, "error": u.error,
                      "frames": u.frames, "seconds": u.seconds, "peak_mb": u.peak_mb, "notes": list(u.notes),
                      "metrics": {k: _json_float(v) for k, v in u.metrics.items()}} for u in self.runs],
        }


def _fmt(v) -> str:
    if v is None or not np.isfinite(v):
        return "-"
    a = abs(v)
    if a >= 1000:
        return f"{v:.0f}"
    if a >= 10:
        return f"{v:.1f}"
    if a >= 0.1 or a == 0:
        return f"{v:.2f}"
    return f"{v:.3f}"


def _json_float(v):
    return None if v is None or not math.isfinite(v) else float(v)


# ---- running --------------------------------------------------------------------------------------------------------
def run_cleaner(cleaner: Cleaner, motion: Motion) -> tuple[Motion, float, float]:
    """Clean ``motion``; returns ``(cleaned, seconds, peak_mb)`` or raises :class:`CleanerFailure` saying why."""
    started_tracing = not tracemalloc.is_tracing()
    if started_tracing:
        tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    t0 = time.perf_counter()
    error = None
    try:
        out = cleaner(motion)
    except Exception as e:  # noqa: BLE001 - any exception of a cleaner is a failed run
        error = e
    finally:
        seconds = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
        if started_tracing:
            tracemalloc.stop()
    if error is not None:
        raise CleanerFailure(f"raised {type(error).__name__}: {error}", seconds) from error
    peak_mb = max(peak - base, 0) / 2 ** 20
    problem = None
    if not isinstance(out, Motion):
        problem = f"returned {type(out).__name__}, not a Motion"
    elif out.n_frames != motion.n_frames:
        problem = f"returned {out.n_frames} frames for a {motion.n_frames}-frame input"
    elif abs(out.fps - motion.fps) > 1e-6 * motion.fps:
        problem = f"returned {out.fps:g} fps for a {motion.fps:g} fps input"
    elif out.skeleton != motion.skeleton:
        problem = "returned a motion of another skeleton"
    elif not all(np.all(np.isfinite(a)) for a in [out.root_position, out.root_rotation,
                                                   *out.joint_rotations.values()]):
        problem = "returned non-finite poses"
    if problem is not None:
        raise CleanerFailure(problem, seconds)
    return out, seconds, peak_mb


def _new_notes(before: Motion, after: Motion) -> tuple[str, ...]:
    """The ``metadata["assumptions"]`` entries a cleaner added."""
    old = set(before.metadata.get("assumptions", ()))
    return tuple(a for a in after.metadata.get("assumptions", ()) if a not in old)


def _run(name: str, cleaner: Cleaner, clip: str, seed: int | None, motion: Motion, **score) -> RunRecord:
    """Clean ``motion`` with one cleaner and score it (``score`` goes to :func:`_score`); a failure is recorded in
    the returned record, never scored."""
    rec = RunRecord(name, clip, seed, False, frames=motion.n_frames)
    try:
        out, rec.seconds, rec.peak_mb = run_cleaner(cleaner, motion)
        rec.notes = _new_notes(motion, out)
        rec.metrics = _score(out, **score)
        rec.ok = True
    except CleanerFailure as e:
        rec.error = str(e)
        rec.seconds = rec.seconds or e.seconds
    return rec


def _score(out: Motion, **kwargs) -> dict[str, float]:
    """:func:`evaluate` of a cleaner's output; a scoring error or a non-finite value is the cleaner's failure."""
    try:
        with np.errstate(all="ignore"):
            metrics = evaluate(out, **kwargs)
    except Exception as e:  # noqa: BLE001 - e.g. SVD or NNLS on absurd poses
        raise CleanerFailure(f"output could not be scored ({type(e).__name__}: {e}); non-finite or absurd poses") \
            from e
    bad = [k for k, v in metrics.items() if not np.isfinite(v)]
    if bad:
        raise CleanerFailure(f"non-finite metric {bad[0]} ({metrics[bad[0]]})")
    return dict(metrics)


def load_clips(clips: Iterable[str | Path] | None = None, fps: float | None = BENCH_FPS) -> list[tuple[str, Motion]]:
    """``(name, motion)`` for shipped clip names (``walk``, ``example:walk``) or files, resampled to ``fps``."""
    from motionfix.io import example_clips, example_path, load
    from motionfix.resample import resample

    names = list(example_clips()) if clips is None else [str(c) for c in clips]
    shipped = set(example_clips())
    out = []
    for c in names:
        key = c[len("example:"):] if c.startswith("example:") else c
        m = load(example_path(key)) if key in shipped else load(c)
        if fps is not None and abs(m.fps - fps) > 1e-3:
            m = resample(m, fps)
        out.append((key if key in shipped else Path(c).name, m))
    if not out:
        raise ValueError("no clips to benchmark")
    return out


def _aggregate(name: str, runs: list[RunRecord]) -> CleanerRow:
    failures = [r for r in runs if not r.ok]
    good = [r for r in runs if r.ok]
    keys = [k for k in METRICS if good and all(k in r.metrics for r in good)]
    metrics = {k: float(np.mean([r.metrics[k] for r in good])) for k in keys} if not failures else {}
    secs = sum(r.seconds for r in good)
    frames = sum(r.frames for r in good)
    return CleanerRow(name, len(runs), len(failures), failures[0].error if failures else "", metrics,
                      frames / secs if secs > 0 else float("inf"), max([r.peak_mb for r in good], default=0.0))


def _cleaners(cleaners: Sequence[str] | Mapping[str, Cleaner] | None) -> dict[str, Cleaner]:
    from motionfix.baselines import BASELINES

    if cleaners is None:
        return dict(BASELINES)
    if isinstance(cleaners, Mapping):
        return dict(cleaners)
    return {n: get_cleaner(n) for n in cleaners}


def bench(cleaners: Sequence[str] | Mapping[str, Cleaner] | None = None, clips=None, seeds: int = 1,
          level: float = 1.0, fps: float = BENCH_FPS, *, noise: str = "calibrated", reference: bool = True,
          show_progress: bool = False) -> BenchResult:
    """Ground-truth mode (see the module docstring).

    Args:
        cleaners: names in :data:`CLEANERS`, or a ``{name: cleaner}`` mapping; default all baselines.
        clips: shipped clip names or motion files (default: all shipped clips).
        seeds: number of noise seeds per clip (seeds ``0 .. seeds-1``).
        level: noise level (:func:`motionfix.noise.corrupt`).
        fps: resample every clip to this rate first.
        noise: the noise model (:data:`motionfix.noise.NOISE_MODELS`: ``"calibrated"``, the one calibrated to
            VIBE's errors, or ``"independent"``, a second one of another structure).
        reference: add the ``(clean reference)`` row.
        show_progress: show a progress bar on a terminal.
    """
    from motionfix.contacts import detect_contacts
    from motionfix.ground import PlaneGround
    from motionfix.noise import get_noise_model
    from motionfix.progress import Progress

    corrupt = get_noise_model(noise)
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    table = _cleaners(cleaners)
    t_start = time.perf_counter()
    loaded = load_clips(clips, fps)
    ground = PlaneGround.flat(0.0)
    runs: dict[str, list[RunRecord]] = {n: [] for n in table}
    ref_runs: list[RunRecord] = []
    total = len(loaded) * seeds * len(table)
    bar = Progress(total, "bench")
    bar.show = bar.show and show_progress
    with bar:
        for clip_name, gt in loaded:
            contacts = detect_contacts(gt, ground)
            if reference:
                ref_runs.append(RunRecord(REFERENCE_ROW, clip_name, None, True,
                                          metrics=evaluate(gt, gt, contacts=contacts, ground=ground),
                                          frames=gt.n_frames))
            for seed in range(seeds):
                noisy = corrupt(gt, seed=seed, level=level)
                for name, cleaner in table.items():
                    runs[name].append(_run(name, cleaner, clip_name, seed, noisy,
                                           ground_truth=gt, contacts=contacts, ground=ground))
                    bar.advance(1, info=f"{clip_name} {name}")
    rows = ([_aggregate(REFERENCE_ROW, ref_runs)] if reference else []) + [_aggregate(n, r) for n, r in runs.items()]
    all_runs = ref_runs + [r for rs in runs.values() for r in rs]
    return BenchResult("ground_truth", rows, all_runs, [c for c, _ in loaded], seeds, float(level), float(fps),
                       time.perf_counter() - t_start, noise)


def bench_estimates(files: Sequence[str | Path], cleaners: Sequence[str] | Mapping[str, Cleaner] | None = None,
                    *, show_progress: bool = False) -> BenchResult:
    """Estimates mode: clean real estimates (any file a reader accepts) and score the no-ground-truth metrics.

    The ground is estimated once per input (:func:`motionfix.contacts.estimate_ground`) and shared by all cleaners;
    contacts are detected on each cleaned motion against it.
    """
    from motionfix.contacts import estimate_ground
    from motionfix.io import load
    from motionfix.progress import Progress

    table = _cleaners(cleaners)
    if not files:
        raise ValueError("bench_estimates needs at least one estimate file")
    t_start = time.perf_counter()
    runs: dict[str, list[RunRecord]] = {n: [] for n in table}
    names = []
    bar = Progress(len(files) * len(table), "bench")
    bar.show = bar.show and show_progress
    with bar:
        for f in files:
            motion = load(f)
            name = Path(str(f)).name
            names.append(name)
            ground, _ = estimate_ground(motion)
            for cname, cleaner in table.items():
                runs[cname].append(_run(cname, cleaner, name, None, motion, ground=ground))
                bar.advance(1, info=f"{name} {cname}")
    rows = [_aggregate(n, r) for n, r in runs.items()]
    return BenchResult("estimates", rows, [r for rs in runs.values() for r in rs], names, 0, 0.0, None,
                       time.perf_counter() - t_start)
