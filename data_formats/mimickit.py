"""MimicKit motion files (``.pkl``) for MimicKit's humanoid (the DeepMimic humanoid as MJCF, z-up).

A file is a plain pickle of ``{"loop_mode": int, "fps": number, "frames": (T, 34) float array}``, as MimicKit's
``anim/motion.py`` writes and ``load_motion`` reads it: ``loop_mode`` 0 = clamp, 1 = wrap (its ``LoopMode``
values); a frame is the root (pelvis) position (3, metres, z-up world), the root rotation as an exponential map (3,
radians), then the joint DOFs in the MJCF model's DOF order (:func:`data_formats.mjcf_humanoid.dof_names`: ball joints
as exponential maps, knees and elbows as hinge angles). The arms' rest pose is MimicKit's ``humanoid.xml`` T-pose
(see :mod:`data_formats.mjcf_humanoid`).

Written with ``pickle.dump`` of builtins and numpy arrays only, so :mod:`data_formats.safe_pickle` reads it back.
"""
from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from motionfix import rotations as rot
from motionfix.fileio import atomic_write
from motionfix.motion import Motion

from . import mjcf_humanoid as mjcf

__all__ = ["save", "to_dict", "LOOP_CLAMP", "LOOP_WRAP", "ARMS"]

EXTENSIONS = (".pkl",)
#: MimicKit's ``LoopMode`` values.
LOOP_CLAMP, LOOP_WRAP = 0, 1
#: Rest pose of the arms in MimicKit's ``data/assets/humanoid/humanoid.xml``.
ARMS = "tpose"


def to_dict(motion: Motion, path: str | Path | None = None) -> dict:
    """The MimicKit motion dict of ``motion`` (builtins and one (T, 34) float64 array)."""
    mjcf.check_humanoid(motion, path)
    pos, rots = mjcf.body_frames(motion, arms=ARMS)
    local = mjcf.local_rotations(rots)
    root_rot = rot.to_rotvec(rot.from_matrix(rots[:, 0]))
    frames = np.concatenate([pos[:, 0], root_rot, mjcf.dof_positions(local, ARMS)], axis=1)
    fps = float(motion.fps)
    return {"loop_mode": LOOP_WRAP if motion.loop == "wrap" else LOOP_CLAMP,
            "fps": int(round(fps)) if abs(fps - round(fps)) < 1e-9 else fps,
            "frames": np.ascontiguousarray(frames, dtype=np.float64)}


def save(motion: Motion, path: str | Path) -> Path:
    """Write a MimicKit motion ``.pkl`` atomically (refuses to overwrite the motion's source file)."""
    data = pickle.dumps(to_dict(motion, path), protocol=4)
    return atomic_write(path, data, inputs=[motion.metadata.get("source")])
