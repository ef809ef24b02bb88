"""motionfix.allocator: glibc's malloc thresholds, set in a child process (the setting is process-wide)."""
from __future__ import annotations

import subprocess
import sys

import pytest

from motionfix.allocator import _mallopt, keep_freed_memory


def test_bad_thresholds_are_refused():
    for bad in (0, -1, 2048, 1.5, "64"):
        with pytest.raises(ValueError, match="whole number of MiB"):
            keep_freed_memory(trim_mb=bad)
        with pytest.raises(ValueError, match="whole number of MiB"):
            keep_freed_memory(mmap_mb=bad)


def test_thresholds_keep_freed_memory_in_a_child():
    """Where the C library is glibc, both settings are taken, and afterwards a loop that allocates and frees arrays
    of a few hundred kB (the solver's temporaries) faults in no new pages."""
    if _mallopt() is None:
        pytest.skip("not glibc: nothing to tune")
    code = (
        "import resource, numpy as np\n"
        "from motionfix.allocator import keep_freed_memory\n"
        "assert keep_freed_memory()\n"
        "v = np.random.default_rng(0).normal(size=(300, 102))\n"
        "for _ in range(20): float(np.sum(v * v * v))\n"
        "f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt\n"
        "for _ in range(200): float(np.sum(v * v * v))\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert int(out.stdout.strip()) < 50  # 200 rounds of two 240 kB temporaries: no page faulted twice
