"""The motion data model: an immutable trajectory of a :class:`~motionfix.skeleton.Skeleton`.

A :class:`Motion` never changes after construction: every array is a read-only copy, and "modifying" a motion means
building a new one with :meth:`Motion.replace`.
"""
from __future__ import annotations

import types
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal, Mapping

import numpy as np

from .conventions import QUATERNION_NORM_TOLERANCE
from .skeleton import Skeleton
from .arrays import read_only as _frozen

__all__ = ["Motion", "Observations", "Camera", "LoopMode"]

LoopMode = Literal["none", "wrap"]


def _freeze_meta(v):
    if isinstance(v, Mapping):
        return types.MappingProxyType({k: _freeze_meta(x) for k, x in v.items()})
    if isinstance(v, (list, tuple)):
        return tuple(_freeze_meta(x) for x in v)
    if isinstance(v, np.ndarray):
        return _frozen(v, v.dtype)
    return v


def _thaw_meta(v):
    if isinstance(v, Mapping):
        return {k: _thaw_meta(x) for k, x in v.items()}
    if isinstance(v, tuple):
        return [_thaw_meta(x) for x in v]
    return v


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera.

    Attributes:
        intrinsics: (3, 3) K matrix, pixels.
        rotation: (3, 3) world-to-camera rotation (camera axes: x right, y down, z forward).
        translation: (3,) world-to-camera translation, metres: ``x_cam = R x_world + t``.
        width, height: image size in pixels (0 if unknown).
    """

    intrinsics: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: _frozen(np.eye(3)))
    translation: np.ndarray = field(default_factory=lambda: _frozen(np.zeros(3)))
    width: int = 0
    height: int = 0

    def __post_init__(self):
        for name in ("intrinsics", "rotation", "translation"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) of world points (..., 3)."""
        pc = np.asarray(points, float) @ self.rotation.T + self.translation
        uvw = pc @ self.intrinsics.T
        return uvw[..., :2] / uvw[..., 2:3]


@dataclass(frozen=True, eq=False)
class Observations:
    """What an estimator saw, kept for the optimizer's data terms. Keyed by humanoid joint (or foot point) name.

    Attributes:
        points3d: name -> (T, 3) observed world positions, metres (NaN where missing).
        points3d_confidence: name -> (T,) weights in [0, 1] (0 for gaps).
        keypoints2d: name -> (T, 2) observed pixel coordinates (NaN where missing).
        keypoints2d_confidence: name -> (T,) detector confidences in [0, 1].
        camera: the camera the 2D keypoints were seen through, or ``None``.
    """

    points3d: Mapping[str, np.ndarray] = field(default_factory=dict)
    points3d_confidence: Mapping[str, np.ndarray] = field(default_factory=dict)
    keypoints2d: Mapping[str, np.ndarray] = field(default_factory=dict)
    keypoints2d_confidence: Mapping[str, np.ndarray] = field(default_factory=dict)
    camera: Camera | None = None

    def __post_init__(self):
        for name in ("points3d", "points3d_confidence", "keypoints2d", "keypoints2d_confidence"):
            d = {k: _frozen(v) for k, v in getattr(self, name).items()}
            object.__setattr__(self, name, types.MappingProxyType(d))

    def slice(self, sl: slice) -> "Observations":
        def cut(d):
            return {k: v[sl] for k, v in d.items()}
        return Observations(cut(self.points3d), cut(self.points3d_confidence), cut(self.keypoints2d),
                            cut(self.keypoints2d_confidence), self.camera)

    @property
    def empty(self) -> bool:
        return not self.points3d and not self.keypoints2d

    def translated(self, offset) -> "Observations":
        """The observations of a world moved rigidly by ``offset`` (3,), metres: 3D points move with it, and the
        camera's translation changes so that every world point projects to the same pixel as before (``x_cam = R x
        + t`` with ``x = x' - offset``); 2D keypoints and confidences are unchanged."""
        offset = np.asarray(offset, float)
        cam = self.camera
        if cam is not None:
            cam = Camera(cam.intrinsics, cam.rotation, np.asarray(cam.translation) - np.asarray(cam.rotation) @ offset,
                         cam.width, cam.height)
        return Observations({k: np.asarray(v) + offset for k, v in self.points3d.items()}, self.points3d_confidence,
                            self.keypoints2d, self.keypoints2d_confidence, cam)


class Motion:
    """A motion of a skeleton, sampled uniformly in time.

    Args / attributes (all arrays read-only copies):
        skeleton: the :class:`Skeleton` it moves.
        fps: frames per second (> 0).
        root_position: (T, 3) root (base link) position in the world, metres.
        root_rotation: (T, 4) root orientation in the world, quaternion (x, y, z, w), unit.
        joint_rotations: joint name -> local rotation of every movable joint: (T, 4) unit quaternions (x, y, z, w)
            for spherical joints, (T,) angles in radians for revolute joints.
        loop: ``"wrap"`` if the clip loops (DeepMimic's ``Loop``), else ``"none"``.
        confidence: (T,) per-frame confidence in [0, 1] (1 where not given; 0 marks interpolated gaps).
        observations: :class:`Observations` the optimizer can fit (empty if none).
        metadata: read-only mapping; conventional keys: ``source`` (file), ``format``, ``assumptions`` (list of str:
            what a reader assumed), ``warnings`` (list of str), ``fidelity`` (what retargeting lost), ``status``.

    Quaternions are normalised on construction; a zero or non-finite quaternion raises ``ValueError``.
    """

    def __init__(self, skeleton: Skeleton, fps: float, root_position, root_rotation,
                 joint_rotations: Mapping[str, Any], *, loop: LoopMode = "none", confidence=None,
                 observations: Observations | None = None, metadata: Mapping[str, Any] | None = None):
        fps = float(fps)
        if not np.isfinite(fps) or fps <= 0:
            raise ValueError(f"fps must be positive and finite, got {fps}")
        if loop not in ("none", "wrap"):
            raise ValueError(f"loop must be 'none' or 'wrap', got {loop!r}")
        rp = np.asarray(root_position, float)
        if rp.ndim != 2 or rp.shape[1] != 3 or rp.shape[0] < 1:
            raise ValueError(f"root_position must have shape (T, 3) with T >= 1, got {rp.shape}")
        n = rp.shape[0]
        self.skeleton = skeleton
        self.fps = fps
        self.loop: LoopMode = loop
        _check_finite("root_position", rp)
        self.root_position = _frozen(rp)
        self.root_rotation = _frozen(_unit_quaternions("root_rotation", root_rotation, n))
        joints = {}
        expected = {j.name: j.kind for j in skeleton.movable}
        unknown = sorted(set(joint_rotations) - set(expected))
        if unknown:
            raise ValueError(f"unknown joints {unknown}; {skeleton.name} has {sorted(expected)}")
        missing = sorted(set(expected) - set(joint_rotations))
        if missing:
            raise ValueError(f"missing rotations for joints {missing}")
        for name, kind in expected.items():
            v = joint_rotations[name]
            if kind == "spherical":
                joints[name] = _frozen(_unit_quaternions(name, v, n))
            else:
                a = np.asarray(v, float)
                if a.shape != (n,):
                    raise ValueError(f"joint {name!r}: revolute angles must have shape ({n},), got {a.shape}")
                _check_finite(name, a)
                joints[name] = _frozen(a)
        self.joint_rotations: Mapping[str, np.ndarray] = types.MappingProxyType(joints)
        if confidence is None:
            confidence = np.ones(n)
        c = np.asarray(confidence, float)
        if c.shape != (n,):
            raise ValueError(f"confidence must have shape ({n},), got {c.shape}")
        if np.any(~np.isfinite(c)) or np.any(c < 0) or np.any(c > 1):
            raise ValueError("confidence must lie in [0, 1]")
        self.confidence = _frozen(c)
        self.observations = observations if observations is not None else Observations()
        self.metadata: Mapping[str, Any] = _freeze_meta(dict(metadata or {}))

    # ---- basic properties -----------------------------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return self.root_position.shape[0]

    def __len__(self) -> int:
        return self.n_frames

    @property
    def dt(self) -> float:
        """Frame duration, seconds."""
        return 1.0 / self.fps

    @property
    def duration(self) -> float:
        """Duration in seconds, ``(T - 1) / fps`` (time from the first to the last frame)."""
        return (self.n_frames - 1) / self.fps

    @property
    def times(self) -> np.ndarray:
        """(T,) frame times, seconds from the first frame."""
        return np.arange(self.n_frames) / self.fps

    def __repr__(self) -> str:
        src = self.metadata.get("source", "")
        return f"Motion({self.n_frames} frames at {self.fps:g} fps, {self.skeleton.name}{', ' + src if src else ''})"

    # ---- derived --------------------------------------------------------------------------------------------------
    @cached_property
    def kinematics(self):
        """World frames of every joint (:class:`~motionfix.kinematics.Kinematics`), computed once."""
        from .kinematics import forward_kinematics

        return forward_kinematics(self.skeleton, self.root_position, self.root_rotation, self.joint_rotations)

    @property
    def fk(self):
        """Alias of :attr:`kinematics`."""
        return self.kinematics

    def to_array(self) -> np.ndarray:
        """(T, pose_size) flat pose matrix in :meth:`Skeleton.pose_layout` order (a new, writable array)."""
        layout = self.skeleton.pose_layout()
        out = np.empty((self.n_frames, self.skeleton.pose_size))
        out[:, layout["root_position"]] = self.root_position
        out[:, layout["root_rotation"]] = self.root_rotation
        for j in self.skeleton.movable:
            v = self.joint_rotations[j.name]
            out[:, layout[j.name]] = v if v.ndim == 2 else v[:, None]
        return out

    @classmethod
    def from_array(cls, skeleton: Skeleton, fps: float, poses: np.ndarray, **kwargs) -> "Motion":
        """Build from a (T, pose_size) flat pose matrix (see :meth:`to_array`); ``kwargs`` go to the constructor."""
        poses = np.asarray(poses, float)
        if poses.ndim != 2 or poses.shape[1] != skeleton.pose_size:
            raise ValueError(f"poses must have shape (T, {skeleton.pose_size}), got {poses.shape}")
        layout = skeleton.pose_layout()
        joints = {}
        for j in skeleton.movable:
            v = poses[:, layout[j.name]]
            joints[j.name] = v if j.kind == "spherical" else v[:, 0]
        return cls(skeleton, fps, poses[:, layout["root_position"]], poses[:, layout["root_rotation"]], joints,
                   **kwargs)

    # ---- new motions from this one ---------------------------------------------------------------------------------
    def replace(self, **changes) -> "Motion":
        """A new motion with some constructor arguments replaced (``metadata`` replaces the whole mapping)."""
        args = dict(skeleton=self.skeleton, fps=self.fps, root_position=self.root_position,
                    root_rotation=self.root_rotation, joint_rotations=self.joint_rotations, loop=self.loop,
                    confidence=self.confidence, observations=self.observations, metadata=self.metadata_dict())
        unknown = set(changes) - set(args)
        if unknown:
            raise TypeError(f"unknown Motion fields {sorted(unknown)}")
        args.update(changes)
        return Motion(args.pop("skeleton"), args.pop("fps"), args.pop("root_position"), args.pop("root_rotation"),
                      args.pop("joint_rotations"), **args)

    def metadata_dict(self) -> dict[str, Any]:
        """A mutable deep copy of :attr:`metadata`."""
        return _thaw_meta(self.metadata)

    def with_note(self, key: str, note: str) -> "Motion":
        """A new motion with ``note`` appended to the metadata list ``key`` (e.g. ``"assumptions"``, ``"warnings"``)."""
        meta = self.metadata_dict()
        meta.setdefault(key, []).append(note)
        return self.replace(metadata=meta)

    def slice(self, start: int | None = None, stop: int | None = None) -> "Motion":
        """Frames ``start:stop`` as a new motion (loop mode becomes ``"none"``)."""
        sl = slice(start, stop)
        if len(range(*sl.indices(self.n_frames))) < 1:
            raise ValueError(f"slice {start}:{stop} of a {self.n_frames}-frame motion is empty")
        return self.replace(root_position=self.root_position[sl], root_rotation=self.root_rotation[sl],
                            joint_rotations={k: v[sl] for k, v in self.joint_rotations.items()},
                            confidence=self.confidence[sl], observations=self.observations.slice(sl), loop="none")

    def translated(self, offset) -> "Motion":
        """The motion moved rigidly by ``offset`` (3,), metres, with its observations
        (:meth:`Observations.translated`: 3D points moved, the camera moved so that 2D keypoints stay where they
        are in the image); rotations, confidence and metadata unchanged."""
        offset = np.asarray(offset, float)
        obs = self.observations
        if obs.empty and obs.camera is None:
            return self.replace(root_position=self.root_position + offset)
        return self.replace(root_position=self.root_position + offset, observations=obs.translated(offset))

    def allclose(self, other: "Motion", atol: float = 1e-8) -> bool:
        """Same skeleton, fps, frames and pose values (quaternion sign ignored) within ``atol``."""
        if self.skeleton != other.skeleton or self.n_frames != other.n_frames or abs(self.fps - other.fps) > 1e-9:
            return False
        if not np.allclose(self.root_position, other.root_position, atol=atol):
            return False
        pairs = [(self.root_rotation, other.root_rotation)] + [
            (self.joint_rotations[k], other.joint_rotations[k]) for k in self.joint_rotations]
        for a, b in pairs:
            if a.ndim == 2:
                d = np.minimum(np.abs(a - b).max(axis=-1), np.abs(a + b).max(axis=-1))
                if np.any(d > atol):
                    return False
            elif not np.allclose(a, b, atol=atol):
                return False
        return True


def _check_finite(name: str, a: np.ndarray) -> None:
    bad = ~np.isfinite(a)
    if np.any(bad):
        frame = int(np.argwhere(bad)[0][0])
        raise ValueError(f"{name}: non-finite value at frame {frame}")


def _unit_quaternions(name: str, q, n: int) -> np.ndarray:
    q = np.asarray(q, float)
    if q.shape != (n, 4):
        raise ValueError(f"{name}: quaternions must have shape ({n}, 4), got {q.shape}")
    norms = np.linalg.norm(q, axis=-1)  # as rotations.normalize; non-finite wherever a component is
    if not np.all(np.isfinite(norms)):
        _check_finite(name, q)
    if np.any(norms < 1e-9):
        raise ValueError(f"{name}: zero-norm quaternion at frame {int(np.argmin(norms))}")
    return q / norms[:, None] if np.any(np.abs(norms - 1) > 1e-12) else q


def count_non_unit(q: np.ndarray) -> int:
    """Number of quaternions (rows of (..., 4)) whose norm differs from 1 by more than the conventions' tolerance."""
    return int(np.sum(np.abs(np.linalg.norm(q, axis=-1) - 1) > QUATERNION_NORM_TOLERANCE))
