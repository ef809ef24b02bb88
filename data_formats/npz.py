"""What an ``.npz`` archive holds, read from its zip directory (several readers tell their formats apart by it).

A module of its own so that the readers need not import :mod:`data_formats` itself, which reaches them lazily.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["npz_members"]


def npz_members(path: str | Path) -> set[str]:
    """Array names stored in an ``.npz`` archive (without opening any array); empty if it is not a zip archive."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            return {n[:-4] if n.endswith(".npy") else n for n in z.namelist()}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError):  # a corrupt directory
        return set()
