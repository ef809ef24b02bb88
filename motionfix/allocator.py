"""The C allocator's settings for long numerical runs (glibc's ``malloc``).

The optimizer allocates and frees arrays of 0.1-4 MB every iteration (Jacobians, Gauss-Newton blocks, factors,
temporaries of the merit). With glibc's defaults such an array is served by ``mmap`` or from the top of the heap,
which ``free`` returns to the operating system, so the next one is faulted in again page by page; on the virtual
machines measured here a page fault costs about 5 us, some 11 000 faults per 300-frame clean. Raising the trim and
``mmap`` thresholds keeps freed memory in the process for reuse: ``trajopt.clean`` on the tiled 300-frame walk ran
1.07-1.10x as fast (median of 10 paired runs, kinematic and kinematic + dynamics), for at most ``trim_mb`` of freed
memory held.

The ``motionfix`` command line and its batch workers call :func:`keep_freed_memory` at start-up; a program using the
library may call it too (it changes the whole process's allocator, so the library never does so on import).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import functools

__all__ = ["keep_freed_memory"]

#: glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


@functools.lru_cache(maxsize=None)
def _mallopt():
    """glibc's ``mallopt`` as a ``ctypes`` function, or ``None`` (another C library, or none found)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        fn = libc.mallopt
        libc.gnu_get_libc_version  # glibc only: musl and others have no tunable thresholds
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int]
    fn.restype = ctypes.c_int
    return fn


def keep_freed_memory(trim_mb: int = 256, mmap_mb: int = 64) -> bool:
    """Keep up to ``trim_mb`` MiB of freed memory at the top of the heap, and serve allocations below ``mmap_mb`` MiB
    from the heap (glibc's ``M_TRIM_THRESHOLD`` and ``M_MMAP_THRESHOLD``). Returns whether the allocator took both
    settings (``False`` where it is not glibc's: nothing changes there).

    Raises:
        ValueError: a threshold that is not a positive number of MiB below 2048.
    """
    for name, v in (("trim_mb", trim_mb), ("mmap_mb", mmap_mb)):
        if not (isinstance(v, int) and 0 < v < 2048):
            raise ValueError(f"{name} must be a whole number of MiB in 1..2047, got {v!r}")
    fn = _mallopt()
    if fn is None:
        return False
    return bool(fn(_M_TRIM_THRESHOLD, trim_mb << 20)) and bool(fn(_M_MMAP_THRESHOLD, mmap_mb << 20))
