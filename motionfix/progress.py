"""Progress bars for long operations: a rich bar on a terminal, silent otherwise (pipes, CI, tests)."""
from __future__ import annotations

import sys
from typing import Iterable, Iterator, TypeVar

__all__ = ["progress", "Progress", "enabled"]

T = TypeVar("T")


def enabled(stream=None) -> bool:
    """True when progress should be shown: the stream (stderr by default) is a terminal."""
    stream = stream or sys.stderr
    return bool(getattr(stream, "isatty", lambda: False)())


class Progress:
    """A progress bar with manual updates: ``with Progress(total, "cleaning") as bar: bar.advance(1, info="...")``.

    Shows nothing unless stderr is a terminal (or ``force=True``).
    """

    def __init__(self, total: int | None, description: str = "", *, force: bool = False):
        self.total = total
        self.description = description
        self.show = force or enabled()
        self._bar = None
        self._task = None

    def __enter__(self) -> "Progress":
        if self.show:
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress as RichProgress, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self._bar = RichProgress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                     TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[info]}"),
                                     console=Console(file=sys.stderr), transient=False)
            self._bar.__enter__()
            self._task = self._bar.add_task(self.description, total=self.total, info="")
        return self

    def advance(self, n: float = 1, info: str | None = None) -> None:
        if self._bar is not None:
            kw = {} if info is None else {"info": info}
            self._bar.update(self._task, advance=n, **kw)

    def update(self, *, completed: float | None = None, info: str | None = None) -> None:
        if self._bar is not None:
            kw = {}
            if completed is not None:
                kw["completed"] = completed
            if info is not None:
                kw["info"] = info
            self._bar.update(self._task, **kw)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)
            self._bar = None


def progress(iterable: Iterable[T], total: int | None = None, description: str = "", *, force: bool = False
             ) -> Iterator[T]:
    """Iterate over ``iterable`` with a progress bar (silent when not on a terminal)."""
    if total is None:
        try:
            total = len(iterable)  # type: ignore[arg-type]
        except TypeError:
            total = None
    with Progress(total, description, force=force) as bar:
        for item in iterable:
            yield item
            bar.advance(1)
