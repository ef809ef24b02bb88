"""``single_threaded_blas()``: the one place that pins BLAS to one thread around trajopt's small factorisations."""
from __future__ import annotations

import contextlib

__all__ = ["single_threaded_blas"]


def single_threaded_blas():
    """A context manager inside which BLAS runs on one thread (``threadpoolctl``; a no-op context without it).

    The kinematic solver's banded factorisations and the dynamics stage's QP factorisations are small: BLAS threads
    only contend with the caller's own two-way frame split and with other processes (the measurements are in
    ``benchmarks/bench_clean_speed.md`` and ``benchmarks/bench_dynamics.md``). Results do not depend on it.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn (a pysindy dependency)
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")
