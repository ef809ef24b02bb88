"""Array helpers shared by the packages."""
from __future__ import annotations

import numpy as np

__all__ = ["read_only"]


def read_only(a, dtype=float) -> np.ndarray:
    """A read-only copy of ``a`` as a contiguous array of ``dtype`` (the caller's array is never aliased or frozen)."""
    out = np.array(a, dtype=dtype, copy=True, order="C")
    out.setflags(write=False)
    return out
