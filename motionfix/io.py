"""``load`` and ``save`` for every supported format, and the clips embedded with PyBullet."""
from __future__ import annotations

import contextlib
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

from .motion import Motion

if TYPE_CHECKING:
    from .limits import Limits

__all__ = ["load", "save", "resolve", "example_path", "example_clips", "reading"]


def load(path: str | Path, format: str | None = None, *, limits: "Limits | None" = None, **options) -> Motion:
    """Read a motion from ``path``, choosing the reader by ``format``, extension and content.

    ``path`` may be ``"example:NAME"`` for a clip shipped in ``pybullet_data`` (see :func:`example_clips`).
    ``options`` go to the reader (e.g. ``track=`` for VIBE). ``limits``: a :class:`motionfix.limits.Limits` to read
    with instead of the current ones (frames, decompressed bytes, magnitudes, ...). Raises ``FileNotFoundError``,
    ``PermissionError`` or :class:`~motionfix.errors.FormatError` (a ``ValueError``) naming the file and field.
    """
    from .limits import using

    with using(limits):
        return _load(path, format, options)


def _load(path, format, options) -> Motion:
    from data_formats import reader_for
    from .fileio import check_input_file

    import inspect

    p = check_input_file(resolve(path), allow_dir=True)
    module = reader_for(p, format=format)
    params = inspect.signature(module.load).parameters
    if options and not any(v.kind is v.VAR_KEYWORD for v in params.values()):
        bad = sorted(set(options) - set(params))
        if bad:
            fmt = module.__name__.rsplit(".", 1)[-1]
            raise ValueError(f"{p}: option(s) {', '.join(bad)} do not apply to {fmt} files")
    with reading(p):
        motion = module.load(p, **options)
    fps = params.get("fps")
    if fps is not None and isinstance(fps.default, (int, float)) and "fps" not in options:
        # a format that stores no frame rate (its reader's fps has a numeric default): say so where users look
        motion = motion.with_note("warnings", f"{p.name} stores no frame rate: {fps.default:g} fps assumed (declare "
                                              "the video's rate with --fps, or fps= in the API)")
    return motion


#: Failures that a reader's own checks should have caught, but that only bad content produces (not a bug in the
#: calling code): converted to FormatError by :func:`reading` as a last safety net, the original kept as
#: ``__cause__`` (``--debug`` shows it).
_CONTENT_FAILURES: tuple[type[BaseException], ...] = (MemoryError, RecursionError, OverflowError,
                                                      FloatingPointError, ZeroDivisionError, UnicodeError,
                                                      EOFError)


@contextlib.contextmanager
def reading(path: str | Path) -> Iterator[None]:
    """Within the block (a reader parsing ``path``), a stray failure caused by the file's content (memory,
    recursion, overflow, a linear-algebra failure on absurd values, a ``ValueError`` that does not name the file)
    becomes a :class:`~motionfix.errors.FormatError` naming the file, with the original as ``__cause__``. Other
    exceptions (``TypeError``, ``IndexError``, ...: bugs) pass unchanged."""
    import zipfile

    import numpy as np

    from .errors import FormatError, MotionfixError

    try:
        yield
    except (MotionfixError, FileNotFoundError, PermissionError, IsADirectoryError):
        raise
    except _CONTENT_FAILURES + (np.linalg.LinAlgError, zipfile.BadZipFile) as e:
        raise FormatError(path, f"cannot be read: {type(e).__name__}: {str(e) or 'no details'} (an unchecked absurd "
                                "value or size in the file; --debug shows where)") from e
    except ValueError as e:
        if str(path) in str(e):
            raise
        raise FormatError(path, f"{e}") from e


def resolve(path: str | Path) -> Path:
    """``path`` as a Path, with ``"example:NAME"`` resolved to the shipped clip's file."""
    s = str(path)
    if s.startswith("example:"):
        return example_path(s[len("example:"):] or "walk")
    return Path(path)


def save(motion: Motion, path: str | Path, format: str | None = None, **options) -> Path:
    """Write ``motion`` to ``path`` atomically, choosing the writer by ``format`` or extension.

    ``format``: ``"deepmimic"`` (``.txt``), ``"bvh"``, ``"amass"`` (SMPL parameters, ``.npz``), ``"mimickit"``
    (``.pkl``), ``"isaaclab"`` (``humanoid_amp`` ``.npz``), ``"glb"`` (glTF 2.0) or ``"fbx"`` (through Blender); by
    extension ``.npz`` is ``amass`` and ``.pkl`` is ``mimickit``. ``options`` go to the writer (e.g. ``units=`` for
    BVH). Never overwrites the motion's own source file. Raises ``ValueError`` for an unknown ``format`` and
    :class:`~motionfix.errors.FormatError` (naming the file) for what a format cannot hold or a missing tool.
    """
    from data_formats import writer_for

    return writer_for(path, format=format).save(motion, path, **options)


def _motions_dir() -> Path:
    from .skeleton import humanoid_urdf_path

    return humanoid_urdf_path().parent.parent / "data" / "motions"


def example_clips() -> list[str]:
    """Names of the humanoid clips shipped in ``pybullet_data`` (``walk``, ``run``, ``jump``, ...)."""
    return sorted(p.stem[len("humanoid3d_"):] for p in _motions_dir().glob("humanoid3d_*.txt"))


def example_path(name: str = "walk") -> Path:
    """Path of a shipped DeepMimic clip, ``pybullet_data/data/motions/humanoid3d_<name>.txt``."""
    p = _motions_dir() / f"humanoid3d_{name}.txt"
    if not p.is_file():
        raise FileNotFoundError(f"no shipped clip {name!r}; available: {', '.join(example_clips())}")
    return p
