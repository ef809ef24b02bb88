"""FBX writer through Blender: the ``.glb`` of :mod:`data_formats.gltf` (collision meshes on the joint nodes, one
animation channel per joint) converted by Blender's own FBX exporter, run headless with the shipped script
:mod:`data_formats.blender_export` (``blender -b --python-exit-code 1 --python blender_export.py -- ...``).

Needs ``blender`` on ``PATH`` (or its path in ``MOTIONFIX_BLENDER``); tested with Debian's Blender 3.4
(``apt-get install blender``). FBX is y-up here (Blender's exporter defaults: forward -Z, up Y), metres (unit scale
applied), the animation baked on every frame.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from motionfix.errors import FormatError
from motionfix.fileio import atomic_write, check_output_path
from motionfix.motion import Motion

from . import gltf

__all__ = ["save", "blender_executable", "blender_environment", "EXPORT_SCRIPT"]

EXTENSIONS = (".fbx",)
#: The headless export script shipped with the package.
EXPORT_SCRIPT = Path(__file__).with_name("blender_export.py")
#: Seconds Blender may take for one export.
TIMEOUT_S = 300


def blender_executable() -> str | None:
    """Path of the Blender executable (``MOTIONFIX_BLENDER``, else ``blender`` on ``PATH``), or ``None``."""
    env = os.environ.get("MOTIONFIX_BLENDER")
    if env:
        return env if Path(env).is_file() else shutil.which(env)
    return shutil.which("blender")


def blender_environment() -> dict[str, str]:
    """The environment to run Blender in: this one, less this Python's own ``bin`` folders on ``PATH``.

    Blender's embedded Python (Debian's links the system libpython) takes its standard library from the first
    ``python3.x`` it finds on ``PATH``; a virtualenv or pyenv interpreter there makes it load that one's instead, and
    then its glTF importer finds no numpy."""
    import sys

    system = {"/", "/usr", "/usr/local"}  # a system interpreter's own folders are Blender's too
    own = {str(Path(p).resolve()) for p in {sys.prefix, sys.base_prefix, sys.exec_prefix}} - system
    keep = [d for d in os.environ.get("PATH", "").split(os.pathsep)
            if d and not any(str(Path(d).resolve()).startswith(o + os.sep) for o in own)]
    return {**os.environ, "PATH": os.pathsep.join(keep)}


def save(motion: Motion, path: str | Path) -> Path:
    """Write an FBX file atomically through Blender (refuses to overwrite the motion's source file).

    Raises:
        FormatError: Blender is not installed, or its export failed (with the end of its output).
    """
    p = check_output_path(path, [motion.metadata.get("source")])
    blender = blender_executable()
    if blender is None:
        raise FormatError(p, "writing FBX needs Blender: put 'blender' on PATH (e.g. `apt-get install blender`) or "
                             "set MOTIONFIX_BLENDER; .glb (glTF 2.0) needs nothing and most tools import it")
    with tempfile.TemporaryDirectory(prefix="motionfix_fbx_") as tmp:
        glb = Path(tmp) / "motion.glb"
        out = Path(tmp) / "motion.fbx"
        glb.write_bytes(gltf.dumps(motion))
        cmd = [blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(EXPORT_SCRIPT),
               "--", str(glb), str(out), repr(float(motion.fps)), str(motion.n_frames)]
        try:
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S, env=blender_environment())
        except subprocess.TimeoutExpired:
            raise FormatError(p, f"Blender's FBX export took longer than {TIMEOUT_S} s") from None
        if run.returncode != 0 or not out.is_file():
            tail = " | ".join((run.stdout + run.stderr).strip().splitlines()[-3:])
            raise FormatError(p, f"Blender's FBX export failed (exit {run.returncode}): {tail}")
        return atomic_write(p, out.read_bytes(), inputs=[motion.metadata.get("source")])
