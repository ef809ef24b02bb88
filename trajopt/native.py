"""C code compiled once per machine into cached shared libraries (the stage functions, the solver's kernels).

Nothing here is needed: every caller has a pure numpy or CasADi path for when :func:`build` returns ``None`` (no C
compiler, a failed compilation, or ``MOTIONFIX_NO_COMPILE=1``). Libraries are cached under
``$MOTIONFIX_CACHE/trajopt`` (default ``~/.cache/motionfix/trajopt``), named by a hash of their source and flags, and
written atomically, so concurrent processes never load a half-written file.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

__all__ = ["enabled", "cache_dir", "build"]


def enabled() -> bool:
    """Whether compiling is allowed (``MOTIONFIX_NO_COMPILE`` unset, empty or ``0``) and a C compiler is found."""
    return os.environ.get("MOTIONFIX_NO_COMPILE", "") in ("", "0") and _compiler() is not None


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def cache_dir() -> Path:
    """Where the compiled libraries are kept."""
    base = os.environ.get("MOTIONFIX_CACHE") or os.path.join(os.environ.get("XDG_CACHE_HOME")
                                                              or os.path.expanduser("~/.cache"), "motionfix")
    return Path(base) / "trajopt"


def build(source: bytes, stem: str, cflags: tuple[str, ...], salt: bytes = b"", timeout: float = 300.0
          ) -> str | None:
    """The path of a shared library compiled from the C ``source`` with ``cflags`` (cached: compiled only where no
    library of the same source, flags and ``salt`` exists yet), or ``None`` where compiling is off or fails."""
    if not enabled():
        return None
    key = hashlib.sha1(source + salt + " ".join(cflags).encode()).hexdigest()[:16]
    cache = cache_dir()
    lib = cache / f"{stem}_{key}.so"
    if lib.is_file():
        return str(lib)
    try:
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp, f"{stem}.c")
            src.write_bytes(source)
            out = cache / f".{stem}_{key}.{os.getpid()}.so"
            subprocess.run([_compiler(), *cflags, str(src), "-o", str(out)], check=True, capture_output=True,
                           timeout=timeout)
            os.replace(out, lib)
    except (OSError, subprocess.SubprocessError):
        return None
    return str(lib)
