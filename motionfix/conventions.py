"""The one place that states motionfix's conventions.

Every array in motionfix follows these rules; readers and writers convert at the file boundary and nowhere else.

* **World frame**: right-handed, **y up**. The ground is the plane ``y = ground height`` (0 unless fitted). The
  DeepMimic humanoid faces +x in its zero pose; +z is its left-right axis (left side at -z).
* **Units**: metres, seconds, radians, kilograms, newtons. Frame rates are in frames per second (Hz).
* **Quaternions**: ``(x, y, z, w)`` (scalar last), the order of SciPy's ``Rotation.from_quat`` and of PyBullet.
  The DeepMimic motion file stores ``(w, x, y, z)``; :mod:`data_formats.deepmimic` converts in its reader and writer
  only. Quaternions are unit length; a motion's quaternions are normalised on construction.
* **Rotations of joints** are local: the rotation of a joint's child link relative to the joint frame (the parent link
  frame translated and rotated by the URDF joint origin), exactly as PyBullet's ``resetJointStateMultiDof`` takes them.
  Spherical joints carry a quaternion, revolute joints (knees, elbows) an angle about their URDF axis.
* **Shapes**: ``T`` frames, ``J`` joints, ``P`` points. Per-frame arrays have the frame axis first.
* **Gravity**: :data:`GRAVITY` (m/s^2), pointing down the y axis.
"""
from __future__ import annotations

import numpy as np

#: Index of the vertical axis in a position vector.
UP_AXIS: int = 1
#: Indices of the two horizontal axes.
HORIZONTAL_AXES: tuple[int, int] = (0, 2)
#: Unit vector pointing up, shape (3,).
UP: np.ndarray = np.array([0.0, 1.0, 0.0])
#: Standard gravity, m/s^2.
G: float = 9.81
#: Gravity acceleration vector in the world frame, m/s^2, shape (3,).
GRAVITY: np.ndarray = np.array([0.0, -G, 0.0])
#: Quaternion component order used internally.
QUATERNION_ORDER: str = "xyzw"
#: Identity quaternion in internal order.
IDENTITY_QUATERNION: np.ndarray = np.array([0.0, 0.0, 0.0, 1.0])
#: The global scale DeepMimic applies to ``pybullet_data/humanoid/humanoid.urdf``.
HUMANOID_URDF_SCALE: float = 0.25
#: Tolerance on quaternion norms before a reader reports that it normalised them.
QUATERNION_NORM_TOLERANCE: float = 1e-3

for _a in (UP, GRAVITY, IDENTITY_QUATERNION):
    _a.setflags(write=False)
