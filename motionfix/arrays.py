"""Array helpers shared by the packages."""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

__all__ = ["read_only", "jsonable", "json_default"]


def read_only(a, dtype=float) -> np.ndarray:
    """A read-only copy of ``a`` as a contiguous array of ``dtype`` (the caller's array is never aliased or frozen)."""
    out = np.array(a, dtype=dtype, copy=True, order="C")
    out.setflags(write=False)
    return out


def jsonable(v):
    """``v`` as plain JSON values: numpy scalars and arrays to numbers and lists, mappings to string-keyed dicts,
    non-finite floats to ``None`` (JSON has no NaN), anything else to its ``str``."""
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(float(v)) else None
    if isinstance(v, Mapping):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    return str(v)


def json_default(o):
    """``json.dumps(..., default=json_default)``: numpy arrays as lists, numpy scalars as numbers, else ``str``."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return str(o)
