"""What one clip of a batch is (:class:`ClipTask`), what cleaning it produced (:class:`ClipOutcome`), and the
function every engine runs per clip (:func:`clean_clip`).

:func:`clean_clip` writes nothing to the output directory: it returns the bytes of the clip's output files and the
parent process (the only writer) commits them atomically. That keeps outputs whole when a worker is killed, lets a Ray
cluster without a shared file system return results, and makes the engines produce the same bytes.
"""
from __future__ import annotations

import dataclasses
import errno
import hashlib
import importlib
import json
import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

__all__ = ["ClipTask", "ClipOutcome", "clean_clip", "config_digest", "file_digest", "REASONS", "DEFAULT_CLEANER",
           "OUTPUT_SUFFIXES"]

#: The cleaner a batch runs per clip unless told otherwise: ``"module:function"``, resolved in the worker.
DEFAULT_CLEANER = "trajopt:clean"

#: Output file name suffixes of a clip, by kind: ``<stem><suffix>`` in the output directory.
OUTPUT_SUFFIXES: Mapping[str, str] = {"motion": ".txt", "metrics": ".metrics.json", "report": ".report.html"}

#: Failure reasons recorded in the manifest (``status == "failed"``), with what they mean.
REASONS: Mapping[str, str] = {
    "read_error": "the input file could not be read (missing, unreadable, a directory)",
    "format_error": "the input is not a motion file of a known format, or its content is invalid",
    "duplicate_output": "two inputs map to the same output name",
    "output_not_writable": "the output directory cannot be written",
    "unconverged": "the solver stopped without converging (iteration limit, infeasible, failed)",
    "solve_error": "the cleaner raised an error",
    "timeout": "the clip ran past the per-clip time limit and its worker was killed",
    "worker_lost": "the worker process died every time it ran this clip",
    "disk_full": "writing an output failed: no space left on the device",
    "write_error": "writing an output failed",
    "error": "an unexpected error",
}


@dataclass(frozen=True)
class ClipTask:
    """One clip to clean (picklable; sent to workers).

    Attributes:
        index: position of the clip in the batch (0-based).
        input: absolute path of the input motion file.
        stem: output base name; outputs are ``<stem>.txt``, ``<stem>.metrics.json`` (and ``<stem>.report.html``).
        config: the cleaner's configuration (a ``trajopt.CleanConfig``) or ``None`` for its defaults.
        report: write a per-clip HTML report.
        cleaner: ``"module:function"`` of the per-clip cleaner, ``clean(motion, config=...)``; it returns a result
            with ``motion``, ``status`` (``"converged"`` on success), ``contacts``, ``ground`` (as
            ``trajopt.clean``), or a cleaned :class:`~motionfix.Motion` (filter cleaners).
        reader_options: ``(name, value)`` pairs of :func:`motionfix.load` options for the input (``format``,
            ``track``, ``fps``, ``focal_length``).
        output_format: the writer's format (:func:`data_formats.writable_formats`); ``None``: DeepMimic ``.txt``.
    """

    index: int
    input: str
    stem: str
    config: Any = None
    report: bool = False
    cleaner: str = DEFAULT_CLEANER
    reader_options: tuple[tuple[str, Any], ...] = ()
    output_format: str | None = None

    def file_names(self) -> dict[str, str]:
        """Output file names by kind (``motion``, ``metrics``, and ``report`` if asked)."""
        kinds = ("motion", "metrics", "report") if self.report else ("motion", "metrics")
        suffixes = dict(OUTPUT_SUFFIXES)
        if self.output_format is not None:
            from data_formats import writable_formats

            suffixes["motion"] = writable_formats()[self.output_format]
        return {k: self.stem + suffixes[k] for k in kinds}


@dataclass(frozen=True)
class ClipOutcome:
    """What cleaning one clip gave.

    Attributes:
        status: ``"ok"`` or ``"failed"``.
        reason: for failures, a key of :data:`REASONS`; ``None`` when ok.
        error: one-line description of the failure (names the file), ``None`` when ok.
        clean_status: the cleaner's own status (``"converged"``, ``"iteration_limit"``, ...), if it ran.
        metrics: ``{"before": {name: value}, "after": {name: value}}`` (``motionfix.metrics`` names and units).
        files: output kind -> file content (bytes), written by the parent; for failures empty, except the report of
            a solve that did not converge when reports were asked for (it says why no motion was written).
        seconds: wall time of the clip in its worker, s.
        cpu_seconds: CPU time of the worker process on the clip, s (less than ``seconds`` when the CPU was shared).
        frames: number of frames of the input (0 if it could not be read).
        warnings: the cleaner's warnings.
        attempts: how many times the clip was started (more than 1 after a worker was lost).
    """

    status: str
    reason: str | None = None
    error: str | None = None
    clean_status: str | None = None
    metrics: Mapping[str, Mapping[str, float | None]] = field(default_factory=dict)
    files: Mapping[str, bytes] = field(default_factory=dict)
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    frames: int = 0
    warnings: tuple[str, ...] = ()
    attempts: int = 1

    @classmethod
    def failure(cls, reason: str, error: str, **kwargs) -> "ClipOutcome":
        if reason not in REASONS:
            raise ValueError(f"unknown failure reason {reason!r}; known: {', '.join(REASONS)}")
        return cls(status="failed", reason=reason, error=error, **kwargs)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def file_digest(path: str | Path) -> str:
    """SHA-256 hex digest of a file's content."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _jsonable(v):
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, Path):
        return str(v)
    if hasattr(v, "tolist"):  # numpy scalars and arrays
        return _jsonable(v.tolist())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def config_digest(config, cleaner: str = DEFAULT_CLEANER, report: bool = False,
                  reader_options: tuple[tuple[str, Any], ...] = (), output_format: str | None = None) -> str:
    """SHA-256 of everything besides the input that decides a clip's outputs: cleaner, its config, report flag, the
    reader options and the output format, and the motionfix version. A change of any of them makes earlier outputs
    out of date (reader options and output format enter only where given, so earlier digests stay valid)."""
    from motionfix._version import __version__

    doc = {"cleaner": cleaner, "config": _jsonable(config), "config_type": type(config).__qualname__,
           "report": bool(report), "motionfix": __version__, "files": _config_file_digests(config)}
    if reader_options:
        doc["reader_options"] = _jsonable(dict(reader_options))
    if output_format is not None:
        doc["output_format"] = output_format
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


#: config fields that name files whose *contents* decide the outputs (contact overrides, a terrain mesh)
_CONFIG_FILE_FIELDS = ("contacts_file", "terrain")


def _config_file_digests(config) -> dict[str, str | None]:
    """Field -> SHA-256 of the file a config field names (``None`` if it names none or the file is missing), so that
    editing a contacts file or a terrain mesh makes earlier outputs out of date, not only renaming it."""
    out: dict[str, str | None] = {}
    for name in _CONFIG_FILE_FIELDS:
        value = getattr(config, name, None)
        if value:
            p = Path(value)
            out[name] = file_digest(p) if p.is_file() else None
    return out


def _resolve(spec: str):
    module, _, name = spec.partition(":")
    if not module or not name:
        raise ValueError(f"cleaner must be 'module:function', got {spec!r}")
    return getattr(importlib.import_module(module), name)


def _dumps(doc) -> bytes:
    return (json.dumps(_jsonable(doc), indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def clean_clip(task: ClipTask) -> ClipOutcome:
    """Clean one clip: load it, run the cleaner, measure before/after, and return the output files' bytes.

    Never raises for a bad clip: failures come back as a ``"failed"`` :class:`ClipOutcome` naming the file and reason.
    Runs in a worker process (or a Ray task); writes only to a private temporary directory.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        outcome = _clean_clip(task, t0)
    except Exception as e:  # a bug or an unforeseen error in one clip must not stop the batch
        outcome = ClipOutcome.failure("error", f"{task.input}: {type(e).__name__}: {e}",
                                      seconds=time.perf_counter() - t0)
    return dataclasses.replace(outcome, cpu_seconds=time.process_time() - c0)


def _clean_clip(task: ClipTask, t0: float) -> ClipOutcome:
    from motionfix.errors import FormatError, SolveError
    from motionfix.io import load
    from motionfix.motion import Motion

    def elapsed():
        return time.perf_counter() - t0

    try:
        options = dict(task.reader_options)
        motion = load(task.input, options.pop("format", None), **options)
    except FormatError as e:
        return ClipOutcome.failure("format_error", str(e), seconds=elapsed())
    except OSError as e:
        return ClipOutcome.failure("read_error", f"{task.input}: {e.strerror or e}", seconds=elapsed())
    except ValueError as e:
        return ClipOutcome.failure("format_error", f"{task.input}: {e}", seconds=elapsed())
    frames = motion.n_frames

    clean = _resolve(task.cleaner)
    try:
        result = clean(motion, config=task.config) if task.config is not None else clean(motion)
    except SolveError as e:
        return ClipOutcome.failure("unconverged" if e.status != "failed" else "solve_error",
                                   f"{task.input}: {e}", clean_status=e.status, seconds=elapsed(), frames=frames,
                                   files=_diagnostic_report(task, motion, e.result))
    except (ValueError, RuntimeError, ArithmeticError) as e:
        return ClipOutcome.failure("solve_error", f"{task.input}: {type(e).__name__}: {e}", seconds=elapsed(),
                                   frames=frames)
    if isinstance(result, Motion):
        cleaned, status, contacts, ground, warnings = result, "converged", None, None, ()
    else:
        cleaned, status = result.motion, result.status
        contacts, ground = getattr(result, "contacts", None), getattr(result, "ground", None)
        warnings = tuple(getattr(result, "warnings", ()))
    if status != "converged":
        files = _diagnostic_report(task, motion, result)
        return ClipOutcome.failure("unconverged", f"{task.input}: cleaner stopped with status {status!r}; no motion "
                                   "written" + (" (the report says why)" if files else ""), clean_status=status,
                                   seconds=elapsed(), frames=frames, warnings=warnings, files=files)

    from motionfix.metrics import evaluate

    metrics = {"before": evaluate(motion, contacts=contacts, ground=ground),
               "after": evaluate(cleaned, contacts=contacts, ground=ground)}
    metrics = {k: {n: (float(v) if v is not None and math.isfinite(float(v)) else None) for n, v in d.items()}
               for k, d in metrics.items()}
    try:
        files = _render_files(task, motion, cleaned, result)
    except OSError as e:  # the worker's temporary directory is full or unwritable
        full = e.errno in (errno.ENOSPC, errno.EDQUOT)
        return ClipOutcome.failure("disk_full" if full else "write_error",
                                   f"{task.input}: writing the outputs in a temporary directory failed: "
                                   f"{e.strerror or e}", clean_status=status, seconds=elapsed(), frames=frames)
    names = task.file_names()
    doc = {"input": task.input, "output": names["motion"], "frames": frames, "fps": motion.fps,
           "cleaner": task.cleaner, "clean_status": status, "warnings": list(warnings), "metrics": metrics}
    objective = getattr(result, "objective", None)
    if objective:
        doc["objective"] = dict(objective)
    if contacts is not None and hasattr(contacts, "to_dict"):
        doc["contacts"] = contacts.to_dict()
    files["metrics"] = _dumps(doc)
    return ClipOutcome(status="ok", clean_status=status, metrics=metrics, files=files, seconds=elapsed(),
                       frames=frames, warnings=warnings)


def _diagnostic_report(task: ClipTask, motion, result) -> dict[str, bytes]:
    """``{"report": bytes}``: with ``--report``, the report of a solve that did not converge (status, solver
    diagnostics, warnings: why no motion was written), as ``motionfix clean --report`` writes it; else ``{}``."""
    if not task.report or result is None or not hasattr(result, "status"):
        return {}
    try:
        with tempfile.TemporaryDirectory(prefix="motionfix-batch-") as tmp:
            return {"report": _report_bytes(Path(tmp), task, motion, None, result)}
    except Exception:  # noqa: BLE001 - a diagnostic page must never turn a recorded failure into a crash
        return {}


def _report_bytes(tmp: Path, task: ClipTask, motion, cleaned, result) -> bytes:
    """The clip's HTML report (``cleaned`` ``None``: the report of a failed result), made in ``tmp``."""
    from motionfix import report
    from motionfix.motion import Motion

    rp = tmp / task.file_names()["report"]
    report.write(motion, cleaned, rp, result=None if isinstance(result, Motion) else result)
    return rp.read_bytes()


def _render_files(task: ClipTask, motion, cleaned, result) -> dict[str, bytes]:
    """The cleaned motion file (and the report) as bytes, made in a private temporary directory."""
    from motionfix.io import save

    names = task.file_names()
    files: dict[str, bytes] = {}
    with tempfile.TemporaryDirectory(prefix="motionfix-batch-") as tmp:
        out = Path(tmp) / names["motion"]
        save(cleaned, out, format=task.output_format)
        files["motion"] = out.read_bytes()
        if task.report:
            files["report"] = _report_bytes(Path(tmp), task, motion, cleaned, result)
    return files
