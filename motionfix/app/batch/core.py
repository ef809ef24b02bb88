"""``clean_many``: plan a batch (inputs, output names, what is already done), run it on an engine, and record every
clip in the manifest as it finishes."""
from __future__ import annotations

import contextlib
import errno
import glob
import os
import signal
import stat
import tempfile
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Sequence

from motionfix.fileio import atomic_write

from .engines import Engine, make_engine
from .manifest import Manifest
from .tasks import DEFAULT_CLEANER, OUTPUT_SUFFIXES, ClipOutcome, ClipTask, config_digest, file_digest

__all__ = ["clean_many", "discover_inputs", "BatchResult", "MANIFEST_NAME", "INDEX_NAME"]

#: File name of the manifest in the output directory.
MANIFEST_NAME = "manifest.jsonl"
#: File name of the dataset-level report page in the output directory.
INDEX_NAME = "index.html"

_GLOB_CHARS = set("*?[")


def discover_inputs(spec: str | Path | Sequence[str | Path], exclude: Iterable[str | Path] = ()) -> list[Path]:
    """The input files a batch spec names, sorted within each item.

    Each item is a directory (its non-hidden files, not recursive), a glob pattern (``**`` recurses), or a file (kept
    even if it does not exist, so that it is recorded as unreadable). Paths under ``exclude`` (the output directory)
    are left out. A directory or pattern that matches nothing raises ``FileNotFoundError``.
    """
    items = [spec] if isinstance(spec, (str, Path)) else list(spec)
    skip = [Path(e).absolute() for e in exclude]
    out: list[Path] = []
    for item in items:
        s = str(item)
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if not q.name.startswith(".") and not q.is_dir())
            if not found:
                raise FileNotFoundError(f"{p}: directory has no files to clean")
        elif _GLOB_CHARS & set(s) and not p.exists():
            found = sorted(Path(q) for q in glob.glob(s, recursive=True) if not Path(q).is_dir())
            if not found:
                raise FileNotFoundError(f"{s}: pattern matches no files")
        else:
            found = [p]
        out.extend(q for q in found if not any(_is_under(q.absolute(), e) for e in skip))
    return out


def _is_under(p: Path, root: Path) -> bool:
    return p == root or root in p.parents


@dataclass
class BatchResult:
    """What a :func:`clean_many` run did.

    Attributes:
        out_dir: the output directory. manifest: path of the manifest. index: the dataset page (or ``None``).
        records: the latest manifest record of every input of the batch, in input order.
        ran: inputs cleaned (or attempted) in this run. skipped: inputs already up to date.
        skipped_failed: inputs that failed before with the same input and config (``retry_failed`` reruns them).
        seconds: wall time of the run, s. engine: engine name. workers: clips at once.
    """

    out_dir: Path
    manifest: Path
    index: Path | None
    records: list[dict[str, Any]]
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    skipped_failed: list[str] = field(default_factory=list)
    seconds: float = 0.0
    engine: str = "local"
    workers: int = 1

    @property
    def ok(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r["status"] == "ok"]

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r["status"] != "ok"]

    @property
    def clips_per_second(self) -> float:
        """Clips cleaned (or attempted) in this run per second of wall time."""
        return len(self.ran) / self.seconds if self.seconds > 0 else 0.0

    def summary(self) -> str:
        """A plain-text summary table (counts, failures with reasons, median metrics before/after)."""
        from .index import summary_table

        return summary_table(self)


@contextlib.contextmanager
def _deferred_interrupt():
    """Hold back Ctrl-C until the block ends, so that a clip's files and its manifest line land together."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda *a: caught.append(a))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught and callable(previous):
            previous(*caught[0])


def _stem(p: Path) -> str:
    name = p.name
    return name.rsplit(".", 1)[0] if "." in name.lstrip(".") else name


def _check_writable(d: Path) -> str | None:
    """``None`` if files can be created in ``d`` (made if missing), else why not."""
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".motionfix-write-test-", dir=d)
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        return f"{d}: output directory is not writable ({e.strerror or e})"
    return None


def _up_to_date(prev: dict, fp: dict, cfg: str, out_dir: Path, names: dict[str, str]) -> bool:
    if prev.get("status") != "ok" or prev.get("input_sha256") != fp["input_sha256"]:
        return False
    if prev.get("input_size") != fp["input_size"] or prev.get("config_sha256") != cfg:
        return False
    digests = prev.get("outputs_sha256") or {}
    if set(digests) != set(names):
        return False
    for kind, name in names.items():
        p = out_dir / name
        if not p.is_file() or file_digest(p) != digests[kind]:
            return False
    return True


def clean_many(paths: str | Path | Sequence[str | Path], out_dir: str | Path, config=None,
               engine: str | Engine = "local", *, workers: int | None = None, report: bool = False,
               retry_failed: bool = False, time_limit: float | None = 900.0, ray_address: str | None = None,
               cleaner: str = DEFAULT_CLEANER, manifest: str | Path | None = None, index: bool = True,
               show_progress: bool = True, reader_options: dict[str, Any] | None = None,
               output_format: str | None = None) -> BatchResult:
    """Clean many clips into ``out_dir``, resumably.

    Args:
        paths: a directory, glob pattern or file, or a list of them (see :func:`discover_inputs`).
        out_dir: output directory (created). Per clip: ``<stem>.txt`` (cleaned DeepMimic motion),
            ``<stem>.metrics.json`` (metrics before/after, cleaner status, contacts) and, with ``report``,
            ``<stem>.report.html``; for the batch: ``manifest.jsonl`` and ``index.html``.
        config: the cleaner's config (a ``trajopt.CleanConfig``, or the path of a TOML/JSON file of one), ``None``
            for its defaults.
        engine: ``"local"`` (process pool), ``"ray"``, ``"serial"``, or an :class:`Engine`.
        workers: clips at once (default: all CPUs; for Ray, the cluster's CPUs).
        report: write a per-clip HTML report (``motionfix.report``).
        retry_failed: also rerun clips that failed before with the same input and config (by default they are
            skipped and keep their failure record). Clips whose outputs are complete and up to date (same input
            size and SHA-256, same config, cleaner and version, output files present with their recorded SHA-256) are
            always skipped; new and changed inputs always run.
        time_limit: seconds one clip may run before its worker is killed and it is recorded as ``timeout``.
        ray_address: a running Ray cluster (engine ``"ray"``); ``None`` starts a local one for the run.
        cleaner: ``"module:function"`` run per clip (default ``trajopt:clean``).
        manifest: manifest path (default ``out_dir/manifest.jsonl``).
        index: write the dataset page ``out_dir/index.html``.
        show_progress: show a progress bar on a terminal.
        reader_options: :func:`motionfix.load` options for every input (``format``, ``track``, ``fps``,
            ``focal_length``); they enter the config digest.
        output_format: the cleaned motions' format (:func:`data_formats.writable_formats`; default DeepMimic
            ``.txt``), with its extension.

    Every clip, good or bad, gets one manifest record per run that attempts it; failures carry a ``reason`` and an
    ``error`` naming the file. Raises ``OSError`` only when nothing can be recorded (the manifest cannot be written).
    """
    t_start = time.perf_counter()
    if isinstance(config, (str, Path)):
        from trajopt import CleanConfig

        from motionfix.fileio import check_input_file

        config = CleanConfig.load(check_input_file(config))
    out_dir = Path(out_dir).absolute()
    manifest_path = Path(manifest).absolute() if manifest is not None else out_dir / MANIFEST_NAME
    if engine != "ray" and ray_address is not None and not isinstance(engine, Engine):
        raise ValueError(f"ray_address is given but the engine is {engine!r}; use engine='ray'")
    options: dict[str, Any] = {"workers": workers, "time_limit": time_limit}
    if ray_address is not None:
        options["address"] = ray_address
    eng = make_engine(engine, **options)
    for item in [paths] if isinstance(paths, (str, Path)) else paths:
        if Path(item).is_dir() and Path(item).absolute() == out_dir:
            raise ValueError(f"{out_dir}: the output directory is the input directory; choose another (outputs "
                             "would replace inputs of the same name)")
    inputs = discover_inputs(paths, exclude=[out_dir])
    if not inputs:
        raise FileNotFoundError(f"{paths}: no input files")

    out_problem = _check_writable(out_dir)
    manifest_problem = _check_writable(manifest_path.parent) if manifest_path.parent != out_dir else out_problem
    if manifest_problem:
        raise OSError(errno.EACCES, f"{manifest_problem}; cannot write the manifest {manifest_path}, nothing was "
                                    "cleaned")

    with _lock(manifest_path):
        book = Manifest(manifest_path)
        book.compact()  # one record per input; drops a partial last line
        latest = book.latest()
        read = tuple(sorted((reader_options or {}).items()))
        cfg = config_digest(config, cleaner, report, read, output_format)
        input_strs = [str(p.absolute()) for p in inputs]
        writer = _Writer(out_dir, book, eng.name, cfg, input_strs)
        writer.previous = latest
        result = BatchResult(out_dir, manifest_path, None, [], engine=eng.name, workers=eng.workers)

        to_run, immediate = _plan(inputs, input_strs, writer, result, _Run(
            config, report, cleaner, cfg, out_dir, out_problem, retry_failed, latest, read, output_format))

        from motionfix.progress import Progress

        with Progress(len(immediate) + len(to_run), f"cleaning ({eng.name})") if show_progress \
                else contextlib.nullcontext() as bar:
            writer.bar = bar
            for task, outcome in immediate:
                writer.commit(task, outcome)
            eng.run(to_run, writer.commit)
        result.workers = eng.workers
        result.ran = [t.input for t, _ in immediate] + [t.input for t in to_run]
        book.compact()
        latest = book.latest()
        result.records = [latest[s] for s in input_strs if s in latest]
        result.seconds = time.perf_counter() - t_start
        if index and not out_problem:
            from .index import write_index

            result.index = write_index(result, out_dir / INDEX_NAME)
    return result


@dataclass(frozen=True)
class _Run:
    """What :func:`_plan` decides each clip by: the run's config, its digest, the outputs' folder and the manifest's
    latest records."""

    config: Any
    report: bool
    cleaner: str
    digest: str
    out_dir: Path
    out_problem: str | None
    retry_failed: bool
    latest: dict
    reader_options: tuple[tuple[str, Any], ...] = ()
    output_format: str | None = None


def _plan(inputs: list[Path], input_strs: list[str], writer: "_Writer", result: BatchResult, run: _Run
          ) -> tuple[list[ClipTask], list[tuple[ClipTask, ClipOutcome]]]:
    """Split the inputs into clips to run and clips recorded at once (duplicate output names, an unwritable output
    folder, unreadable inputs); up-to-date clips and, unless ``retry_failed``, unchanged failures are added to
    ``result``'s skipped lists and fingerprints of the clips to run to ``writer``."""
    by_name: dict[str, list[int]] = {}
    for i, p in enumerate(inputs):
        by_name.setdefault(_stem(p).casefold(), []).append(i)
    to_run: list[ClipTask] = []
    immediate: list[tuple[ClipTask, ClipOutcome]] = []
    for i, p in enumerate(inputs):
        task = ClipTask(i, input_strs[i], _stem(p), run.config, run.report, run.cleaner, run.reader_options,
                        run.output_format)
        writer.sweep(task)
        same = [inputs[j] for j in by_name[_stem(p).casefold()] if j != i]
        if same:
            names = task.file_names()["motion"]
            immediate.append((task, ClipOutcome.failure(
                "duplicate_output", f"{p}: its output name {names} is also the output name of "
                f"{', '.join(map(str, same))}; rename one of them")))
            continue
        if run.out_problem:
            immediate.append((task, ClipOutcome.failure("output_not_writable", f"{p}: {run.out_problem}")))
            continue
        try:
            st = p.stat()
            if not stat.S_ISREG(st.st_mode):  # a directory, FIFO or device would block or mislead the reader
                raise OSError(errno.EINVAL, "not a regular file")
            fp = {"input_size": st.st_size, "input_mtime_ns": st.st_mtime_ns, "input_sha256": file_digest(p)}
        except OSError as e:
            immediate.append((task, ClipOutcome.failure("read_error", f"{p}: {e.strerror or e}")))
            continue
        prev = run.latest.get(task.input)
        if prev is not None and _up_to_date(prev, fp, run.digest, run.out_dir, task.file_names()):
            result.skipped.append(task.input)
            continue
        if (prev is not None and prev.get("status") != "ok" and not run.retry_failed
                and prev.get("input_sha256") == fp["input_sha256"] and prev.get("config_sha256") == run.digest):
            result.skipped_failed.append(task.input)
            continue
        writer.fingerprints[task.index] = fp
        to_run.append(task)
    return to_run, immediate


@contextlib.contextmanager
def _lock(manifest_path: Path):
    """One batch at a time per manifest (an advisory ``flock`` on ``.<manifest>.lock``)."""
    import fcntl

    lock_path = manifest_path.with_name(f".{manifest_path.name}.lock")
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RuntimeError(f"{manifest_path}: another motionfix batch is writing this manifest") from None
        yield
    finally:
        os.close(fd)


class _Writer:
    """The one writer of a batch's outputs and manifest (runs in the parent process)."""

    def __init__(self, out_dir: Path, book: Manifest, engine: str, cfg: str, inputs: list[str]):
        self.out_dir = out_dir
        self.book = book
        self.engine = engine
        self.cfg = cfg
        self.inputs = inputs
        self.fingerprints: dict[int, dict] = {}
        self.previous: dict[str, dict] = {}  # input -> its record before this run
        self.bar = None
        self.n_ok = 0
        self.n_failed = 0
        self.t0 = time.perf_counter()

    def sweep(self, task: ClipTask) -> None:
        """Remove temporary files a killed earlier run left for this clip's outputs (never whole files)."""
        for suffix in OUTPUT_SUFFIXES.values():
            for tmp in self.out_dir.glob(f".{glob.escape(task.stem + suffix)}.*.tmp"):
                with contextlib.suppress(OSError):
                    tmp.unlink()

    def _remove_outputs(self, task: ClipTask) -> None:
        """After a failure, delete the outputs an earlier run wrote for this input (they would be stale): only files
        whose content is still what the manifest recorded, so a file this batch did not write is never touched."""
        prev = self.previous.get(task.input) or {}
        for kind, digest in (prev.get("outputs_sha256") or {}).items():
            name = (prev.get("files") or {}).get(kind)
            p = self.out_dir / name if name else None
            if p is None or str(p) in self.inputs or not p.is_file():
                continue
            with contextlib.suppress(OSError):
                if file_digest(p) == digest:
                    p.unlink()

    def commit(self, task: ClipTask, outcome: ClipOutcome) -> None:
        with _deferred_interrupt():
            self._commit(task, outcome)

    def _commit(self, task: ClipTask, outcome: ClipOutcome) -> None:
        import hashlib

        names = task.file_names()
        digests: dict[str, str] = {}
        if outcome.ok:
            try:
                for kind in names:
                    data = outcome.files[kind]
                    atomic_write(self.out_dir / names[kind], data, inputs=[task.input])
                    digests[kind] = hashlib.sha256(data).hexdigest()
            except OSError as e:
                full = e.errno in (errno.ENOSPC, errno.EDQUOT)
                where = e.filename or self.out_dir / names.get(kind, "")
                outcome = ClipOutcome.failure("disk_full" if full else "write_error",
                                              f"{where}: {e.strerror or e}", clean_status=outcome.clean_status,
                                              seconds=outcome.seconds, cpu_seconds=outcome.cpu_seconds,
                                              frames=outcome.frames,
                                              attempts=outcome.attempts)
            except ValueError as e:  # refused to overwrite an input
                outcome = ClipOutcome.failure("write_error", str(e), clean_status=outcome.clean_status,
                                              seconds=outcome.seconds, cpu_seconds=outcome.cpu_seconds,
                                              frames=outcome.frames,
                                              attempts=outcome.attempts)
        written = dict(names) if outcome.ok else {}
        if not outcome.ok:
            digests = {}
            if outcome.reason not in ("output_not_writable",):
                self._remove_outputs(task)
                # a solve that did not converge may bring its diagnostic report (why no motion was written)
                data = (outcome.files or {}).get("report")
                if data is not None and "report" in names:
                    with contextlib.suppress(OSError, ValueError):
                        atomic_write(self.out_dir / names["report"], data, inputs=[task.input])
                        written = {"report": names["report"]}
                        digests = {"report": hashlib.sha256(data).hexdigest()}
        fp = self.fingerprints.get(task.index, {})
        record = {
            "input": task.input, "output": names["motion"] if outcome.ok else None,
            "files": written, "outputs_sha256": digests,
            "status": outcome.status, "reason": outcome.reason, "error": outcome.error,
            "clean_status": outcome.clean_status, "metrics": outcome.metrics if outcome.ok else {},
            "seconds": round(outcome.seconds, 4), "cpu_seconds": round(outcome.cpu_seconds, 4),
            "frames": outcome.frames, "attempts": outcome.attempts,
            "warnings": list(outcome.warnings),
            "input_size": fp.get("input_size"), "input_mtime_ns": fp.get("input_mtime_ns"),
            "input_sha256": fp.get("input_sha256"), "config_sha256": self.cfg if fp else None,
            "engine": self.engine, "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        }
        record["metrics"] = {k: dict(v) for k, v in record["metrics"].items()}
        try:
            self.book.append(record)
        except OSError as e:
            raise OSError(e.errno, f"{self.book.path}: cannot append to the manifest ({e.strerror or e}); "
                                   f"the batch stopped after {self.n_ok + self.n_failed} clips") from e
        if outcome.ok:
            self.n_ok += 1
        else:
            self.n_failed += 1
        if self.bar is not None:
            rate = (self.n_ok + self.n_failed) / max(time.perf_counter() - self.t0, 1e-9)
            self.bar.advance(1, info=f"{self.n_ok} ok, {self.n_failed} failed, {rate:.2f} clips/s")
