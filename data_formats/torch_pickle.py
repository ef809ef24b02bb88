"""PyTorch files read as numpy arrays without importing torch and without running pickled code.

* :func:`load` reads a ``torch.save`` zip archive (``<name>/data.pkl`` + ``<name>/data/<key>`` raw storages, the
  format of torch >= 1.6) such as GVHMR's ``hmr4d_results.pt``.
* :func:`load_npy` reads an ``np.save``'d object ``.npy`` (e.g. TRAM's ``hps_track_*.npy``: a dict pickled by numpy),
  including torch tensors pickled inside it (their storages are ``torch.save`` archives embedded as bytes).

Both use :mod:`data_formats.safe_pickle`'s restricted unpickler, extended only by what tensors are made of:
``torch._utils._rebuild_tensor_v2`` (rebuilt here as a numpy array from the storage, offset, size and stride, bounds
checked), the typed storage classes (``torch.FloatStorage`` ...: a dtype), persistent storage ids (read from the
archive) and ``torch.storage._load_from_bytes`` (parsed here as an archive). Every tensor comes back as a numpy array
(a copy); any other global is refused with :class:`~motionfix.errors.UnsafePickleError`.
"""
from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from motionfix.errors import FormatError, UnsafePickleError
from motionfix.fileio import check_input_file

from .safe_pickle import _SafeUnpickler

__all__ = ["load", "loads_archive", "load_npy", "is_torch_zip"]

#: torch storage class name -> numpy dtype (little-endian, the byte order torch writes on every platform we meet).
STORAGE_DTYPES: dict[str, np.dtype] = {
    "FloatStorage": np.dtype("<f4"), "DoubleStorage": np.dtype("<f8"), "HalfStorage": np.dtype("<f2"),
    "LongStorage": np.dtype("<i8"), "IntStorage": np.dtype("<i4"), "ShortStorage": np.dtype("<i2"),
    "CharStorage": np.dtype("i1"), "ByteStorage": np.dtype("u1"), "BoolStorage": np.dtype("?"),
}


class _StorageType:
    def __init__(self, name: str):
        self.name = name
        self.dtype = STORAGE_DTYPES[name]


def _rebuild_tensor(storage, offset, size, stride, requires_grad=False, hooks=None, metadata=None):
    if not isinstance(storage, np.ndarray) or storage.ndim != 1:
        raise pickle.UnpicklingError("tensor without a storage")
    try:
        offset = int(offset)
        size = tuple(int(s) for s in size)
        stride = tuple(int(s) for s in stride)
    except (TypeError, ValueError):
        raise pickle.UnpicklingError("tensor size/stride are not integers") from None
    if len(size) != len(stride) or offset < 0 or any(s < 0 for s in size) or any(s < 0 for s in stride):
        raise pickle.UnpicklingError(f"bad tensor geometry size {size} stride {stride} offset {offset}")
    if any(s == 0 for s in size):
        return np.zeros(size, storage.dtype)
    last = offset + sum((n - 1) * s for n, s in zip(size, stride))
    if last >= len(storage):
        raise pickle.UnpicklingError(f"tensor reaches element {last} of a storage of {len(storage)}")
    item = storage.itemsize
    view = np.lib.stride_tricks.as_strided(storage[offset:], shape=size, strides=tuple(s * item for s in stride),
                                           writeable=False)
    return np.array(view)


class _TorchUnpickler(_SafeUnpickler):
    def __init__(self, file, source: str, storages=None):
        super().__init__(file, source)
        self._storages = storages  # key -> raw bytes reader, for archives

    def find_class(self, module: str, name: str):
        if module == "torch" and name in STORAGE_DTYPES:
            return _StorageType(name)
        if (module, name) in (("torch._utils", "_rebuild_tensor_v2"), ("torch._utils", "_rebuild_tensor")):
            return _rebuild_tensor
        if (module, name) == ("torch.storage", "_load_from_bytes"):
            return self._from_bytes
        return super().find_class(module, name)

    def _from_bytes(self, data):
        if not isinstance(data, (bytes, bytearray)):
            raise pickle.UnpicklingError("_load_from_bytes without bytes")
        return loads_archive(bytes(data), f"{self.source} (embedded tensor)")

    def persistent_load(self, pid):
        if self._storages is None:
            raise pickle.UnpicklingError("persistent id outside a torch archive")
        if (not isinstance(pid, tuple) or len(pid) not in (5, 6) or pid[0] != "storage"
                or not isinstance(pid[1], _StorageType)):
            raise pickle.UnpicklingError(f"unsupported persistent id {pid!r:.80}")
        _, st, key, _location, numel = pid[:5]
        if len(pid) == 6 and pid[5] is not None:
            raise pickle.UnpicklingError("storage views (legacy torch < 1.0 files) are not supported")
        raw = self._storages(str(key))
        n = int(numel)
        if n < 0 or len(raw) < n * st.dtype.itemsize:
            raise pickle.UnpicklingError(f"storage {key} holds {len(raw)} bytes, fewer than {n} x {st.name}")
        return np.frombuffer(raw, dtype=st.dtype, count=n)

    def load_reduce(self):
        func = self.stack[-2] if len(self.stack) >= 2 else None
        if isinstance(func, _StorageType):
            raise pickle.UnpicklingError("storage classes cannot be called")
        super().load_reduce()

    dispatch = dict(_SafeUnpickler.dispatch)
    dispatch[pickle.REDUCE[0]] = load_reduce
    dispatch[pickle.BINPERSID[0]] = pickle._Unpickler.load_binpersid
    dispatch[pickle.PERSID[0]] = pickle._Unpickler.load_persid


def is_torch_zip(path: str | Path) -> bool:
    """True if ``path`` is a zip archive holding a ``*/data.pkl`` (a ``torch.save`` file)."""
    try:
        with zipfile.ZipFile(path) as z:
            return any(n.endswith("/data.pkl") or n == "data.pkl" for n in z.namelist())
    except (zipfile.BadZipFile, OSError):
        return False


_ERRORS = (pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError, KeyError, AttributeError,
           MemoryError, zipfile.BadZipFile, OSError)


def _load_zip(z: zipfile.ZipFile, source: str) -> Any:
    pkl = [n for n in z.namelist() if n.endswith("/data.pkl") or n == "data.pkl"]
    if len(pkl) != 1:
        raise FormatError(source, "not a torch.save archive (no single data.pkl inside the zip)")
    prefix = pkl[0][: -len("data.pkl")]
    order = prefix + "byteorder"
    if order in z.namelist() and z.read(order).strip() not in (b"little", b""):
        raise FormatError(source, f"big-endian torch archive ({z.read(order)!r}) is not supported")
    cache: dict[str, bytes] = {}

    def storage(key: str) -> bytes:
        if key not in cache:
            try:
                cache[key] = z.read(f"{prefix}data/{key}")
            except KeyError:
                raise pickle.UnpicklingError(f"storage {key!r} missing from the archive") from None
        return cache[key]

    try:
        return _TorchUnpickler(io.BytesIO(z.read(pkl[0])), source, storage).load()
    except (UnsafePickleError, FormatError):
        raise
    except _ERRORS as e:
        raise FormatError(source, f"not a readable torch file (truncated or corrupt): {type(e).__name__}: {e}") \
            from None


def _load_legacy(data: bytes, source: str) -> Any:
    """torch's pre-zip ``torch.save`` stream (what pickling a storage embeds): pickles of the magic number, protocol
    version and system info, the object (storages as persistent ids), the sorted storage keys, then per storage an
    int64 element count and the raw bytes."""
    fh = io.BytesIO(data)
    try:
        for _ in range(3):  # magic number, protocol version, sys_info: plain values
            _SafeUnpickler(fh, source).load()
        start = fh.tell()
        for op, _arg, pos in pickle_ops(fh):
            pass
        keys = _SafeUnpickler(fh, source).load()
        if not isinstance(keys, list):
            raise pickle.UnpicklingError("storage key list missing")
        # element sizes come from the persistent ids; read sizes first, bytes sliced per key below
        raw: dict[str, tuple[int, int]] = {}
        for k in keys:
            head = fh.read(8)
            if len(head) != 8:
                raise EOFError("truncated storage header")
            n = int.from_bytes(head, "little", signed=True)
            raw[str(k)] = (fh.tell(), n)
            # the element size is not in the stream: find the next header by trying the dtypes' sizes is
            # ambiguous, so only a single trailing storage (what a pickled storage holds) is supported
            if len(keys) > 1:
                raise pickle.UnpicklingError("several storages in one legacy stream are not supported")
        end = len(data)

        def storage(key: str) -> bytes:
            if key not in raw:
                raise pickle.UnpicklingError(f"storage {key!r} missing from the stream")
            off, _n = raw[key]
            return data[off:end]

        fh.seek(start)
        return _TorchUnpickler(fh, source, storage).load()
    except (UnsafePickleError, FormatError):
        raise
    except _ERRORS as e:
        raise FormatError(source, f"not a readable torch stream (truncated or corrupt): {type(e).__name__}: {e}") \
            from None


def pickle_ops(fh):
    """The opcodes of the pickle at ``fh``'s position, leaving ``fh`` after its STOP (nothing is executed)."""
    import pickletools

    return pickletools.genops(fh)


def loads_archive(data: bytes, source: str = "<bytes>") -> Any:
    """The object in a ``torch.save`` file given as bytes: a zip archive, or the legacy stream a pickled storage
    embeds."""
    try:
        z = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile:
        return _load_legacy(data, source)
    with z:
        return _load_zip(z, source)


def load(path: str | Path) -> Any:
    """The object a ``torch.save`` zip archive holds, tensors as numpy arrays; nothing pickled is executed.

    Raises:
        FileNotFoundError: no such file.
        UnsafePickleError: the pickle references anything but tensors, numpy arrays and builtin containers.
        FormatError: not a zip archive (e.g. a legacy pre-1.6 torch file), truncated or corrupt.
    """
    p = check_input_file(path)
    try:
        z = zipfile.ZipFile(p)
    except (zipfile.BadZipFile, OSError) as e:
        raise FormatError(p, f"not a torch.save zip archive ({e}); legacy pre-1.6 torch files are not supported") \
            from None
    with z:
        return _load_zip(z, str(p))


def load_npy(path: str | Path) -> Any:
    """The object an ``np.save``'d ``.npy`` holds: a numeric array as is, an object array (a pickled dict, as
    ``np.save(path, dict)`` writes) through the restricted unpickler, torch tensors inside as numpy arrays. A 0-d
    object array is unwrapped (what ``np.load(...).item()`` gives)."""
    p = check_input_file(path)
    try:
        with open(p, "rb") as f:
            version = np.lib.format.read_magic(f)
            header = {(1, 0): np.lib.format.read_array_header_1_0,
                      (2, 0): np.lib.format.read_array_header_2_0}.get(version)
            if header is None:
                raise ValueError(f"unsupported .npy format version {version}")
            shape, fortran, dtype = header(f)
            if not dtype.hasobject:
                count = int(np.prod(shape)) if shape else 1
                a = np.fromfile(f, dtype=dtype, count=count)
                if a.size != count:
                    raise ValueError(f"truncated array: {a.size} of {count} values")
                return a.reshape(shape[::-1]).T if fortran else a.reshape(shape)
            data = f.read()
    except (OSError, ValueError, EOFError) as e:
        raise FormatError(p, f"not a readable .npy file: {e}") from None
    try:
        obj = _TorchUnpickler(io.BytesIO(data), str(p)).load()
    except (UnsafePickleError, FormatError):
        raise
    except _ERRORS as e:
        raise FormatError(p, f"not a readable pickled .npy (truncated or corrupt): {type(e).__name__}: {e}") \
            from None
    if isinstance(obj, np.ndarray) and obj.dtype == object and obj.shape == ():
        obj = obj.item()
    return obj
