"""Frame-wise numerical work split over two cores.

numpy's matrix products and batched linear algebra, LAPACK called through ``ctypes`` and scipy's NNLS release the
GIL while they compute, so work split over frames into two halves runs side by side on a two-core machine. One
worker thread (created on first use, shared by every caller) takes the second half, the calling thread the first.
Each half writes its own frames, so results are the same as on one thread, bit for bit, wherever a frame's result
depends on its own data only.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

__all__ = ["cores", "both", "split_frames"]

_POOL: ThreadPoolExecutor | None = None

#: fewest frames on each side of a split: below, the hand-offs cost more than the halves save (the kinematic solve
#: of the tiled walk on two threads against one: 0.66x as fast at 40 frames, 0.89x at 64, even at 80, 1.11x at 100)
MIN_SPLIT_FRAMES = 48


def cores() -> int:
    """Threads the splits use: 2 where the machine has two or more CPUs, else 1."""
    return 2 if (os.cpu_count() or 1) >= 2 else 1


def _worker() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(1, thread_name_prefix="motionfix")
    return _POOL


def _forget_worker() -> None:
    """In a forked child (a caller's own ``fork`` workers; motionfix's batch engine spawns its workers): the parent's
    worker thread does not exist there, so the child makes its own."""
    global _POOL
    _POOL = None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_worker)


def both(first, second):
    """``(first(), second())``, ``first`` on the worker thread while ``second`` runs on this one (both here, one
    after the other, on a one-CPU machine). An exception of either is raised after both have finished."""
    if cores() < 2:
        return first(), second()
    other = _worker().submit(first)
    try:
        mine = second()
    except BaseException:
        other.exception()  # wait for the worker before raising
        raise
    return other.result(), mine


def split_frames(fn, n_frames: int, min_frames: int = MIN_SPLIT_FRAMES) -> list:
    """``fn(lo, hi)`` over ``[0, n_frames)``: on two halves side by side (results in frame order) where there are
    two cores and at least ``2 * min_frames`` frames, else once over all frames."""
    if cores() < 2 or n_frames < 2 * min_frames:
        return [fn(0, n_frames)]
    mid = n_frames // 2
    theirs, mine = both(lambda: fn(mid, n_frames), lambda: fn(0, mid))
    return [mine, theirs]
