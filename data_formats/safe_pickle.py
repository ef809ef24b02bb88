"""A restricted unpickler for pickles from strangers (VIBE outputs, SMPL parameter files).

``pickle.load`` runs whatever callables a pickle names, so a pickle can execute code. :func:`load` admits only what
numeric result files are made of: builtin containers and scalars, numpy arrays, dtypes and scalars, and joblib's
``NumpyArrayWrapper`` array format (the raw array bytes joblib writes after each wrapper, alignment padding
included), in plain, zlib, gzip, bz2 or xz-compressed files. Any other global raises
:class:`motionfix.errors.UnsafePickleError` naming the file and the refused ``module.name``, before anything is called.
"""
from __future__ import annotations

import bz2
import gzip
import io
import lzma
import pickle
import zlib
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from motionfix.errors import FormatError, UnsafePickleError
from motionfix.fileio import check_input_file

__all__ = ["load", "loads", "head", "ALLOWED_GLOBALS"]


def _numpy_core():
    return getattr(np, "_core", None) or np.core  # numpy >= 2 renamed numpy.core to numpy._core


def _allowed() -> dict[tuple[str, str], Any]:
    core = _numpy_core()
    multiarray = core.multiarray
    numeric = core.numeric
    table: dict[tuple[str, str], Any] = {}
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        table[(mod, "_reconstruct")] = multiarray._reconstruct
        table[(mod, "scalar")] = multiarray.scalar
    for mod in ("numpy.core.numeric", "numpy._core.numeric"):
        table[(mod, "_frombuffer")] = numeric._frombuffer
    table[("numpy", "ndarray")] = np.ndarray
    table[("numpy", "dtype")] = np.dtype
    for name in ("set", "frozenset", "complex", "bytes", "bytearray", "slice", "range"):
        table[("builtins", name)] = getattr(__import__("builtins"), name)
        table[("__builtin__", name)] = table[("builtins", name)]
    table[("collections", "OrderedDict")] = dict
    table[("_codecs", "encode")] = _latin1_bytes  # how protocol 2 pickles bytes
    return table


def _latin1_bytes(text, encoding="latin1"):
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise pickle.UnpicklingError(f"_codecs.encode with {encoding!r} is not allowed")
    return text.encode("latin1")


#: (module, name) -> object a pickle may reference; everything else is refused.
ALLOWED_GLOBALS: dict[tuple[str, str], Any] = _allowed()
_JOBLIB_WRAPPERS = {("joblib.numpy_pickle", "NumpyArrayWrapper"), ("sklearn.externals.joblib.numpy_pickle",
                                                                     "NumpyArrayWrapper")}


class _ArrayWrapper:
    """Stand-in for joblib's NumpyArrayWrapper: holds the state, reads the array that follows it in the file."""

    def __setstate__(self, state):
        if not isinstance(state, dict):
            raise pickle.UnpicklingError("NumpyArrayWrapper state is not a dict")
        self.state = state

    def read(self, unpickler: "_SafeUnpickler") -> np.ndarray:
        st = self.state
        if st.get("subclass", np.ndarray) is not np.ndarray:
            raise pickle.UnpicklingError(f"array subclass {st.get('subclass')!r} is not allowed")
        dtype = st.get("dtype")
        if not isinstance(dtype, np.dtype):
            raise pickle.UnpicklingError("NumpyArrayWrapper without a numpy dtype")
        shape = tuple(int(s) for s in st.get("shape", ()))
        order = st.get("order", "C")
        fh = unpickler.raw_file
        if dtype.hasobject:
            # joblib pickles object arrays inline; unpickle them with the same restrictions
            return _SafeUnpickler(fh, unpickler.source).load()
        if "numpy_array_alignment_bytes" in st and st["numpy_array_alignment_bytes"] is not None:
            pad = fh.read(1)
            if len(pad) != 1:
                raise EOFError("truncated array padding")
            n_pad = pad[0]
            if n_pad and len(fh.read(n_pad)) != n_pad:
                raise EOFError("truncated array padding")
        count = int(np.prod(shape)) if shape else 1
        nbytes = count * dtype.itemsize
        data = fh.read(nbytes)
        if len(data) != nbytes:
            raise EOFError(f"truncated array data: expected {nbytes} bytes, got {len(data)}")
        a = np.frombuffer(data, dtype=dtype, count=count).copy()
        if order == "F":
            return a.reshape(shape[::-1]).transpose()
        return a.reshape(shape)


class _SafeUnpickler(pickle._Unpickler):  # the pure-Python unpickler: its dispatch table can be extended
    def __init__(self, file: BinaryIO, source: str):
        super().__init__(file)
        self.raw_file = file
        self.source = source

    def find_class(self, module: str, name: str):
        key = (module, name)
        if key in ALLOWED_GLOBALS:
            return ALLOWED_GLOBALS[key]
        if key in _JOBLIB_WRAPPERS:
            return _ArrayWrapper
        raise UnsafePickleError(self.source, f"refused to load: the pickle references {module}.{name}, which is not "
                                             "a numpy array, dtype or builtin container (it could run code)",
                                field=f"{module}.{name}")

    def load_build(self):
        # only numpy arrays, dtypes and joblib wrappers take a state; setting attributes on anything else (e.g. on
        # an allow-listed function) is refused
        inst = self.stack[-2] if len(self.stack) >= 2 else None
        if not isinstance(inst, (np.ndarray, np.dtype, _ArrayWrapper)):
            raise UnsafePickleError(self.source, f"refused to load: the pickle sets the state of {inst!r}",
                                    field=type(inst).__name__)
        super().load_build()
        top = self.stack[-1]
        if isinstance(top, _ArrayWrapper):
            self.stack[-1] = top.read(self)

    def load_reduce(self):
        # the callable was produced by find_class (allow-listed) or is a class this module substitutes
        func = self.stack[-2] if len(self.stack) >= 2 else None
        if func is _ArrayWrapper:
            raise pickle.UnpicklingError("NumpyArrayWrapper cannot be called")
        super().load_reduce()

    def load_newobj(self):
        cls = self.stack[-2] if len(self.stack) >= 2 else None
        if cls not in (_ArrayWrapper, np.ndarray, dict, set, frozenset):
            raise UnsafePickleError(self.source, f"refused to load: the pickle constructs {cls!r}",
                                    field=getattr(cls, "__name__", str(cls)))
        super().load_newobj()

    def load_newobj_ex(self):
        cls = self.stack[-3] if len(self.stack) >= 3 else None
        if cls not in (_ArrayWrapper, np.ndarray):
            raise UnsafePickleError(self.source, f"refused to load: the pickle constructs {cls!r}",
                                    field=getattr(cls, "__name__", str(cls)))
        super().load_newobj_ex()

    dispatch = dict(pickle._Unpickler.dispatch)
    dispatch[pickle.BUILD[0]] = load_build
    dispatch[pickle.REDUCE[0]] = load_reduce
    dispatch[pickle.NEWOBJ[0]] = load_newobj
    dispatch[pickle.NEWOBJ_EX[0]] = load_newobj_ex


def _decompressed(head: bytes, fh: BinaryIO) -> BinaryIO:
    """A binary stream of the pickle itself, decompressing joblib's compressed formats by their magic bytes."""
    if head.startswith(b"\x1f\x8b"):
        return gzip.GzipFile(fileobj=fh)
    if head.startswith(b"BZh"):
        return bz2.BZ2File(fh)
    if head.startswith(b"\xfd7zXZ"):
        return lzma.LZMAFile(fh)
    if head[:1] == b"x" and len(head) > 1 and (head[0] * 256 + head[1]) % 31 == 0:
        return io.BytesIO(zlib.decompress(fh.read()))
    if head.startswith(b"ZF"):
        raise FormatError(None, "joblib < 0.10 multi-file compressed pickles are not supported; re-dump with a "
                                "current joblib")
    return fh


def loads(data: bytes, source: str = "<bytes>") -> Any:
    """Unpickle ``data`` with the allow-list (see :func:`load`)."""
    return _load_stream(io.BytesIO(data), source)


def _load_stream(fh: BinaryIO, source: str) -> Any:
    head = fh.read(6)
    fh.seek(0)
    try:
        stream = _decompressed(head, fh)
        return _SafeUnpickler(stream, source).load()
    except UnsafePickleError:
        raise
    except FormatError as e:
        raise FormatError(source, str(e)) from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError, KeyError, AttributeError,
            OSError, zlib.error, lzma.LZMAError, MemoryError) as e:
        raise FormatError(source, f"not a readable pickle (truncated or corrupt): {type(e).__name__}: {e}") from None


def load(path: str | Path) -> Any:
    """Unpickle a file, admitting only numpy arrays/dtypes/scalars, joblib array wrappers and builtin containers.

    Raises:
        FileNotFoundError: no such file.
        UnsafePickleError: the pickle references anything else (e.g. ``os.system``); nothing is called.
        FormatError: truncated or corrupt pickle.
    """
    p = check_input_file(path)
    with open(p, "rb") as fh:
        return _load_stream(fh, str(p))


def head(path: str | Path, size: int = 1 << 16) -> bytes:
    """The first ``size`` bytes of a pickle file's (decompressed) stream, for sniffing its fields; b"" if unreadable.
    Nothing is unpickled."""
    try:
        with open(path, "rb") as fh:
            magic = fh.read(6)
            fh.seek(0)
            if magic[:1] == b"x":
                return zlib.decompressobj().decompress(fh.read(size), size)
            stream = _decompressed(magic, fh)
            return stream.read(size)
    except (OSError, EOFError, zlib.error, lzma.LZMAError, FormatError):
        return b""
