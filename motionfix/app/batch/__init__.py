"""Clean whole datasets: :func:`clean_many` on all local cores (a process pool) or on a Ray cluster.

>>> from motionfix.app.batch import clean_many
>>> result = clean_many("clips/", "cleaned/", config=None, engine="local")   # doctest: +SKIP
>>> print(result.summary())                                                   # doctest: +SKIP

One clip per task; each clip's outputs are written atomically by the parent process and recorded in a JSON-lines
manifest (:mod:`motionfix.app.batch.manifest`), so a rerun skips what is done, a failing or hanging clip is recorded as
failed while the others go on, and a killed worker's clip is run again. See :mod:`motionfix.app.batch.engines`.
"""
from __future__ import annotations

from .core import INDEX_NAME, MANIFEST_NAME, BatchResult, clean_many, discover_inputs
from .engines import ENGINES, Engine, LocalEngine, RayEngine, SerialEngine, make_engine
from .manifest import Manifest, read_records
from .tasks import DEFAULT_CLEANER, REASONS, ClipOutcome, ClipTask, clean_clip

__all__ = [
    "clean_many", "discover_inputs", "BatchResult", "MANIFEST_NAME", "INDEX_NAME",
    "Engine", "LocalEngine", "RayEngine", "SerialEngine", "make_engine", "ENGINES",
    "Manifest", "read_records", "ClipTask", "ClipOutcome", "clean_clip", "REASONS", "DEFAULT_CLEANER",
]
