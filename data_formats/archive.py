"""Lazy, size-checked reading of ``.npz`` archives from strangers.

``np.load(path)[name]`` trusts the archive: a 6 MB file can hold a 6 GB member of zeros, and ``{k: z[k] for k in
z.files}`` inflates every member whether it is used or not. :class:`NpzArchive` lists the members without opening
them and reads one member only when asked, after checking the member count, the zip directory's uncompressed size
and the ``.npy`` header's declared shape against :mod:`motionfix.limits`. Object arrays are refused unless
``objects=True``, and then unpickled with :mod:`data_formats.safe_pickle`.
"""
from __future__ import annotations

import lzma
import tokenize
import zipfile
import zlib
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from motionfix import limits as _limits
from motionfix.errors import FormatError
from motionfix.limits import LimitError

__all__ = ["NpzArchive"]


class NpzArchive(Mapping):
    """Read-only mapping ``member name (without .npy) -> array``, read on access. Use as a context manager."""

    def __init__(self, path: str | Path, *, objects: bool = False):
        self.path = Path(path)
        self.objects = objects
        try:
            self._zip = zipfile.ZipFile(self.path)
        except (zipfile.BadZipFile, OSError, ValueError, EOFError, NotImplementedError) as e:
            raise FormatError(self.path, f"not a readable .npz archive: {e}") from e
        infos = self._zip.infolist()
        lim = _limits.current()
        if len(infos) > lim.max_archive_members:
            self._zip.close()
            raise LimitError(self.path, f"{len(infos)} archive members", limit="max_archive_members")
        self._info = {(i.filename[:-4] if i.filename.endswith(".npy") else i.filename): i for i in infos}

    def __enter__(self) -> "NpzArchive":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._zip.close()

    def __iter__(self) -> Iterator[str]:
        return iter(self._info)

    def __len__(self) -> int:
        return len(self._info)

    def __contains__(self, key: object) -> bool:
        return key in self._info

    def __getitem__(self, name: str) -> Any:
        info = self._info.get(name)
        if info is None:
            raise KeyError(name)
        return self.read(name)

    def read(self, name: str) -> Any:
        info = self._info[name]
        lim = _limits.current()
        if info.file_size > lim.max_member_bytes:
            raise LimitError(self.path, f"member of {info.file_size} bytes uncompressed", limit="max_member_bytes",
                             field=name)
        try:
            with self._zip.open(info) as f:
                version = np.lib.format.read_magic(f)
                header = {(1, 0): np.lib.format.read_array_header_1_0,
                          (2, 0): np.lib.format.read_array_header_2_0}.get(version)
                if header is None:
                    raise FormatError(self.path, f"unsupported .npy format version {version}", field=name)
                shape, fortran, dtype = header(f)
                if dtype.hasobject:
                    if not self.objects:
                        raise FormatError(self.path, "object arrays are refused (they are pickles)", field=name)
                    data = f.read(lim.max_member_bytes + 1)
                    if len(data) > lim.max_member_bytes:
                        raise LimitError(self.path, "pickled member", limit="max_member_bytes", field=name)
                    from .safe_pickle import loads

                    return loads(data, f"{self.path}:{name}")
                count = 1
                for d in shape:
                    count *= int(d)
                nbytes = count * dtype.itemsize
                if count > lim.max_elements:
                    raise LimitError(self.path, f"array {shape}", limit="max_elements", field=name)
                if nbytes > lim.max_member_bytes:
                    raise LimitError(self.path, f"array {shape} of {dtype} ({nbytes} bytes)",
                                     limit="max_member_bytes", field=name)
                data = f.read(nbytes)
        except FormatError:
            raise
        except (zipfile.BadZipFile, OSError, ValueError, EOFError, RuntimeError, NotImplementedError, zlib.error,
                lzma.LZMAError, SyntaxError, tokenize.TokenError) as e:  # the last two: a garbled .npy header
            raise FormatError(self.path, f"unreadable .npz member: {type(e).__name__}: {e}", field=name) from e
        if len(data) != nbytes:
            raise FormatError(self.path, f"truncated array: {len(data)} of {nbytes} bytes", field=name)
        a = np.frombuffer(data, dtype=dtype, count=count)
        return a.reshape(shape[::-1]).T if fortran else a.reshape(shape)
