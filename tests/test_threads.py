"""motionfix.threads: frame-wise work on two halves, in order, with errors passed on."""
import threading

import numpy as np
import pytest

from motionfix import threads


def test_split_frames_covers_every_frame_once_in_order():
    n = 4 * threads.MIN_SPLIT_FRAMES + 3
    out = np.zeros(n, int)
    seen = []

    def fn(lo, hi):
        out[lo:hi] += 1
        seen.append(threading.current_thread().name)
        return lo, hi

    parts = threads.split_frames(fn, n)
    np.testing.assert_array_equal(out, 1)
    assert [p[0] for p in parts] == sorted(p[0] for p in parts) and parts[0][0] == 0 and parts[-1][1] == n
    if threads.cores() >= 2:
        assert len(parts) == 2 and any(name.startswith("motionfix") for name in seen)
    # few frames: one call over all of them
    assert threads.split_frames(lambda lo, hi: (lo, hi), threads.MIN_SPLIT_FRAMES) == [(0, threads.MIN_SPLIT_FRAMES)]


def test_both_returns_in_order_and_raises_either_error():
    assert threads.both(lambda: 1, lambda: 2) == (1, 2)

    def boom():
        raise ValueError("worker failed")

    with pytest.raises(ValueError, match="worker failed"):
        threads.both(boom, lambda: 2)
    with pytest.raises(KeyError):
        threads.both(lambda: 1, lambda: {}["missing"])


def test_one_cpu_runs_everything_here(monkeypatch):
    monkeypatch.setattr(threads.os, "cpu_count", lambda: 1)
    assert threads.cores() == 1
    names = []
    threads.split_frames(lambda lo, hi: names.append(threading.current_thread().name), 1000)
    threads.both(lambda: names.append(threading.current_thread().name), lambda: None)
    assert names == [threading.current_thread().name] * 2


def test_a_forked_child_gets_its_own_worker():
    """A worker process forked after the parent used the worker thread must not wait on the parent's (absent) one."""
    import multiprocessing as mp

    if "fork" not in mp.get_all_start_methods():
        pytest.skip("no fork on this platform")
    threads.both(lambda: 1, lambda: 2)  # the parent's worker exists
    with mp.get_context("fork").Pool(1) as pool:
        result = pool.apply_async(_split_in_child).get(timeout=60)
    n = 4 * threads.MIN_SPLIT_FRAMES
    assert result == ([(0, n // 2), (n // 2, n)] if threads.cores() >= 2 else [(0, n)])


def _split_in_child():
    return threads.split_frames(lambda lo, hi: (lo, hi), 4 * threads.MIN_SPLIT_FRAMES)
