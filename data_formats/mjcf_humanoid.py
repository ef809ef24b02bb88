"""The DeepMimic humanoid as the MuJoCo (MJCF) model that MimicKit and Isaac Lab's ``humanoid_amp`` use.

Both simulators ship the DeepMimic humanoid rebuilt as MJCF bodies (``pelvis``, ``torso``, ``head``, upper and lower
arms, hands, thighs, shins, feet) with the same link lengths as ``humanoid.urdf`` at ``globalScaling=0.25``, but in
a **z-up** world facing +x with the character's left at +y, each ball joint written as three hinges ``<joint>_x``,
``_y``, ``_z`` and the knees bending about y. This module maps a motionfix :class:`~motionfix.motion.Motion` onto
that model; the two writers (:mod:`data_formats.mimickit`, :mod:`data_formats.isaaclab`) only add their file
layout. Conversions to z-up and w-first quaternions happen here and in those writers only.

The model is data: :data:`BODIES` (body name, the humanoid joint that moves it, its parent, joint kind, hinge axis,
DOF names). A body's frame at rest is aligned with the model's world, except where its rest pose differs from the
humanoid's zero pose: MimicKit's ``humanoid.xml`` holds the arms out sideways (T-pose), so its arm bodies carry a
rest alignment (``arms="tpose"``); Isaac Lab's ``humanoid_amp`` model hangs them down like the URDF
(``arms="down"``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motionfix import rotations as rot
from motionfix.motion import Motion

__all__ = ["Body", "BODIES", "Y_UP_TO_Z_UP", "body_names", "dof_names", "body_frames", "local_rotations",
           "dof_positions", "hinge_axis", "check_humanoid"]

#: (3, 3) rotation from motionfix's y-up world (x forward, z to the character's right) to the MJCF model's z-up
#: world (x forward, y to its left, z up): ``p_z_up = Y_UP_TO_Z_UP @ p_y_up``.
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
Y_UP_TO_Z_UP.setflags(write=False)


@dataclass(frozen=True)
class Body:
    """One MJCF body.

    Attributes:
        name: MJCF body name.
        joint: the motionfix humanoid joint (link) it corresponds to.
        parent: parent body name (``None`` for the pelvis).
        kind: ``"free"`` (pelvis), ``"spherical"`` (three hinges x, y, z), ``"hinge"`` or ``"fixed"``.
        axis: (3,) hinge axis in the body frame with T-pose arms (hinges only; see :func:`hinge_axis`).
        dofs: MJCF joint names of its degrees of freedom, in DOF order.
    """

    name: str
    joint: str
    parent: str | None
    kind: str
    axis: tuple[float, float, float] | None = None
    dofs: tuple[str, ...] = ()


def _ball(name: str, joint: str, parent: str, dof: str) -> Body:
    return Body(name, joint, parent, "spherical", None, tuple(f"{dof}_{a}" for a in "xyz"))


#: The model's bodies in MJCF document order (the DOF order of a frame).
BODIES: tuple[Body, ...] = (
    Body("pelvis", "root", None, "free"),
    _ball("torso", "chest", "pelvis", "abdomen"),
    _ball("head", "neck", "torso", "neck"),
    *[b for side in ("right", "left") for b in (
        _ball(f"{side}_upper_arm", f"{side}_shoulder", "torso", f"{side}_shoulder"),
        Body(f"{side}_lower_arm", f"{side}_elbow", f"{side}_upper_arm", "hinge", (0.0, 0.0, 1.0), (f"{side}_elbow",)),
        Body(f"{side}_hand", f"{side}_wrist", f"{side}_lower_arm", "fixed"),
    )],
    *[b for side in ("right", "left") for b in (
        _ball(f"{side}_thigh", f"{side}_hip", "pelvis", f"{side}_hip"),
        Body(f"{side}_shin", f"{side}_knee", f"{side}_thigh", "hinge", (0.0, 1.0, 0.0), (f"{side}_knee",)),
        _ball(f"{side}_foot", f"{side}_ankle", f"{side}_shin", f"{side}_ankle"),
    )],
)

_ARM_SIDE = {f"{side}_{part}": side for side in ("right", "left") for part in ("upper_arm", "lower_arm", "hand")}


def body_names() -> list[str]:
    return [b.name for b in BODIES]


def dof_names() -> list[str]:
    return [d for b in BODIES for d in b.dofs]


def _rest_alignment(body: Body, arms: str) -> np.ndarray:
    """(3, 3) rotation from the model body's rest frame to the humanoid link's zero-pose frame, both in z-up axes.

    T-pose arms: the right arm lies along the body's -y at rest, the humanoid's along -z (down): +90 degrees about x
    (y -> z); the left arm along +y: -90 degrees about x. All bodies of an arm share it, so the elbow stays a hinge."""
    if arms == "tpose" and body.name in _ARM_SIDE:
        angle = np.pi / 2 if _ARM_SIDE[body.name] == "right" else -np.pi / 2
        return rot.to_matrix(rot.from_axis_angle(np.array([1.0, 0.0, 0.0]), angle))
    return np.eye(3)


def check_humanoid(motion: Motion, path) -> None:
    """Raise a FormatError naming ``path`` if ``motion`` is not on the DeepMimic humanoid."""
    from motionfix.errors import FormatError

    missing = [b.joint for b in BODIES if b.joint not in motion.skeleton]
    if missing:
        raise FormatError(path, f"the MJCF humanoid needs the DeepMimic humanoid's joints; skeleton "
                                f"{motion.skeleton.name!r} lacks {missing} (retarget it first)")


def body_frames(motion: Motion, arms: str = "down") -> tuple[np.ndarray, np.ndarray]:
    """World frames of the model's bodies: ``(positions (T, B, 3) metres, rotations (T, B, 3, 3) world-from-body)``,
    both in the model's z-up world, bodies in :data:`BODIES` order."""
    if arms not in ("down", "tpose"):
        raise ValueError(f"arms must be 'down' or 'tpose', got {arms!r}")
    fk = motion.kinematics
    idx = motion.skeleton.indices([b.joint for b in BODIES])
    w = Y_UP_TO_Z_UP
    pos = fk.positions[:, idx] @ w.T
    align = np.stack([_rest_alignment(b, arms) for b in BODIES])  # (B, 3, 3)
    rots = w @ fk.rotations[:, idx] @ w.T @ align
    return pos, rots


def local_rotations(body_rotations: np.ndarray) -> np.ndarray:
    """(T, B, 3, 3) body rotations relative to their parent body (the pelvis': its world rotation)."""
    out = np.empty_like(body_rotations)
    index = {b.name: i for i, b in enumerate(BODIES)}
    for i, b in enumerate(BODIES):
        if b.parent is None:
            out[:, i] = body_rotations[:, i]
        else:
            out[:, i] = np.swapaxes(body_rotations[:, index[b.parent]], -1, -2) @ body_rotations[:, i]
    return out


def hinge_axis(body: Body, arms: str = "down") -> np.ndarray:
    """(3,) axis of a hinge body in its frame. The elbows turn about the body's z with T-pose arms (MimicKit's
    model) and about its y with the arms down (Isaac Lab's ``humanoid_amp`` model, as Isaac Gym's AMP humanoid)."""
    if body.name in _ARM_SIDE and arms == "down":
        return np.array([0.0, 1.0, 0.0])
    return np.asarray(body.axis, float)


def dof_positions(local: np.ndarray, arms: str = "down") -> np.ndarray:
    """(T, D) DOF values in :func:`dof_names` order from (T, B, 3, 3) local rotations: a ball joint's three values
    are the exponential map (rotation vector, radians) of its local rotation, as MimicKit's ``rot_to_dof`` and
    Isaac Gym/Lab AMP motions store them; a hinge's value is its twist angle about its axis (radians)."""
    cols = []
    for i, b in enumerate(BODIES):
        if b.kind == "spherical":
            cols.append(rot.to_rotvec(rot.from_matrix(local[:, i])))
        elif b.kind == "hinge":
            _, angle = rot.swing_twist(rot.from_matrix(local[:, i]), hinge_axis(b, arms))
            cols.append(angle[:, None])
    return np.concatenate(cols, axis=1)
