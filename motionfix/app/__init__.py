"""The application floor: the ``motionfix`` command line (:mod:`motionfix.app.cli`, one module per subcommand in
:mod:`motionfix.app.commands`), batch cleaning (:mod:`motionfix.app.batch`) and the scoreboard
(:mod:`motionfix.app.bench`).

Layers, each importing only those before it (``tests/test_layers.py`` enforces them)::

    data_formats  ->  motionfix (core)  ->  trajopt, rl  ->  motionfix.app

This is the only part of :mod:`motionfix` that imports :mod:`trajopt` or :mod:`rl`. The core reaches it in one
sanctioned place: ``motionfix.batch`` and ``motionfix.bench`` are lazy aliases of :mod:`motionfix.app.batch` and
:mod:`motionfix.app.bench` (``motionfix.__getattr__``), kept for the names users already call.
"""
from __future__ import annotations

__all__ = ["batch", "bench", "cli", "commands"]


def __getattr__(name: str):
    if name in __all__:
        import importlib

        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
