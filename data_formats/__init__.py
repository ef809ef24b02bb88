"""Readers and writers of motion file formats. Each format is a module with ``load`` (and ``save`` where written).

:func:`find_format` picks a module for a path by extension and, where extensions are shared, by content; the public
entry points are :func:`motionfix.load` and :func:`motionfix.save`.
"""
from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType

from motionfix.errors import FormatError

__all__ = ["FORMATS", "find_format", "reader_for", "writer_for", "npz_members"]

#: name -> (module, extensions). Formats sharing an extension are told apart by their module's ``sniff(path)``.
FORMATS: dict[str, tuple[str, tuple[str, ...]]] = {
    "deepmimic": ("data_formats.deepmimic", (".txt",)),
    "bvh": ("data_formats.bvh", (".bvh",)),
    "vibe": ("data_formats.vibe", (".pkl",)),
    "smpl": ("data_formats.smpl", (".npz", ".pkl")),
    "videopose3d": ("data_formats.videopose3d", (".npy", ".npz")),
    "openpose": ("data_formats.openpose", ("/",)),
}


def _module(name: str) -> ModuleType:
    return importlib.import_module(FORMATS[name][0])


def find_format(path: str | Path, *, for_writing: bool = False, format: str | None = None) -> str:
    """Name of the format for ``path`` (by ``format`` if given, else extension, then content)."""
    p = Path(path)
    if format is not None:
        if format not in FORMATS:
            raise ValueError(f"unknown format {format!r}; known: {', '.join(sorted(FORMATS))}")
        return format
    ext = "".join(p.suffixes[-1:]).lower() if not p.is_dir() else "/"
    candidates = [n for n, (_, exts) in FORMATS.items() if ext in exts]
    if not candidates:
        known = sorted({e for _, exts in FORMATS.values() for e in exts})
        raise FormatError(p, f"unknown file extension {ext or '(none)'!r}; known: {', '.join(known)}")
    if len(candidates) == 1 or for_writing:
        for n in candidates:
            if not for_writing or hasattr(_module(n), "save"):
                return n
        raise FormatError(p, f"no writer for {ext!r} files")
    for n in candidates:
        sniff = getattr(_module(n), "sniff", None)
        if sniff is not None and sniff(p):
            return n
    raise FormatError(p, f"content does not match any {ext!r} format ({', '.join(candidates)})")


def reader_for(path: str | Path, format: str | None = None) -> ModuleType:
    """The module whose ``load`` reads ``path`` into a Motion. Formats that hold no motion by themselves (a module
    with ``MOTION_READER = False``, e.g. OpenPose 2D keypoint folders) raise a FormatError saying what to do."""
    name = find_format(path, format=format)
    module = _module(name)
    if not getattr(module, "MOTION_READER", True):
        raise FormatError(path, f"{name} data holds 2D keypoints, not a motion: read it with "
                                f"{module.__name__}.load and attach it to a motion from another reader with "
                                "data_formats.openpose.attach_keypoints")
    return module


def writer_for(path: str | Path, format: str | None = None) -> ModuleType:
    return _module(find_format(path, for_writing=True, format=format))


def npz_members(path: str | Path) -> set[str]:
    """Array names stored in an ``.npz`` archive (without opening any array); empty if it is not a zip archive."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            return {n[:-4] if n.endswith(".npy") else n for n in z.namelist()}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError):  # a corrupt directory
        return set()
