"""Resource limits for reading untrusted files, with their names and defaults in one place.

A tiny hostile file can declare a huge size (a frame id of ``10**12``, a frame lasting a day, a pickled
``bytearray(6e9)``, a 4 KB bz2 stream that inflates to 6 GB). Every reader checks what a file declares against the
current :class:`Limits` *before* allocating, and a breach raises :class:`~motionfix.errors.FormatError` naming the
file, the field and the limit (and how to raise it).

The defaults fit real clips with room to spare (an hour at 120 fps is 432,000 frames). Raise them for one call::

    motionfix.load(path, limits=Limits(max_frames=2_000_000))

or for a block of code (the setting is per thread / asyncio task)::

    with motionfix.limits.using(max_frames=2_000_000, max_decompressed_bytes=4 << 30):
        motion = motionfix.load(path)

or, for the command line and any program, in the environment (read when this module is imported)::

    MOTIONFIX_LIMITS="max_frames=2e6,max_decompressed_bytes=4GiB" motionfix clean big.bvh -o out.txt
"""
from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .errors import FormatError

__all__ = ["Limits", "DEFAULT", "ENV_VAR", "current", "using", "parse", "add_argument", "from_arguments",
           "check_count", "check_bytes", "check_magnitude", "check_depth", "nested_size", "LimitError"]

_GiB = 1 << 30


@dataclass(frozen=True)
class Limits:
    """What a reader may accept from a file. Every field is a hard limit; see :func:`using` to change them."""

    #: Frames in one clip, as read or as declared (BVH ``Frames:``, a VIBE track's frame-id range).
    max_frames: int = 500_000
    #: Frames a resample of irregular durations or a gap fill (missing frame ids) may add beyond those read (a tiny
    #: file could otherwise ask for millions; 100,000 frames cost about 7 s and 0.6 GB in ``motionfix info``).
    max_created_frames: int = 100_000
    #: Joints of a source skeleton (BVH ``HIERARCHY``); also bounds its nesting.
    max_joints: int = 1_000
    #: Bytes a decompression (gzip, bz2, xz, zlib pickle) may produce.
    max_decompressed_bytes: int = _GiB
    #: Decompressed / compressed bytes, checked once a decompression has produced 64 MiB: numeric data compresses
    #: a few times, a bomb of zeros a thousand times (this stops it in a second instead of at the byte limit).
    max_compression_ratio: float = 200.0
    #: Bytes one object built by a pickle may take (a bytes/bytearray, an array, a set from a range).
    max_object_bytes: int = _GiB
    #: Elements (numbers) of one array a reader builds from a file's lists.
    max_elements: int = 200_000_000
    #: Members of an archive (``.npz``) a reader looks at, and the uncompressed bytes of one member it reads.
    max_archive_members: int = 1_000
    max_member_bytes: int = _GiB
    #: Nesting depth of JSON documents and pickled containers.
    max_depth: int = 100
    #: Size of a text file a reader parses (DeepMimic JSON, BVH, OpenPose JSON), bytes.
    max_text_bytes: int = _GiB
    #: Largest magnitude of a position or length, metres (the Earth's radius is 6.4e6 m).
    max_position_m: float = 1e5
    #: Largest magnitude of an angle (Euler angle, axis-angle component), radians.
    max_angle_rad: float = 1e4
    #: Longest frame duration (DeepMimic column 0, BVH ``Frame Time``), seconds; and the shortest.
    max_frame_duration_s: float = 10.0
    min_frame_duration_s: float = 1e-4

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or not math.isfinite(v):
                raise ValueError(f"Limits.{f.name} must be a positive finite number, got {v!r}")

    def replace(self, **changes) -> "Limits":
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise TypeError(f"unknown limit(s) {', '.join(unknown)}; known: "
                            f"{', '.join(f.name for f in dataclasses.fields(self))}")
        return dataclasses.replace(self, **changes)


    def describe(self) -> list[str]:
        """``name=value`` for every limit (the README's table and ``--help`` texts come from here)."""
        return [f"{f.name}={_show(getattr(self, f.name))}" for f in dataclasses.fields(self)]


_UNITS = {"": 1, "k": 10**3, "m": 10**6, "g": 10**9, "kib": 1 << 10, "mib": 1 << 20, "gib": 1 << 30,
          "kb": 10**3, "mb": 10**6, "gb": 10**9}


def parse(spec: str, base: Limits | None = None) -> Limits:
    """``base`` (default: the defaults) with ``"name=value,name=value"`` applied; values may carry a unit suffix
    (``4GiB``, ``2M``, ``1e6``). Raises ValueError naming the bad entry. What ``MOTIONFIX_LIMITS`` and a
    command-line ``--limit`` flag take."""
    base = DEFAULT if base is None else base
    kinds = {f.name: f.type for f in dataclasses.fields(Limits)}
    changes: dict[str, int | float] = {}
    for item in filter(None, (x.strip() for x in spec.replace(";", ",").split(","))):
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or name not in kinds:
            raise ValueError(f"limit {item!r}: expected NAME=VALUE with NAME one of {', '.join(kinds)}")
        m = re.fullmatch(r"\s*([0-9.eE+_]+)\s*([A-Za-z]*)\s*", text)
        if not m or m.group(2).lower() not in _UNITS:
            raise ValueError(f"limit {item!r}: expected a number with an optional unit (k, M, G, KiB, MiB, GiB)")
        try:
            value = float(m.group(1)) * _UNITS[m.group(2).lower()]
        except ValueError:
            raise ValueError(f"limit {item!r}: {m.group(1)!r} is not a number") from None
        changes[name] = value if kinds[name] in (float, "float") else int(value)
    return base.replace(**changes)


def add_argument(parser) -> None:
    """Add ``--limit NAME=VALUE`` (repeatable) to an argparse parser, for the commands that read files; pass the
    parsed values to :func:`from_arguments`."""
    parser.add_argument("--limit", action="append", default=[], metavar="NAME=VALUE",
                        help="raise (or lower) a read limit for a genuine large file, e.g. --limit max_frames=2e6 "
                             "--limit max_decompressed_bytes=4GiB; names and defaults: "
                             + ", ".join(DEFAULT.describe()))


def from_arguments(values) -> Limits:
    """The current limits with the ``--limit NAME=VALUE`` values applied (ValueError naming a bad one)."""
    return parse(",".join(values or ()), base=current())


def _show(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


#: The built-in defaults.
DEFAULT = Limits()
#: Environment variable with overrides (``"max_frames=2e6,max_decompressed_bytes=4GiB"``), read at import.
ENV_VAR = "MOTIONFIX_LIMITS"


_env_cache: dict[str, Limits] = {}


def _from_environment() -> Limits:
    spec = os.environ.get(ENV_VAR, "").strip()
    if not spec:
        return DEFAULT
    if spec not in _env_cache:
        try:
            _env_cache[spec] = parse(spec)
        except (ValueError, TypeError) as e:
            raise ValueError(f"environment variable {ENV_VAR}: {e}") from None
    return _env_cache[spec]


_current: contextvars.ContextVar[Limits | None] = contextvars.ContextVar("motionfix_limits", default=None)


def current() -> Limits:
    """The limits in force: those of the innermost :func:`using` block, else the defaults with the overrides of
    the ``MOTIONFIX_LIMITS`` environment variable (ValueError if it does not parse)."""
    v = _current.get()
    return _from_environment() if v is None else v


@contextlib.contextmanager
def using(limits: Limits | None = None, **changes) -> Iterator[Limits]:
    """Within the block, readers use ``limits`` (default: the current ones) with ``changes`` applied."""
    base = current() if limits is None else limits
    if not isinstance(base, Limits):
        raise TypeError(f"limits must be a motionfix.limits.Limits, got {type(base).__name__}")
    new = base.replace(**changes) if changes else base
    token = _current.set(new)
    try:
        yield new
    finally:
        _current.reset(token)


class LimitError(FormatError):
    """A file declares or holds more than a :class:`Limits` field allows."""

    def __init__(self, path, message: str, *, limit: str, field: str | None = None, frame: int | None = None):
        self.limit = limit
        shown = _show(getattr(current(), limit))
        super().__init__(path, f"{message}: exceeds the limit {limit}={shown} (if the file is genuine, raise it: "
                               f"--limit {limit}=... or {ENV_VAR}={limit}=... on the command line, "
                               f"Limits({limit}=...) in the API)",
                         field=field, frame=frame)


def check_count(path: str | Path | None, field: str | None, n: int | float, limit: str, what: str = "") -> int:
    """``n`` (a count a file declares) if it is within ``limit`` (a :class:`Limits` field name), else LimitError.
    ``what`` describes the count: ``"{n} frames"`` (or a name the count follows: ``"frames"`` gives "frames 7")."""
    cap = getattr(current(), limit)
    if not n <= cap:  # also catches NaN
        shown = f"{n:g}" if isinstance(n, float) else str(n)
        what = what or limit
        raise LimitError(path, what.format(n=shown) if "{n}" in what else f"{what} {shown}", limit=limit,
                         field=field)
    return int(n)


def check_bytes(path, field, n: int, limit: str = "max_object_bytes", what: str = "size") -> int:
    cap = getattr(current(), limit)
    if not n <= cap:
        raise LimitError(path, f"{what} {n} bytes", limit=limit, field=field)
    return int(n)


def check_magnitude(path, field: str | None, values, limit: str, what: str = "value") -> None:
    """Every entry of ``values`` is finite and at most ``limit`` (a :class:`Limits` field) in magnitude."""
    a = np.asarray(values, float)
    if a.size == 0:
        return
    cap = getattr(current(), limit)
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(a) <= cap)
    if bad.any():
        idx = np.argwhere(bad)[0] if a.ndim else ()
        v = a[tuple(idx)]
        frame = int(idx[0]) if a.ndim >= 2 else None
        if not np.isfinite(v):
            raise FormatError(path, f"non-finite {what} {v}", field=field, frame=frame)
        raise LimitError(path, f"{what} {v:g} is absurd", limit=limit, field=field, frame=frame)


def check_depth(path, field, depth: int) -> None:
    if depth > current().max_depth:
        raise LimitError(path, f"nesting depth {depth}", limit="max_depth", field=field)


def nested_size(path, field: str | None, value: Any) -> int:
    """Number of elements ``np.asarray(value)`` would build from nested lists/tuples (first elements' lengths
    multiplied out), checked against ``max_elements`` and ``max_depth`` before anything is allocated. Arrays count
    their size; other objects 1."""
    n = 1
    depth = 0
    v = value
    while isinstance(v, (list, tuple, range, bytearray, memoryview)):  # what numpy reads as a sequence
        depth += 1
        check_depth(path, field, depth)
        n *= len(v)
        if not v:
            break
        v = v[0]
        if n > current().max_elements:
            break
    if isinstance(v, np.ndarray):
        n *= v.size
    if n > current().max_elements:
        raise LimitError(path, f"{n} elements", limit="max_elements", field=field)
    return n
