"""A restricted unpickler for pickles from strangers (VIBE outputs, SMPL parameter files).

``pickle.load`` runs whatever callables a pickle names, so a pickle can execute code. :func:`load` admits only what
numeric result files are made of: builtin containers and scalars, numpy arrays, dtypes and scalars, and joblib's
``NumpyArrayWrapper`` array format (the raw array bytes joblib writes after each wrapper, alignment padding
included), in plain, zlib, gzip, bz2 or xz-compressed files. Any other global raises
:class:`motionfix.errors.UnsafePickleError` naming the file and the refused ``module.name``, before anything is called.
"""
from __future__ import annotations

import builtins
import struct

import bz2
import gzip
import io
import lzma
import pickle
import zlib
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from motionfix import limits as _limits
from motionfix.errors import FormatError, UnsafePickleError
from motionfix.fileio import check_input_file
from motionfix.limits import LimitError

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
        fn = getattr(builtins, name)
        table[("builtins", name)] = _Sized(fn) if name in _SIZED else fn
        table[("__builtin__", name)] = table[("builtins", name)]
    for key in list(table):
        if key[1] == "_reconstruct":
            table[key] = _checked_reconstruct
        elif key[1] == "scalar":
            table[key] = _checked_scalar
    table[("collections", "OrderedDict")] = dict
    table[("_codecs", "encode")] = _latin1_bytes  # how protocol 2 pickles bytes
    return table


#: builtins whose call can build a large object from a small argument (``bytearray(6e9)``, ``set(range(1e9))``),
#: with a lower bound of the bytes per element they build.
_SIZED = {"bytes": 1, "bytearray": 1, "set": 32, "frozenset": 32}


class _Sized:
    """An allow-listed builtin whose argument's size is checked against ``max_object_bytes`` before it is called."""

    def __init__(self, fn):
        self.fn = fn
        self.per = _SIZED[fn.__name__]

    def __call__(self, *args):
        if args:
            a = args[0]
            n = a if isinstance(a, int) and not isinstance(a, bool) else len(a) if isinstance(a, range) else 0
            _check_object(n * self.per, f"{self.fn.__name__}({type(a).__name__})")
        return self.fn(*args)


def _source() -> str | None:
    return _reading.get()


def _check_object(nbytes: int, what: str) -> None:
    if nbytes > _limits.current().max_object_bytes:
        raise LimitError(_source(), f"the pickle builds {what} of {nbytes} bytes", limit="max_object_bytes")


def _array_bytes(shape, dtype) -> int:
    try:
        dims = [int(d) for d in (shape if isinstance(shape, (tuple, list)) else (shape,))]
        itemsize = np.dtype(dtype).itemsize if dtype is not None else 8
    except (TypeError, ValueError, OverflowError):
        return 0  # numpy itself rejects it
    n = itemsize
    for d in dims:
        if d < 0:
            return 0
        n *= d
    return n


import re

_SIMPLE_DTYPE = re.compile(r"[<>|=]?[?bBhHiIlLqQpPefdgFDGbiufcSUVOa]\d{0,9}")


def _refuse(what: str):
    raise UnsafePickleError(_source(), f"refused to load: {what}", field="numpy")


def _check_dtype_args(source, args) -> None:
    """``numpy.dtype(code, align, copy)`` as numpy pickles it: a plain type code only (no structured or subarray
    dtypes: their fields could reinterpret bytes as object pointers)."""
    if (not isinstance(args, tuple) or not 1 <= len(args) <= 3 or not isinstance(args[0], str)
            or not _SIMPLE_DTYPE.fullmatch(args[0]) or not all(isinstance(a, bool) for a in args[1:])):
        _refuse(f"numpy.dtype{args!r:.80} is not a plain numeric, string or object type")


def _check_dtype_state(source, inst: np.dtype, state) -> None:
    """A dtype's state must be the one numpy writes for it (only the byte order may differ): a malformed state
    can crash numpy."""
    canon = inst.__reduce__()[2]
    ok = (isinstance(state, tuple) and len(state) == len(canon) and state[0] == canon[0]
          and state[1] in ("<", ">", "|", "=")
          and all(type(a) is type(b) and a == b for a, b in zip(state[2:], canon[2:])))
    if not ok:
        _refuse(f"malformed numpy dtype state {state!r:.80} for {inst}")


def _check_array_state(source, state) -> None:
    """``ndarray.__setstate__((version, shape, dtype, is_fortran, data))`` with data that matches the shape."""
    if not isinstance(state, tuple) or len(state) not in (4, 5):
        _refuse(f"malformed numpy array state {type(state).__name__}")
    shape, dtype, fortran, data = state[-4:]
    if len(state) == 5 and state[0] != 1:
        _refuse(f"numpy array state version {state[0]!r}")
    if (not isinstance(shape, tuple) or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0
                                                 for d in shape)
            or not isinstance(dtype, np.dtype) or not isinstance(fortran, (bool, int))):
        _refuse(f"malformed numpy array state (shape {shape!r:.60}, dtype {dtype!r:.40})")
    nbytes = _array_bytes(shape, dtype)
    _check_object(nbytes, f"an array {shape}")
    if dtype.hasobject:
        if dtype != np.dtype(object) or not isinstance(data, list) or len(data) != int(np.prod(shape, dtype=object)):
            _refuse("object array state without one object per element")
    elif not isinstance(data, (bytes, bytearray)) or len(data) != nbytes:
        _refuse(f"array data of {len(data) if isinstance(data, (bytes, bytearray)) else type(data).__name__} "
                f"bytes for shape {shape} of {dtype} ({nbytes} bytes)")


def _checked_reconstruct(subtype, shape, dtype):
    if subtype is not np.ndarray:
        _refuse(f"_reconstruct of {subtype!r:.60}")
    _check_object(_array_bytes(shape, dtype), "an array")
    return _numpy_core().multiarray._reconstruct(subtype, shape, dtype)


def _checked_scalar(dtype, *args):
    if isinstance(dtype, np.dtype):
        _check_object(dtype.itemsize, "a numpy scalar")
    return _numpy_core().multiarray.scalar(dtype, *args)


def _latin1_bytes(text, encoding="latin1"):
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise pickle.UnpicklingError(f"_codecs.encode with {encoding!r} is not allowed")
    return text.encode("latin1")


#: (module, name) -> object a pickle may reference; everything else is refused.
ALLOWED_GLOBALS: dict[tuple[str, str], Any] = _allowed()
_JOBLIB_WRAPPERS = {("joblib.numpy_pickle", "NumpyArrayWrapper"), ("sklearn.externals.joblib.numpy_pickle",
                                                                     "NumpyArrayWrapper")}


import contextvars

_reading: contextvars.ContextVar[str | None] = contextvars.ContextVar("safe_pickle_source", default=None)


class _Budget:
    """The pickle stream, read through a byte budget: a read of more than remains (the file's rest for a plain
    file, ``max_decompressed_bytes`` for a decompressed stream) fails before anything is allocated."""

    RATIO_CHECK_BYTES = 64 << 20

    def __init__(self, fh: BinaryIO, source: str, size: int | None, raw: BinaryIO | None = None):
        self.fh = fh
        self.source = source
        self.size = size  # bytes the stream can hold at most (file size), or None: decompressed
        self.raw = raw  # the compressed file under a decompressed stream
        lim = _limits.current()
        self.cap = lim.max_decompressed_bytes
        self.ratio = lim.max_compression_ratio
        self.used = 0

    def _check_ratio(self) -> None:
        if self.raw is None or self.used < self.RATIO_CHECK_BYTES:
            return
        try:
            consumed = max(self.raw.tell(), 1)
        except (OSError, ValueError):
            return
        if self.used > self.ratio * consumed:
            raise LimitError(self.source, f"{consumed} compressed bytes decompressed to {self.used} and more "
                                          f"(ratio {self.used / consumed:.0f}: a decompression bomb?)",
                             limit="max_compression_ratio")

    def _room(self, n: int) -> None:
        if self.size is not None and self.used + n > self.size:
            raise FormatError(self.source, f"the pickle declares {n} bytes at offset {self.used}, but the file has "
                                           f"{self.size - self.used} left (truncated or corrupt)")
        if self.used + n > self.cap:
            raise LimitError(self.source, f"the decompressed pickle would exceed {self.cap} bytes (asked for {n} "
                                          f"at offset {self.used})", limit="max_decompressed_bytes")

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0:
            n = (self.size - self.used) if self.size is not None else self.cap - self.used + 1
        self._room(n)
        if self.raw is None or n <= self.RATIO_CHECK_BYTES // 4:
            data = self.fh.read(n)
            self.used += len(data)
            self._check_ratio()
            return data
        parts = []  # a large read from a decompressed stream: in pieces, the ratio checked between them
        left = n
        while left > 0:
            part = self.fh.read(min(left, self.RATIO_CHECK_BYTES // 4))
            if not part:
                break
            parts.append(part)
            left -= len(part)
            self.used += len(part)
            self._check_ratio()
        return b"".join(parts)

    def readline(self, limit: int = -1) -> bytes:
        room = (self.size if self.size is not None else self.cap) - self.used + 1
        data = self.fh.readline(room)
        self.used += len(data)
        if self.used > self.cap:
            self._room(1)
        self._check_ratio()
        return data

    def readinto(self, b) -> int:
        data = self.read(len(b))
        b[:len(data)] = data
        return len(data)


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
        count = 1
        for d in shape:
            if d < 0:
                raise pickle.UnpicklingError(f"negative array dimension {d}")
            count *= d
        nbytes = count * dtype.itemsize
        _check_object(nbytes, f"an array {shape} of {dtype}")
        data = fh.read(nbytes)
        if len(data) != nbytes:
            raise EOFError(f"truncated array data: expected {nbytes} bytes, got {len(data)}")
        a = np.frombuffer(data, dtype=dtype, count=count).copy()
        if order == "F":
            return a.reshape(shape[::-1]).transpose()
        return a.reshape(shape)


class _SafeUnpickler(pickle._Unpickler):  # the pure-Python unpickler: its dispatch table can be extended
    def __init__(self, file: "_Budget", source: str):
        super().__init__(file)
        self.raw_file = file
        self._budget = file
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
        if isinstance(inst, np.ndarray):
            _check_array_state(self.source, self.stack[-1])
        elif isinstance(inst, np.dtype):
            _check_dtype_state(self.source, inst, self.stack[-1])
        super().load_build()
        top = self.stack[-1]
        if isinstance(top, _ArrayWrapper):
            self.stack[-1] = top.read(self)

    def load_reduce(self):
        # the callable was produced by find_class (allow-listed) or is a class this module substitutes
        func = self.stack[-2] if len(self.stack) >= 2 else None
        if func is _ArrayWrapper:
            raise pickle.UnpicklingError("NumpyArrayWrapper cannot be called")
        if func is np.ndarray:
            self._check_ndarray_args(self.stack[-1])
        elif func is np.dtype:
            _check_dtype_args(self.source, self.stack[-1])
        super().load_reduce()

    def _check_ndarray_args(self, args) -> None:
        if not isinstance(args, tuple) or not 1 <= len(args) <= 2:
            raise UnsafePickleError(self.source, "refused to load: numpy.ndarray called with a buffer, offset or "
                                                 "strides (only a shape and a dtype are admitted)",
                                    field="numpy.ndarray")
        dtype = args[1] if len(args) > 1 else None
        if isinstance(args[0], (int, tuple, list)) and not isinstance(args[0], bool):
            _check_object(_array_bytes(args[0], dtype if isinstance(dtype, np.dtype) else None), "an array")

    def load_bytearray8(self):
        n, = struct.unpack("<Q", self.read(8))
        _check_object(n, "a bytearray")
        self._budget._room(0)
        if self._budget.size is not None and n > self._budget.size:
            raise FormatError(self.source, f"BYTEARRAY8 declares {n} bytes, more than the whole file")
        super_read = self.read(n)
        if len(super_read) != n:
            raise EOFError("truncated BYTEARRAY8")
        self.append(bytearray(super_read))

    def load_newobj(self):
        cls = self.stack[-2] if len(self.stack) >= 2 else None
        if cls not in (_ArrayWrapper, np.ndarray, dict, set, frozenset):
            raise UnsafePickleError(self.source, f"refused to load: the pickle constructs {cls!r}",
                                    field=getattr(cls, "__name__", str(cls)))
        args = self.stack[-1]
        if cls is np.ndarray:
            self._check_ndarray_args(args)
        elif cls is frozenset and isinstance(args, tuple) and args and isinstance(args[0], range):
            _check_object(32 * len(args[0]), "a frozenset")
        super().load_newobj()

    def load_newobj_ex(self):
        cls = self.stack[-3] if len(self.stack) >= 3 else None
        if cls not in (_ArrayWrapper, np.ndarray):
            raise UnsafePickleError(self.source, f"refused to load: the pickle constructs {cls!r}",
                                    field=getattr(cls, "__name__", str(cls)))
        if cls is np.ndarray:
            self._check_ndarray_args(self.stack[-2])
        super().load_newobj_ex()

    dispatch = dict(pickle._Unpickler.dispatch)
    dispatch[pickle.BUILD[0]] = load_build
    dispatch[pickle.REDUCE[0]] = load_reduce
    dispatch[pickle.NEWOBJ[0]] = load_newobj
    dispatch[pickle.NEWOBJ_EX[0]] = load_newobj_ex
    dispatch[pickle.BYTEARRAY8[0]] = load_bytearray8


def _decompressed(head: bytes, fh: BinaryIO) -> BinaryIO:
    """A binary stream of the pickle itself, decompressing joblib's compressed formats by their magic bytes."""
    if head.startswith(b"\x1f\x8b"):
        return gzip.GzipFile(fileobj=fh)
    if head.startswith(b"BZh"):
        return bz2.BZ2File(fh)
    if head.startswith(b"\xfd7zXZ"):
        return lzma.LZMAFile(fh)
    if head[:1] == b"x" and len(head) > 1 and (head[0] * 256 + head[1]) % 31 == 0:
        return io.BufferedReader(_ZlibRaw(fh))
    if head.startswith(b"ZF"):
        raise FormatError(None, "joblib < 0.10 multi-file compressed pickles are not supported; re-dump with a "
                                "current joblib")
    return fh


class _ZlibRaw(io.RawIOBase):
    """A zlib stream decompressed as it is read (``zlib.decompress`` of the whole file would inflate a bomb at
    once)."""

    def __init__(self, fh: BinaryIO):
        self.fh = fh
        self.d = zlib.decompressobj()
        self.buf = b""

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        while not self.buf and not self.d.eof:
            data = self.d.unconsumed_tail
            if not data:
                data = self.fh.read(1 << 16)
                if not data:
                    raise EOFError("truncated zlib stream")
            self.buf = self.d.decompress(data, 1 << 20)
        k = min(len(b), len(self.buf))
        b[:k] = self.buf[:k]
        self.buf = self.buf[k:]
        return k


def loads(data: bytes, source: str = "<bytes>") -> Any:
    """Unpickle ``data`` with the allow-list (see :func:`load`)."""
    return _load_stream(io.BytesIO(data), source, len(data))


def _check_nesting(obj: Any, source: str) -> None:
    """Containers nested at most ``max_depth`` deep (a cycle counts as infinitely deep), checked iteratively."""
    cap = _limits.current().max_depth
    seen: dict[int, int] = {}
    todo = [(obj, 0)]
    while todo:
        o, d = todo.pop()
        if isinstance(o, dict):
            children = list(o.keys()) + list(o.values())
        elif isinstance(o, (list, tuple, set, frozenset)):
            children = o
        elif isinstance(o, np.ndarray) and o.dtype.hasobject:
            children = o.ravel().tolist() if o.size <= 1_000_000 else o.flat
        else:
            continue
        if d >= cap:
            raise LimitError(source, f"containers nested deeper than {cap} levels (or a cycle)", limit="max_depth")
        if seen.get(id(o), -1) >= d:
            continue
        seen[id(o)] = d
        todo.extend((c, d + 1) for c in children)


def _load_stream(fh: BinaryIO, source: str, size: int | None) -> Any:
    head = fh.read(6)
    fh.seek(0)
    token = _reading.set(source)
    try:
        stream = _decompressed(head, fh)
        budget = _Budget(stream, source, size, None) if stream is fh else _Budget(stream, source, None, fh)
        obj = _SafeUnpickler(budget, source).load()
        _check_nesting(obj, source)
        return obj
    except FormatError as e:
        if e.path is None:
            raise FormatError(source, str(e)) from e
        raise
    except MemoryError as e:
        raise FormatError(source, "the pickle holds more than fits in memory (raise the limits only for a trusted "
                                  "file)") from e
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError, KeyError, AttributeError,
            OSError, OverflowError, zlib.error, lzma.LZMAError) as e:
        raise FormatError(source, f"not a readable pickle (truncated or corrupt): {type(e).__name__}: {e}") from e
    finally:
        _reading.reset(token)


def load(path: str | Path) -> Any:
    """Unpickle a file, admitting only numpy arrays/dtypes/scalars, joblib array wrappers and builtin containers.

    Raises:
        FileNotFoundError: no such file.
        UnsafePickleError: the pickle references anything else (e.g. ``os.system``); nothing is called.
        FormatError: truncated or corrupt pickle.
    """
    p = check_input_file(path)
    with open(p, "rb") as fh:
        return _load_stream(fh, str(p), p.stat().st_size)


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
