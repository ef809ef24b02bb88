"""Retargeting other skeletons' motion onto the DeepMimic humanoid.

Two routes, both ending in a :class:`~motionfix.motion.Motion` on :meth:`Skeleton.humanoid`:

* **By rotation** (:func:`retarget_rotations`, used for SMPL/AMASS/VIBE and BVH): rotations do not depend on body
  proportions, so every humanoid link takes the world orientation of the source segment it is mapped to (a name ->
  name table, :class:`JointMap`), corrected for the difference of the two rest poses. The correction is computed from
  the skeletons themselves: a body-frame alignment ``B`` from the rest hip line and up axis, and for the limbs the
  rotation taking the humanoid's rest limb direction (hip -> ankle, shoulder -> wrist, from its zero-pose FK) onto the
  source's (SMPL's T-pose has the arms out, the humanoid's zero pose has them down). Knees and elbows are hinges: the
  local rotation is split by swing-twist about the hinge axis, the twist kept (clamped to the joint limits) and the
  swing discarded; the discarded angle is the per-frame *fidelity* figure stored in ``metadata["fidelity"]``.

  For a humanoid link ``h`` mapped to source segment ``s``: ``G_h = W G_s B^T A_h``, where ``G`` are world-from-link
  rotations, ``W`` the source-world -> humanoid-world axis conversion and ``A_h`` the rest alignment.
  :func:`source_global_rotations` inverts the map (used to write synthetic SMPL/VIBE data in the tests).

* **By inverse kinematics from 3D joint positions** (:func:`positions_to_humanoid`, used for VideoPose3D): the root
  and chest frames follow from the hip and shoulder lines and the spine, each limb's swing and twist from its
  upper and lower bone directions, the hinge angle from the angle between them. Bone lengths are the humanoid's:
  the input is scaled by the ratio of the humanoid's leg length to the source's, and the rescaled skeleton (source
  directions, humanoid lengths) is what :func:`rescale_to_humanoid` returns for the optimizer's 3D observations.

Shapes: ``T`` frames, ``S`` source joints. Rotations are (T, S, 3, 3) matrices (world from link) unless stated.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from . import rotations as rot
from .conventions import UP
from .motion import Motion, Observations
from .skeleton import Skeleton

__all__ = [
    "SourceSkeleton", "JointMap", "LIMB_DIRECTIONS", "HINGE_CHAINS", "IK_JOINTS", "IK_KEEP_SIDE", "body_alignment",
    "rest_alignments", "BodyFrame", "posed_body_frame", "rest_body_frame", "TRUNK_FRAMES", "retarget_rotations", "source_global_rotations", "positions_to_humanoid",
    "rescale_to_humanoid", "leg_length", "humanoid_leg_length", "source_leg_length", "minimal_rotation",
    "axis_conversion",
]

#: Humanoid joint -> (from, to) humanoid joints whose rest direction defines the limb alignment of that joint.
#: Upper and lower limb share one direction so that a straight rest limb stays straight (no hinge swing at rest).
LIMB_DIRECTIONS: dict[str, tuple[str, str]] = {
    f"{side}_{j}": (f"{side}_{a}", f"{side}_{b}")
    for side in ("left", "right")
    for j, (a, b) in {"hip": ("hip", "ankle"), "knee": ("hip", "ankle"),
                      "shoulder": ("shoulder", "wrist"), "elbow": ("shoulder", "wrist")}.items()
}

#: Hinge joint -> (upper joint, hinge joint, end joint) of its limb, for inverse kinematics.
HINGE_CHAINS: dict[str, tuple[str, str, str]] = {
    f"{side}_{hinge}": (f"{side}_{a}", f"{side}_{hinge}", f"{side}_{b}")
    for side in ("left", "right")
    for hinge, (a, b) in {"knee": ("hip", "ankle"), "elbow": ("shoulder", "wrist")}.items()
}

#: Joint positions :func:`positions_to_humanoid` needs (humanoid names); ``chest``, ``head``, ``*_heel`` and
#: ``*_toe`` are used when given.
IK_JOINTS: tuple[str, ...] = ("root", "neck") + tuple(
    f"{s}_{j}" for s in ("left", "right") for j in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist"))

_SIDES = ("left", "right")

#: Hinges whose upper joint turns less than 90 degrees about its bone (hip rotation): inverse kinematics keeps their
#: bend on the natural side of the parent's forward axis instead of turning the thigh half round for a knee bent
#: backwards. Shoulders turn further (an elbow bent behind the head is natural), so elbows are not listed.
IK_KEEP_SIDE: frozenset[str] = frozenset(f"{s}_knee" for s in _SIDES)


def axis_conversion(name: str) -> np.ndarray:
    """(3, 3) rotation from a named source world frame to motionfix's y-up world.

    ``"y-up"``: identity. ``"z-up"`` (AMASS): z up -> y up, y -> -z. ``"camera"`` (x right, y down, z forward, as
    VIBE/VideoPose3D camera space): 180 degrees about x.
    """
    table = {
        "y-up": np.eye(3),
        "z-up": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
        "camera": np.diag([1.0, -1.0, -1.0]),
    }
    if name not in table:
        raise ValueError(f"unknown axis convention {name!r}; known: {', '.join(table)}")
    return table[name]


@dataclass(frozen=True, eq=False)
class SourceSkeleton:
    """A source skeleton in its rest pose (all local rotations identity).

    Attributes:
        name: e.g. ``"smpl"`` or a BVH file's name.
        names: (S,) joint names, parents before children.
        parents: (S,) parent index per joint, -1 for the root.
        rest_positions: (S, 3) joint positions at rest in the source's world frame, metres.
        up: (3,) the up axis the rest pose stands along, in the source's world frame.
    """

    name: str
    names: tuple[str, ...]
    parents: tuple[int, ...]
    rest_positions: np.ndarray
    up: np.ndarray = field(default_factory=lambda: UP.copy())

    def __post_init__(self):
        p = np.array(self.rest_positions, float)
        if p.shape != (len(self.names), 3) or len(self.parents) != len(self.names):
            raise ValueError(f"{self.name}: {len(self.names)} names, {len(self.parents)} parents and rest positions "
                             f"of shape {p.shape} do not agree")
        if any(pa >= i for i, pa in enumerate(self.parents)):
            raise ValueError(f"{self.name}: joints must be ordered parents first")
        p.setflags(write=False)
        object.__setattr__(self, "rest_positions", p)
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(self.names)})

    def index(self, name: str) -> int:
        try:
            return self._index[name]  # type: ignore[attr-defined]
        except KeyError:
            raise KeyError(f"{self.name} has no joint {name!r}; joints are {', '.join(self.names)}") from None

    @property
    def offsets(self) -> np.ndarray:
        """(S, 3) rest offset of each joint from its parent (the root's: its rest position), metres."""
        par = np.array(self.parents)
        out = self.rest_positions.copy()
        out[par >= 0] -= self.rest_positions[par[par >= 0]]
        return out

    def global_rotations(self, local: np.ndarray) -> np.ndarray:
        """(T, S, 3, 3) world-from-joint rotations of (T, S, 3, 3) local rotations (the root's local is global)."""
        out = np.empty_like(local)
        for i, pa in enumerate(self.parents):
            out[:, i] = local[:, i] if pa < 0 else out[:, pa] @ local[:, i]
        return out

    def positions(self, global_rot: np.ndarray, root_position: np.ndarray) -> np.ndarray:
        """(T, S, 3) joint positions from (T, S, 3, 3) global rotations and the (T, 3) root joint position."""
        off = self.offsets
        out = np.empty(global_rot.shape[:2] + (3,))
        for i, pa in enumerate(self.parents):
            out[:, i] = root_position if pa < 0 else out[:, pa] + global_rot[:, pa] @ off[i]
        return out


@dataclass(frozen=True)
class JointMap:
    """Which source joint drives each humanoid joint: ``joints[humanoid_name] = source_name``.

    Every movable humanoid joint and the root must be mapped (rotations); the wrists are mapped for the limb
    directions (positions only).
    """

    name: str
    joints: Mapping[str, str]

    def source(self, humanoid_joint: str) -> str:
        return self.joints[humanoid_joint]

    def check(self, source: SourceSkeleton, skeleton: Skeleton) -> None:
        needed = ["root"] + [j.name for j in skeleton.movable] + [f"{s}_wrist" for s in _SIDES]
        missing = [n for n in needed if n not in self.joints]
        if missing:
            raise ValueError(f"joint map {self.name!r} lacks humanoid joints {missing}")
        unknown = sorted(v for v in self.joints.values() if v not in source.names)
        if unknown:
            raise ValueError(f"joint map {self.name!r} names joints {unknown} that {source.name} does not have")


def minimal_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation of smallest angle taking direction ``a`` onto direction ``b``: (..., 3, 3) for (..., 3) inputs
    (broadcast). Opposite directions turn by pi about an axis perpendicular to ``a``."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    a, b = np.broadcast_arrays(a / np.linalg.norm(a, axis=-1, keepdims=True),
                               b / np.linalg.norm(b, axis=-1, keepdims=True))
    v = np.cross(a, b)
    s = np.linalg.norm(v, axis=-1)
    c = np.sum(a * b, axis=-1)
    helper = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    perp = np.cross(a, helper)
    axis = np.where((s < 1e-12)[..., None], perp, v)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.where(s < 1e-12, np.where(c > 0, 0.0, np.pi), np.arctan2(s, c))
    return rot.to_matrix(rot.from_axis_angle(axis, angle))


def _frame(up: np.ndarray, right: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation with columns (forward, up, right) of the humanoid convention (x forward, y up, z right)
    from an up direction and a (roughly) rightward direction, each (..., 3)."""
    y = up / np.linalg.norm(up, axis=-1, keepdims=True)
    z = right - np.sum(right * y, axis=-1, keepdims=True) * y
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def _humanoid_rest(skeleton: Skeleton) -> dict[str, np.ndarray]:
    from .kinematics import forward_kinematics

    zero = {j.name: (rot.identity((1,)) if j.kind == "spherical" else np.zeros(1)) for j in skeleton.movable}
    fk = forward_kinematics(skeleton, np.zeros((1, 3)), rot.identity((1,)), zero)
    return {n: fk.positions[0, skeleton.index(n)] for n in skeleton.names}


def body_alignment(source: SourceSkeleton, mapping: JointMap, skeleton: Skeleton,
                   body: BodyFrame | None = None) -> np.ndarray:
    """(3, 3) ``B`` taking source rest-body vectors to humanoid zero-pose vectors: the source's up axis to the
    humanoid's, its left hip -> right hip line (made horizontal) to the humanoid's.

    ``body`` (in the source root's frame) replaces the rest pose's :func:`rest_body_frame`: for skeletons whose root
    is turned against the body by joints the map skips (a network's BVH with zero-length ``LHipJoint``/``RHipJoint``
    turned 110 degrees and a root turned back), the rest pose does not show where the body is
    (see :func:`posed_body_frame`)."""
    hum = _humanoid_rest(skeleton)
    body = rest_body_frame(source, mapping, "root") if body is None else body
    h_right = hum["right_hip"] - hum["left_hip"]
    fs = _frame(np.asarray(body.up, float), np.asarray(body.hip_line, float))
    fh = _frame(UP, h_right)
    return fh @ fs.T


@dataclass(frozen=True)
class BodyFrame:
    """A trunk segment's up axis and left -> right line (the hips for the root, the shoulders for the chest), (3,)
    unit vectors in that segment's source frame."""

    up: np.ndarray
    hip_line: np.ndarray


#: trunk segment -> (lower joint, upper joint, left joint, right joint) whose positions define its body frame: ``up``
#: from the midpoint of the lower pair (or the lower joint) to the upper joint, the line from left to right
TRUNK_FRAMES: dict[str, tuple[str, str, str, str]] = {
    "root": ("root", "neck", "left_hip", "right_hip"),
    "chest": ("chest", "neck", "left_shoulder", "right_shoulder"),
}


def posed_body_frame(source: SourceSkeleton, mapping: JointMap, global_rotations: np.ndarray,
                     positions: np.ndarray, segment: str = "root") -> BodyFrame:
    """The body frame the clip's poses show for a trunk segment (:data:`TRUNK_FRAMES`), in that segment's source
    frame (medians over frames). For the root, ``up`` runs from the hips' midpoint to the joint mapped to the
    humanoid's ``neck`` and ``hip_line`` from the left to the right hip; for the chest, from the chest to the neck
    and from the left to the right shoulder.

    Args:
        global_rotations: (T, S, 3, 3) world-from-joint rotations of the source.
        positions: (T, S, 3) source joint positions (any unit).
    """
    def at(humanoid_joint: str) -> np.ndarray:
        return positions[:, source.index(mapping.source(humanoid_joint))]

    def local_direction(v: np.ndarray) -> np.ndarray:
        d = np.einsum("tji,tj->ti", frame, v)
        d = np.median(d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12), axis=0)
        return d / max(float(np.linalg.norm(d)), 1e-12)

    lower, upper, left, right = TRUNK_FRAMES[segment]
    frame = global_rotations[:, source.index(mapping.source(segment))]
    base = 0.5 * (at(left) + at(right)) if segment == "root" else at(lower)
    return BodyFrame(up=local_direction(at(upper) - base), hip_line=local_direction(at(right) - at(left)))


def rest_body_frame(source: SourceSkeleton, mapping: JointMap, segment: str = "root") -> BodyFrame:
    """The body frame of the source's rest pose for a trunk segment: its ``up`` axis and the rest left -> right
    line of :data:`TRUNK_FRAMES` (the hips for the root, the shoulders for the chest)."""
    src = source.rest_positions
    _, _, left, right = TRUNK_FRAMES[segment]
    line = src[source.index(mapping.source(right))] - src[source.index(mapping.source(left))]
    return BodyFrame(up=np.asarray(source.up, float), hip_line=line / np.linalg.norm(line))


def rest_alignments(source: SourceSkeleton, mapping: JointMap, skeleton: Skeleton,
                    b: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Humanoid joint -> (3, 3) rest alignment ``A_h`` (identity except the limbs of :data:`LIMB_DIRECTIONS`)."""
    b = body_alignment(source, mapping, skeleton) if b is None else b
    hum = _humanoid_rest(skeleton)
    src = source.rest_positions
    out = {}
    for j in ["root"] + [m.name for m in skeleton.movable]:
        if j in LIMB_DIRECTIONS:
            a0, a1 = LIMB_DIRECTIONS[j]
            d_src = b @ (src[source.index(mapping.source(a1))] - src[source.index(mapping.source(a0))])
            out[j] = minimal_rotation(hum[a1] - hum[a0], d_src)
        else:
            out[j] = np.eye(3)
    return out


def leg_length(positions: Mapping[str, np.ndarray]) -> float:
    """Mean of left and right hip->knee->ankle lengths from name -> (3,) or (T, 3) positions (median over T)."""
    total = []
    for s in _SIDES:
        seg = [np.linalg.norm(np.asarray(positions[f"{s}_{b}"]) - np.asarray(positions[f"{s}_{a}"]), axis=-1)
               for a, b in (("hip", "knee"), ("knee", "ankle"))]
        total.append(np.nanmedian(seg[0] + seg[1]))
    return float(np.mean(total))


def humanoid_leg_length(skeleton: Skeleton) -> float:
    """Hip-to-ankle length of the skeleton's zero pose, metres."""
    return leg_length(_humanoid_rest(skeleton))


def source_leg_length(source: SourceSkeleton, mapping: JointMap) -> float:
    """Hip-to-ankle length of the source's rest pose (joints through ``mapping``), metres."""
    src = source.rest_positions
    return leg_length({f"{s}_{j}": src[source.index(mapping.source(f"{s}_{j}"))]
                       for s in _SIDES for j in ("hip", "knee", "ankle")})


def _hinge_project(skeleton: Skeleton, name: str, local: np.ndarray):
    """Angle (T,), discarded swing (T,) and clamped excess (T,) of (T, 3, 3) local rotations of hinge ``name``."""
    joint = skeleton.joint(name)
    q = rot.from_matrix(local)
    swing, angle = rot.swing_twist(q, joint.axis)
    lost = 2.0 * np.arctan2(np.linalg.norm(swing[..., :3], axis=-1), np.abs(swing[..., 3]))
    excess = np.zeros_like(angle)
    if joint.limits is not None:
        lo, hi = joint.limits
        clamped = np.clip(angle, lo, hi)
        excess = np.abs(angle - clamped)
        angle = clamped
    return angle, lost, excess


def retarget_rotations(source: SourceSkeleton, mapping: JointMap, global_rotations: np.ndarray,
                       root_position: np.ndarray, fps: float, *, world: np.ndarray | str = "y-up",
                       skeleton: Skeleton | None = None, confidence: np.ndarray | None = None,
                       observations: Observations | None = None, metadata: Mapping | None = None,
                       body: Mapping[str, BodyFrame] | None = None) -> Motion:
    """Map source segment orientations onto the humanoid (see the module docstring).

    Args:
        source: the source skeleton at rest.
        mapping: humanoid joint -> source joint.
        global_rotations: (T, S, 3, 3) world-from-joint rotations of the source, in the source world frame.
        root_position: (T, 3) humanoid root position, already in the humanoid world frame, metres.
        fps: frame rate, Hz.
        world: (3, 3) source-world -> humanoid-world rotation, or a name for :func:`axis_conversion`.
        confidence, observations, metadata: passed to the :class:`Motion`.
        body: trunk segment (``"root"``, ``"chest"``) -> the source's body frame in that segment's frame, for its
            :func:`body_alignment` (default: the rest pose's; other segments always use the rest pose's).

    Returns:
        The motion; ``metadata["fidelity"]`` holds ``hinge_swing_lost_deg`` (per hinge, (T,)), ``per_frame_deg``
        (T,) (the largest discarded swing in each frame), ``mean_deg``, ``max_deg``, and ``clamped_frames`` (per
        hinge, frames whose angle was clamped to the joint limits).
    """
    skeleton = skeleton or Skeleton.humanoid()
    mapping.check(source, skeleton)
    w = axis_conversion(world) if isinstance(world, str) else np.asarray(world, float)
    g = np.asarray(global_rotations, float)
    n = g.shape[0]
    b = body_alignment(source, mapping, skeleton)
    b_segment = {name: body_alignment(source, mapping, skeleton, frame) for name, frame in (body or {}).items()}
    align = rest_alignments(source, mapping, skeleton, b)

    def target(h: str) -> np.ndarray:
        return w @ g[:, source.index(mapping.source(h))] @ b_segment.get(h, b).T @ align[h]

    hum = _humanoid_rest(skeleton)
    upper_of = {a: (h, e) for h, (a, _, e) in HINGE_CHAINS.items()}
    realized = {"root": target("root")}
    joints: dict[str, np.ndarray] = {}
    lost: dict[str, np.ndarray] = {}
    direction_error: dict[str, np.ndarray] = {}
    twist_change: dict[str, np.ndarray] = {}
    clamped: dict[str, int] = {}
    for j in skeleton.joints[1:]:
        parent = realized[j.parent] @ rot.to_matrix(j.origin_rotation)
        if j.kind == "fixed":
            realized[j.name] = parent
            continue
        tgt = target(j.name)
        if j.name in upper_of:
            # turn the upper limb about its own bone so that the lower bone's target direction lies in the hinge's
            # plane: bone directions are kept, the hinge then only needs its twist
            h, e = upper_of[j.name]
            hinge = skeleton.joint(h)
            sign = 1.0 if (hinge.limits is None or hinge.limits[1] > 0) else -1.0
            rest_upper = hum[h] - hum[j.name]
            d_u = tgt @ rest_upper
            d_l = target(h) @ (hum[e] - hum[h])
            compensated, _ = _limb(tgt, d_u, d_l, sign, rest_upper, fallback_weight=0.5, keep_side=True)
            twist_change[j.name] = np.degrees(rot.geodesic_angle(rot.from_matrix(tgt), rot.from_matrix(compensated)))
            tgt = compensated
        local = np.swapaxes(parent, -1, -2) @ tgt
        if j.kind == "spherical":
            q = rot.continuous(rot.from_matrix(local))
            joints[j.name] = q
            realized[j.name] = parent @ rot.to_matrix(q)
        else:
            angle, lost[j.name], excess = _hinge_project(skeleton, j.name, local)
            clamped[j.name] = int(np.sum(excess > 1e-9))
            joints[j.name] = angle
            realized[j.name] = parent @ rot.to_matrix(rot.from_axis_angle(j.axis, angle))
            child = next(c for c in skeleton.joints if c.parent == j.name)
            rest_lower = hum[child.name] - hum[j.name]
            cosang = np.sum((realized[j.name] @ rest_lower) * (tgt @ rest_lower), axis=-1) / np.dot(rest_lower,
                                                                                                    rest_lower)
            direction_error[j.name] = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
    per_frame = np.degrees(np.max(np.stack(list(lost.values())), axis=0)) if lost else np.zeros(n)
    per_frame_dir = np.max(np.stack(list(direction_error.values())), axis=0) if direction_error else np.zeros(n)
    meta = dict(metadata or {})
    meta["fidelity"] = {
        "hinge_swing_lost_deg": {k: np.degrees(v) for k, v in lost.items()},
        "per_frame_deg": per_frame,
        "mean_deg": float(per_frame.mean()),
        "max_deg": float(per_frame.max()),
        "limb_direction_error_deg": {k: v for k, v in direction_error.items()},
        "per_frame_direction_error_deg": per_frame_dir,
        "mean_direction_error_deg": float(per_frame_dir.mean()),
        "upper_limb_twist_change_deg": twist_change,
        "clamped_frames": clamped,
        "description": "hinge_swing_lost_deg / per_frame_deg: swing of the knee/elbow local rotation that the hinge "
                       "cannot represent after the hip/shoulder twist compensation (mostly roll of the lower bone "
                       "about itself); limb_direction_error_deg: angle between the source's and the humanoid's "
                       "lower-limb direction (what moves hands and feet); upper_limb_twist_change_deg: the "
                       "compensation applied about the upper bone; clamped_frames: hinge angles clamped to limits",
    }
    root_q = rot.continuous(rot.from_matrix(realized["root"]))
    return Motion(skeleton, fps, root_position, root_q, joints, confidence=confidence, observations=observations,
                  metadata=meta)


def source_global_rotations(motion: Motion, source: SourceSkeleton, mapping: JointMap,
                            world: np.ndarray | str = "y-up") -> dict[str, np.ndarray]:
    """The inverse map: source joint -> (T, 3, 3) world rotation (source world frame) that retargets to ``motion``.

    Only mapped joints are returned (``G_s = W^T G_h A_h^T B``); an exact inverse of :func:`retarget_rotations` for
    motions whose hinges stay within their limits.
    """
    sk = motion.skeleton
    w = axis_conversion(world) if isinstance(world, str) else np.asarray(world, float)
    b = body_alignment(source, mapping, sk)
    align = rest_alignments(source, mapping, sk, b)
    fk = motion.kinematics
    out = {}
    for h in ["root"] + [j.name for j in sk.movable]:
        out[mapping.source(h)] = w.T @ fk.rotation(h) @ align[h].T @ b
    return out


# ---- inverse kinematics from 3D joint positions --------------------------------------------------------------------

def _normalized(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def rescale_to_humanoid(positions: Mapping[str, np.ndarray], skeleton: Skeleton | None = None
                        ) -> dict[str, np.ndarray]:
    """Joint positions (name -> (T, 3)) with every limb bone rescaled to the humanoid's length, directions kept.

    Hips and shoulders are placed at the humanoid's offsets from the root/chest frames; limbs chain from them.
    The result is what the humanoid could reach exactly and is used as the optimizer's 3D observations.
    """
    skeleton = skeleton or Skeleton.humanoid()
    hum = _humanoid_rest(skeleton)
    p = {k: np.asarray(v, float) for k, v in positions.items()}
    out = {"root": p["root"]}
    root_frame = _frame(p.get("chest", p["neck"]) - p["root"], p["right_hip"] - p["left_hip"])
    chest_frame = _frame(p["neck"] - p.get("chest", p["root"]), p["right_shoulder"] - p["left_shoulder"])
    chest = p["root"] + np.einsum("tij,j->ti", root_frame, hum["chest"] - hum["root"])
    out["chest"] = chest
    out["neck"] = chest + np.einsum("tij,j->ti", chest_frame, hum["neck"] - hum["chest"])
    for s in _SIDES:
        out[f"{s}_hip"] = p["root"] + np.einsum("tij,j->ti", root_frame, hum[f"{s}_hip"] - hum["root"])
        out[f"{s}_shoulder"] = out["neck"] + np.einsum("tij,j->ti", chest_frame,
                                                       hum[f"{s}_shoulder"] - hum["neck"])
        for a, b in (("hip", "knee"), ("knee", "ankle"), ("shoulder", "elbow"), ("elbow", "wrist")):
            length = np.linalg.norm(hum[f"{s}_{b}"] - hum[f"{s}_{a}"])
            out[f"{s}_{b}"] = out[f"{s}_{a}"] + length * _normalized(p[f"{s}_{b}"] - p[f"{s}_{a}"])
    return out


def _limb(parent: np.ndarray, upper: np.ndarray, lower: np.ndarray, sign: float, rest_dir: np.ndarray,
          fallback_weight: float = 0.05, keep_side: bool = False):
    """Swing-twist of a two-bone limb: world rotation (T, 3, 3) of the upper link and the hinge angle (T,).

    The humanoid's limb hangs along ``rest_dir`` (its -y) with the hinge about its z; ``sign`` is +1 if positive
    hinge angles bend it (elbow), -1 if negative ones do (knee). A nearly straight limb takes its twist from the
    parent's forward axis (``parent[..., :, 0]``) carried along by the limb's swing, blended in with up to
    ``fallback_weight``. With ``keep_side``,
    a limb bent against its hinge (the bend lies on the far side of that axis) is not turned half round to bend the
    allowed way: the hinge then meets its limit instead.
    """
    u = _normalized(upper)
    l = _normalized(lower)
    cos_t = np.sum(u * l, axis=-1)
    perp = l - cos_t[..., None] * u
    sin_t = np.linalg.norm(perp, axis=-1)
    # the parent's forward axis carried along by the limb's swing alone (no twist about the bone): the limb's
    # forward if the joint did not turn the bone about itself
    rest_world = np.einsum("...ij,j->...i", parent, rest_dir / np.linalg.norm(rest_dir))
    fwd = np.einsum("...ij,...j->...i", minimal_rotation(rest_world, u), parent[..., :, 0])
    fb = _normalized(fwd - np.sum(fwd * u, axis=-1, keepdims=True) * u)
    weight = fallback_weight * np.clip(1.0 - sin_t / 0.25, 0.0, 1.0)
    bend = sign * perp
    if keep_side:
        bend = np.where((np.sum(bend * fb, axis=-1) < 0)[..., None], -bend, bend)
    x = _normalized(bend + weight[..., None] * fb)
    y = -u if rest_dir[1] < 0 else u
    z = np.cross(x, y)
    angle = sign * np.arctan2(sin_t, cos_t)
    return np.stack([x, y, z], axis=-1), angle


def positions_to_humanoid(positions: Mapping[str, np.ndarray], fps: float, *, skeleton: Skeleton | None = None,
                          confidence: np.ndarray | None = None, observations: Observations | None = None,
                          metadata: Mapping | None = None) -> Motion:
    """Humanoid rotations from 3D joint positions by inverse kinematics.

    Args:
        positions: humanoid joint name -> (T, 3) world positions (y up, metres), at least :data:`IK_JOINTS`;
            ``chest`` (a mid-spine point), ``head``, ``{side}_heel`` and ``{side}_toe`` are used when present.
            Positions should already be at the humanoid's scale (see :func:`rescale_to_humanoid`).
        fps: frame rate, Hz.

    Returns:
        The motion (root at the hips' midpoint); ``metadata["fidelity"]`` reports the hinge angles clamped to limits.
    """
    skeleton = skeleton or Skeleton.humanoid()
    missing = [n for n in IK_JOINTS if n not in positions]
    if missing:
        raise ValueError(f"inverse kinematics needs positions of {missing}")
    p = {k: np.asarray(v, float) for k, v in positions.items()}
    n = p["root"].shape[0]
    hum = _humanoid_rest(skeleton)
    bad = [k for k in IK_JOINTS if p[k].shape != (n, 3) or not np.all(np.isfinite(p[k]))]
    if bad:
        raise ValueError(f"positions of {bad} must be finite arrays of shape ({n}, 3) (fill gaps first)")
    world: dict[str, np.ndarray] = {}
    world["root"] = _frame(p.get("chest", p["neck"]) - p["root"], p["right_hip"] - p["left_hip"])
    spine_base = p.get("chest", p["root"])
    world["chest"] = _frame(p["neck"] - spine_base, p["right_shoulder"] - p["left_shoulder"])
    if "head" in p:
        rest = hum["neck"] - hum["chest"]  # the humanoid's head sits straight above the neck joint at rest
        d = np.einsum("tji,tj->ti", world["chest"], p["head"] - p["neck"])
        world["neck"] = world["chest"] @ minimal_rotation(rest, d)
    else:
        world["neck"] = world["chest"]
    angles: dict[str, np.ndarray] = {}
    clamped: dict[str, int] = {}
    for hinge, (a, h, e) in HINGE_CHAINS.items():
        j = skeleton.joint(hinge)
        sign = 1.0 if (j.limits is None or j.limits[1] > 0) else -1.0
        parent = world[skeleton.joint(a).parent]
        rest_dir = hum[h] - hum[a]
        world[a], ang = _limb(parent, p[h] - p[a], p[e] - p[h], sign, rest_dir, keep_side=hinge in IK_KEEP_SIDE)
        if j.limits is not None:
            c = np.clip(ang, *j.limits)
            clamped[hinge] = int(np.sum(np.abs(c - ang) > 1e-9))
            ang = c
        angles[hinge] = ang
        world[h] = world[a] @ rot.to_matrix(rot.from_axis_angle(j.axis, ang))
    for side in _SIDES:
        ankle = f"{side}_ankle"
        heel, toe = p.get(f"{side}_heel"), p.get(f"{side}_toe")
        if heel is not None and toe is not None and np.all(np.isfinite(heel)) and np.all(np.isfinite(toe)):
            fps_ = {fp.kind: fp.offset for fp in skeleton.foot_points if fp.joint == ankle}
            rest = fps_["toe"] - fps_["heel"]
            knee = world[f"{side}_knee"]
            d = np.einsum("tji,tj->ti", knee, toe - heel)
            world[ankle] = knee @ minimal_rotation(rest, d)
        else:
            world[ankle] = world[f"{side}_knee"]
    joints: dict[str, np.ndarray] = {}
    for j in skeleton.movable:
        if j.kind == "revolute":
            joints[j.name] = angles[j.name]
        else:
            parent = world[j.parent] @ rot.to_matrix(j.origin_rotation)
            joints[j.name] = rot.continuous(rot.from_matrix(np.swapaxes(parent, -1, -2) @ world[j.name]))
    meta = dict(metadata or {})
    meta["fidelity"] = {"clamped_frames": clamped,
                        "description": "frames whose hinge angle from inverse kinematics was clamped to its limits"}
    return Motion(skeleton, fps, p["root"], rot.continuous(rot.from_matrix(world["root"])), joints,
                  confidence=confidence, observations=observations, metadata=meta)
