"""Exception types. User errors are ``ValueError``/``FileNotFoundError`` subclasses that name the file and field."""
from __future__ import annotations

from pathlib import Path


class MotionfixError(Exception):
    """Base class of all motionfix errors."""


class FormatError(MotionfixError, ValueError):
    """A file's content is not what its format requires.

    The message names the file and, where known, the field, frame and column.
    """

    def __init__(self, path: str | Path | None, message: str, *, field: str | None = None,
                 frame: int | None = None, column: int | None = None):
        self.path = None if path is None else str(path)
        self.field = field
        self.frame = frame
        self.column = column
        where = []
        if field is not None:
            where.append(f"field {field!r}")
        if frame is not None:
            where.append(f"frame {frame}")
        if column is not None:
            where.append(f"column {column}")
        prefix = f"{self.path}: " if self.path else ""
        loc = f" ({', '.join(where)})" if where else ""
        super().__init__(f"{prefix}{message}{loc}")


class UnsafePickleError(FormatError):
    """A pickle asked to construct an object outside the allow-list (it could run code)."""


class SolveError(MotionfixError, RuntimeError):
    """An optimisation did not produce a usable result (failed, infeasible, or did not converge)."""

    def __init__(self, message: str, status: str = "failed", result=None):
        self.status = status
        self.result = result
        super().__init__(message)
