"""File helpers shared by every reader and writer: input checks and atomic output."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Iterable

from .errors import FormatError

__all__ = ["check_input_file", "read_json", "atomic_write", "check_output_path", "check_output_dir"]


def check_input_file(path: str | Path, *, allow_dir: bool = False) -> Path:
    """Return ``path`` as a Path after checking that it exists, is readable and (for files) is not empty."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file")
    if not os.access(p, os.R_OK):
        raise PermissionError(f"{p}: not readable (permission denied)")
    if p.is_dir():
        if allow_dir:
            return p
        raise FormatError(p, "is a directory, expected a file")
    if p.stat().st_size == 0:
        raise FormatError(p, "file is empty")
    return p


def read_json(path: Path):
    """The JSON document of a text file, its size and nesting checked against :mod:`motionfix.limits` (a
    FormatError naming the file for invalid JSON, a deep nesting or an integer too long to parse)."""
    import json

    from . import limits

    path = Path(path)
    size = path.stat().st_size
    limits.check_count(path, None, size, "max_text_bytes", "file size (bytes)")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise FormatError(path, f"not a text file ({e.reason})") from None
    _check_json_depth(path, text)
    try:
        return json.loads(text, parse_constant=lambda c: float(c))
    except json.JSONDecodeError as e:
        raise FormatError(path, f"invalid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    except RecursionError as e:
        raise limits.LimitError(path, "JSON nesting", limit="max_depth") from e
    except ValueError as e:  # an integer of more than sys.get_int_max_str_digits() digits
        raise FormatError(path, f"invalid JSON: {e}") from None


def _check_json_depth(path: Path, text: str) -> None:
    """Brackets nested at most ``max_depth`` deep (brackets inside strings counted too: an upper bound)."""
    import numpy as np

    from . import limits

    opens = text.count("[") + text.count("{")
    cap = limits.current().max_depth
    if opens <= cap:
        return
    b = np.frombuffer(text.encode("utf-8", "surrogatepass"), np.uint8)
    step = (np.isin(b, (91, 123)).astype(np.int8) - np.isin(b, (93, 125)).astype(np.int8))
    step = step[step != 0]
    depth = int(np.cumsum(step, dtype=np.int64).max(initial=0))
    if depth > cap:
        raise limits.LimitError(path, f"JSON nested {depth} deep", limit="max_depth")


def check_output_path(path: str | Path, inputs: Iterable[str | Path | None] = (), *, probe: bool = True) -> Path:
    """Check, before any work, that ``path`` may be written: not one of the ``inputs`` (inputs are never
    overwritten, ``ValueError``), not a directory (``ValueError``), its folder exists (``FileNotFoundError``) and
    accepts a new file (``PermissionError``; with ``probe``, by creating and removing an empty temporary file there,
    which is what :func:`atomic_write` will do: it also catches read-only mounts and ACLs)."""
    p = Path(path)
    for src in inputs:
        if src is None:
            continue
        try:
            same = Path(src).exists() and p.exists() and os.path.samefile(src, p)
        except OSError:
            same = False
        if same or Path(src).resolve() == p.resolve():
            raise ValueError(f"{p}: refusing to overwrite the input file")
    if p.is_dir():
        raise ValueError(f"{p}: is a directory, expected an output file path")
    if not p.parent.exists():
        raise FileNotFoundError(f"{p.parent}: output directory does not exist")
    if not p.parent.is_dir():
        raise NotADirectoryError(f"{p.parent}: is not a directory (output {p})")
    if p.exists() and not p.is_file():
        raise ValueError(f"{p}: exists and is not a regular file")
    if probe:
        _probe_writable(p.parent, p)
    return p


def check_output_dir(path: str | Path, inputs: Iterable[str | Path | None] = (), *, create: bool = False) -> Path:
    """Check, before any work, that folder ``path`` can take outputs: it exists (or, with ``create``, is made),
    is a folder, is writable (probed), and is none of ``inputs`` (a file or folder an output would overwrite)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise NotADirectoryError(f"{p}: exists and is not a directory (output folder)")
    if not p.exists():
        if not create:
            raise FileNotFoundError(f"{p}: output directory does not exist")
        p.mkdir(parents=True, exist_ok=True)
    for src in inputs:
        if src is not None and Path(src).exists() and os.path.samefile(src, p) and Path(src).is_file():
            raise ValueError(f"{p}: refusing to overwrite the input file")
    _probe_writable(p, p)
    return p


def _probe_writable(folder: Path, target: Path) -> None:
    try:
        fd, tmp = tempfile.mkstemp(prefix=".motionfix-probe.", dir=folder)
    except OSError as e:
        raise PermissionError(f"{folder}: cannot write {target.name!r} there ({e.strerror or e})") from e
    os.close(fd)
    try:
        os.unlink(tmp)
    except OSError:
        pass


def atomic_write(path: str | Path, data: str | bytes, inputs: Iterable[str | Path | None] = ()) -> Path:
    """Write ``data`` to ``path`` atomically: a temporary file in the same directory, fsync, then rename.

    A crash or interrupt leaves either the old file or the new one, never a partial file.
    """
    p = check_output_path(path, inputs, probe=False)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual permissions
        with os.fdopen(fd, mode, **({} if mode == "wb" else {"encoding": "utf-8"})) as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return p


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
