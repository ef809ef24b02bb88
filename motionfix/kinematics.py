"""Batched forward kinematics of a :class:`~motionfix.skeleton.Skeleton` in numpy.

``forward_kinematics`` maps a pose trajectory to world frames of every joint/link, from which link centres of mass, the
whole-body centre of mass, foot points and the lowest point of every link's collision geometry follow.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Mapping

import numpy as np

from . import rotations as rot
from .conventions import UP_AXIS
from .skeleton import Skeleton

__all__ = ["Kinematics", "forward_kinematics", "local_rotation_matrices"]


_IDENTITY = rot.identity()


def local_rotation_matrices(skeleton: Skeleton, joint_rotations: Mapping[str, np.ndarray], n_frames: int
                            ) -> dict[str, np.ndarray]:
    """Per-joint local rotation matrices (T, 3, 3): joint origin rotation times the joint's own rotation."""
    joints = skeleton.joints[1:]
    spherical = [j for j in joints if j.kind == "spherical"]
    own = {}
    if spherical:  # one conversion for all ball joints: the per-call overhead dominates (T, 4) arrays
        mats = rot.to_matrix(np.stack([np.asarray(joint_rotations[j.name], float) for j in spherical], axis=1))
        own.update({j.name: mats[:, k] for k, j in enumerate(spherical)})
    out = {}
    for j in joints:
        if j.kind == "spherical":
            r = own[j.name]
        elif j.kind == "revolute":
            r = rot.to_matrix(rot.from_axis_angle(j.axis, np.asarray(joint_rotations[j.name], float)))
        else:
            r = np.broadcast_to(np.eye(3), (n_frames, 3, 3))
        out[j.name] = r if np.array_equal(j.origin_rotation, _IDENTITY) else rot.to_matrix(j.origin_rotation) @ r
    return out


def forward_kinematics(skeleton: Skeleton, root_position: np.ndarray, root_rotation: np.ndarray,
                       joint_rotations: Mapping[str, np.ndarray]) -> "Kinematics":
    """World frames of every joint.

    Args:
        skeleton: the skeleton.
        root_position: (T, 3) root (base) position, metres.
        root_rotation: (T, 4) root orientation, quaternion (x, y, z, w).
        joint_rotations: joint name -> (T, 4) local quaternion (spherical) or (T,) angle in radians (revolute).

    Returns:
        :class:`Kinematics` with (T, J, 3) positions and (T, J, 3, 3) rotation matrices in skeleton order.
    """
    root_position = np.asarray(root_position, float)
    n = root_position.shape[0]
    pos = np.empty((n, len(skeleton.joints), 3))
    mat = np.empty((n, len(skeleton.joints), 3, 3))
    pos[:, 0] = root_position
    mat[:, 0] = rot.to_matrix(root_rotation)
    local = local_rotation_matrices(skeleton, joint_rotations, n)
    for j in skeleton.joints[1:]:
        p = j.parent_index
        pos[:, j.index] = pos[:, p] + mat[:, p] @ j.offset
        mat[:, j.index] = mat[:, p] @ local[j.name]
    return Kinematics(skeleton, pos, mat)


@dataclass(frozen=True, eq=False)
class Kinematics:
    """World frames of a skeleton over time (read-only arrays).

    Attributes:
        skeleton: the skeleton.
        positions: (T, J, 3) joint (link frame origin) positions, metres.
        rotations: (T, J, 3, 3) link frame orientations as rotation matrices (world from link).
    """

    skeleton: Skeleton
    positions: np.ndarray
    rotations: np.ndarray

    def __post_init__(self):
        for a in (self.positions, self.rotations):
            a.setflags(write=False)

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    def position(self, name: str) -> np.ndarray:
        """(T, 3) world position of a joint by name."""
        return self.positions[:, self.skeleton.index(name)]

    def rotation(self, name: str) -> np.ndarray:
        """(T, 3, 3) world orientation of a link by name."""
        return self.rotations[:, self.skeleton.index(name)]

    def quaternions(self) -> np.ndarray:
        """(T, J, 4) world orientations as quaternions (x, y, z, w)."""
        return rot.from_matrix(self.rotations)

    def transform_points(self, name: str, local: np.ndarray) -> np.ndarray:
        """World positions (T, P, 3) of points given (P, 3) in the link frame of joint ``name``."""
        i = self.skeleton.index(name)
        return self.positions[:, i, None, :] + np.einsum("tij,pj->tpi", self.rotations[:, i], np.asarray(local))

    @cached_property
    def link_coms(self) -> np.ndarray:
        """(T, J, 3) world positions of every link's centre of mass, metres."""
        coms = np.stack([j.com for j in self.skeleton.joints])  # (J, 3)
        out = self.positions + (self.rotations @ coms[:, :, None])[..., 0]
        out.setflags(write=False)
        return out

    @cached_property
    def com(self) -> np.ndarray:
        """(T, 3) whole-body centre of mass, metres."""
        m = self.skeleton.masses
        out = np.einsum("tji,j->ti", self.link_coms, m) / m.sum()
        out.setflags(write=False)
        return out

    @cached_property
    def foot_points(self) -> np.ndarray:
        """(T, P, 3) world positions of :attr:`Skeleton.foot_points` (heel and toe of each foot), metres."""
        pts = [self.transform_points(fp.joint, fp.offset[None])[:, 0] for fp in self.skeleton.foot_points]
        out = np.stack(pts, axis=1)
        out.setflags(write=False)
        return out

    @cached_property
    def lowest_point_positions(self) -> np.ndarray:
        """(T, J, 3) world position of the lowest point of each link's collision geometry, metres (NaN for links
        without geometry). Sphere: the point under its centre; capsule: under its lower cap's centre; box: its
        lowest corner (on an edge or face centre where the box lies exactly level)."""
        out = np.full((self.n_frames, len(self.skeleton.joints), 3), np.nan)
        up = np.zeros(3)
        up[UP_AXIS] = 1.0
        for j in self.skeleton.joints:
            for s in j.shapes:
                r_link = self.rotations[:, j.index]  # (T, 3, 3)
                centre = self.positions[:, j.index] + r_link @ s.origin  # (T, 3)
                r_shape = r_link @ rot.to_matrix(s.rotation)  # (T, 3, 3), columns: the shape's axes in the world
                up_row = r_shape[:, UP_AXIS, :]  # height change along each shape axis, (T, 3)
                if s.kind == "sphere":
                    low = centre - s.radius * up
                elif s.kind == "capsule":  # axis along the shape's z, cap centres at +-length/2
                    low = centre - (0.5 * s.length * np.sign(up_row[:, 2]))[:, None] * r_shape[:, :, 2] \
                        - s.radius * up
                else:
                    half = 0.5 * np.asarray(s.size)
                    low = centre - np.einsum("tij,tj->ti", r_shape, np.sign(up_row) * half)
                current = out[:, j.index]
                lower = ~(current[:, UP_AXIS] <= low[:, UP_AXIS])  # NaN (no shape yet) or higher
                out[lower, j.index] = low[lower]
        out.setflags(write=False)
        return out

    @cached_property
    def lowest_points(self) -> np.ndarray:
        """(T, J) lowest height (y) reached by each link's collision geometry, metres (+inf for links without)."""
        h = self.lowest_point_positions[..., UP_AXIS]
        out = np.where(np.isnan(h), np.inf, h)
        out.setflags(write=False)
        return out
