"""The batch manifest: one JSON object per line, one line per finished clip, appended by the parent process only.

Each append writes a whole line and fsyncs it; if the write fails (a full disk) the file is cut back to its previous
length, so the manifest never holds a partial record. Reading tolerates a partial last line left by a power cut
(it is ignored and dropped by the next :meth:`Manifest.compact`). The latest record of an input is the one that counts;
:meth:`Manifest.compact` rewrites the file atomically with one record per input.

Record fields:
    input: absolute input path. output: output motion file name (in the output directory), or ``null``.
    files: output kind -> file name. outputs_sha256: output kind -> SHA-256 of the written file.
    status: ``"ok"`` | ``"failed"``. reason: failure reason (:data:`motionfix.app.batch.tasks.REASONS`) or ``null``.
    error: one-line message or ``null``. clean_status: the cleaner's status. metrics: ``{"before": {}, "after": {}}``.
    seconds: wall time of the clip, s. cpu_seconds: its worker's CPU time, s. frames: input frames.
    attempts: times the clip was started.
    input_size (bytes), input_mtime_ns, input_sha256, config_sha256: what makes the outputs up to date.
    engine: the engine that ran it. finished: UTC time, ISO 8601.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterable

from motionfix.fileio import atomic_write

__all__ = ["Manifest", "read_records"]


def read_records(path: str | Path) -> list[dict[str, Any]]:
    """All complete records of a manifest, in file order (a partial or invalid line is skipped)."""
    p = Path(path)
    if not p.exists():
        return []
    out = []
    with open(p, "rb") as f:
        for line in f:
            if not line.endswith(b"\n"):
                break  # a partial last line
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            if isinstance(rec, dict) and "input" in rec:
                out.append(rec)
    return out


class Manifest:
    """A JSON-lines manifest at ``path`` (created on first write)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def records(self) -> list[dict[str, Any]]:
        return read_records(self.path)

    def latest(self) -> dict[str, dict[str, Any]]:
        """input -> its latest record."""
        return {r["input"]: r for r in self.records()}

    def append(self, record: dict[str, Any]) -> None:
        """Append one record as a line and fsync; on failure the file is cut back and the error re-raised."""
        line = (json.dumps(record, sort_keys=True, allow_nan=False) + "\n").encode()
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            start = os.fstat(fd).st_size
            try:
                view = memoryview(line)
                while view:
                    n = os.write(fd, view)
                    view = view[n:]
                os.fsync(fd)
            except BaseException:
                os.ftruncate(fd, start)
                raise
        finally:
            os.close(fd)

    def compact(self, records: Iterable[dict[str, Any]] | None = None) -> None:
        """Rewrite the manifest atomically with the latest record of each input (or with ``records``)."""
        recs = list(self.latest().values()) if records is None else list(records)
        if not recs and not self.path.exists():
            return
        atomic_write(self.path, "".join(json.dumps(r, sort_keys=True, allow_nan=False) + "\n" for r in recs))
