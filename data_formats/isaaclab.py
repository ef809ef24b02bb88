"""Isaac Lab ``humanoid_amp`` motion files (``.npz``), as its ``motions/motion_loader.py`` reads them.

Arrays (``T`` frames, ``D`` = 28 DOFs, ``B`` = 15 bodies; z-up world, metres, radians, seconds):

* ``fps`` () frame rate, Hz; ``dof_names`` (D,) and ``body_names`` (B,) unicode strings (the MJCF humanoid's joint
  and body names, :mod:`data_formats.mjcf_humanoid`; the environment reorders by name);
* ``dof_positions`` (T, D): ball joints as exponential maps (``<joint>_x, _y, _z``), hinges as angles;
* ``dof_velocities`` (T, D), rad/s: a ball joint's angular velocity in its child body's frame, a hinge's angle rate;
* ``body_positions`` (T, B, 3), metres; ``body_rotations`` (T, B, 4) world-from-body quaternions **(w, x, y, z)**;
* ``body_linear_velocities`` (T, B, 3), m/s, and ``body_angular_velocities`` (T, B, 3), rad/s, world frame.

Velocities come from :mod:`motionfix.derivatives` (the project's one derivative module). Arrays are float32, as
the loader converts them. Arms hang down at rest, like ``humanoid.urdf``.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from motionfix import derivatives, rotations as rot
from motionfix.fileio import atomic_write
from motionfix.motion import Motion

from . import mjcf_humanoid as mjcf

__all__ = ["save", "to_arrays", "ARMS"]

EXTENSIONS = (".npz",)
#: Rest pose of the arms in Isaac Lab's ``humanoid_amp`` model.
ARMS = "down"


def _dof_velocities(local: np.ndarray, dt: float) -> np.ndarray:
    """(T, D) DOF rates, rad/s (ball joints: angular velocity in the child body's frame)."""
    cols = []
    for i, b in enumerate(mjcf.BODIES):
        if b.kind == "spherical":
            cols.append(derivatives.angular_velocity(rot.from_matrix(local[:, i]), dt, frame="body"))
        elif b.kind == "hinge":
            _, angle = rot.swing_twist(rot.from_matrix(local[:, i]), mjcf.hinge_axis(b, ARMS))
            cols.append(derivatives.velocity(np.unwrap(angle), dt)[:, None])
    return np.concatenate(cols, axis=1)


def to_arrays(motion: Motion, path: str | Path | None = None) -> dict[str, np.ndarray]:
    """The ``humanoid_amp`` arrays of ``motion`` (see the module docstring)."""
    mjcf.check_humanoid(motion, path)
    pos, rots = mjcf.body_frames(motion, arms=ARMS)
    local = mjcf.local_rotations(rots)
    quat = rot.continuous(rot.from_matrix(rots), axis=0)  # (T, B, 4) xyzw
    dt = motion.dt
    f32 = np.float32
    return {
        "fps": np.array(motion.fps, dtype=np.float64),
        "dof_names": np.array(mjcf.dof_names()),
        "body_names": np.array(mjcf.body_names()),
        "dof_positions": mjcf.dof_positions(local, ARMS).astype(f32),
        "dof_velocities": _dof_velocities(local, dt).astype(f32),
        "body_positions": pos.astype(f32),
        "body_rotations": np.concatenate([quat[..., 3:4], quat[..., :3]], axis=-1).astype(f32),  # w-first
        "body_linear_velocities": derivatives.velocity(pos, dt).astype(f32),
        "body_angular_velocities": derivatives.angular_velocity(quat, dt, frame="world").astype(f32),
    }


def save(motion: Motion, path: str | Path) -> Path:
    """Write a ``humanoid_amp`` motion ``.npz`` atomically (refuses to overwrite the motion's source file)."""
    buf = io.BytesIO()
    np.savez(buf, **to_arrays(motion, path))
    return atomic_write(path, buf.getvalue(), inputs=[motion.metadata.get("source")])
