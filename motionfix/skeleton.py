"""The articulated skeleton: the DeepMimic humanoid parsed from PyBullet's URDF.

Joints are addressed by name. A skeleton's joints are in topological order (every parent before its children); the
first is the floating root. Every link of the URDF is represented by the joint that moves it (link and joint share
a name in the humanoid), so "joint ``left_ankle``" also means "the left foot link".
"""
from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Mapping

import numpy as np

from . import rotations as rot
from .conventions import HUMANOID_URDF_SCALE
from .errors import FormatError
from .arrays import read_only as _ro

__all__ = ["Skeleton", "Joint", "CollisionShape", "FootPoint", "humanoid_urdf_path", "JointKind"]

JointKind = Literal["free", "spherical", "revolute", "fixed"]
ShapeKind = Literal["sphere", "capsule", "box"]

#: Bullet pads a capsule's bounding box by this margin (metres) when it derives inertia from it.
_BULLET_CAPSULE_INERTIA_MARGIN = 1e-3


@dataclass(frozen=True)
class CollisionShape:
    """One collision primitive of a link, in the link's frame.

    Attributes:
        kind: ``"sphere"``, ``"capsule"`` (cylinder of ``length`` along its local z, hemispherical caps) or ``"box"``.
        origin: (3,) centre in the link frame, metres.
        rotation: (4,) orientation in the link frame, quaternion (x, y, z, w).
        radius: sphere/capsule radius, metres (0 for boxes).
        length: capsule cylinder length, metres (0 otherwise).
        size: (3,) full box edge lengths along the shape's local axes, metres (zeros otherwise).
    """

    kind: ShapeKind
    origin: np.ndarray
    rotation: np.ndarray
    radius: float = 0.0
    length: float = 0.0
    size: np.ndarray = field(default_factory=lambda: _ro(np.zeros(3)))

    def inertia(self, mass: float) -> np.ndarray:
        """(3, 3) inertia tensor about the shape centre, in the link frame, as Bullet derives it from the shape."""
        if self.kind == "sphere":
            d = np.full(3, 0.4 * mass * self.radius ** 2)
        else:
            if self.kind == "box":
                ext = np.asarray(self.size, float)
            else:  # Bullet: the capsule's padded bounding box
                half = np.array([self.radius, self.radius, self.radius + 0.5 * self.length])
                ext = 2.0 * (half + _BULLET_CAPSULE_INERTIA_MARGIN)
            e2 = ext ** 2
            d = mass / 12.0 * np.array([e2[1] + e2[2], e2[0] + e2[2], e2[0] + e2[1]])
        r = rot.to_matrix(self.rotation)
        return r @ np.diag(d) @ r.T


@dataclass(frozen=True)
class Joint:
    """A joint and the link it moves.

    Attributes:
        name: joint (and link) name.
        kind: ``"free"`` (the floating root), ``"spherical"``, ``"revolute"`` or ``"fixed"``.
        index: position in :attr:`Skeleton.joints`.
        parent: parent joint name (``None`` for the root); ``parent_index`` its index (-1 for the root).
        offset: (3,) joint origin in the parent link frame, metres.
        origin_rotation: (4,) joint origin orientation in the parent link frame, quaternion (x, y, z, w).
        axis: (3,) unit rotation axis of a revolute joint in the joint frame (zeros otherwise).
        limits: (lower, upper) angle limits of a revolute joint, radians; ``None`` otherwise.
        mass: link mass, kg.
        com: (3,) link centre of mass in the link frame, metres.
        inertia: (3, 3) link inertia about its centre of mass in the link frame, kg m^2.
        shapes: the link's collision primitives.
    """

    name: str
    kind: JointKind
    index: int
    parent: str | None
    parent_index: int
    offset: np.ndarray
    origin_rotation: np.ndarray
    axis: np.ndarray
    limits: tuple[float, float] | None
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    shapes: tuple[CollisionShape, ...]

    @property
    def dof(self) -> int:
        """Rotational degrees of freedom (3 spherical, 1 revolute, 0 fixed; the root's 6 are kept separately)."""
        return {"free": 0, "spherical": 3, "revolute": 1, "fixed": 0}[self.kind]


@dataclass(frozen=True)
class FootPoint:
    """A contact point on the sole of a foot link (heel or toe), at the bottom of its collision box.

    Attributes:
        name: e.g. ``"left_heel"``.
        joint: the foot link's joint name.
        side: ``"left"`` or ``"right"``.
        kind: ``"heel"`` or ``"toe"``.
        offset: (3,) position in the foot link frame, metres (on the sole's centre line).
        half_width: (3,) from the point to the sole's edge across the foot, in the foot link frame, metres: the
            sole's corners at this end are ``offset +- half_width`` (where contact forces act,
            :func:`motionfix.centroidal.contact_points`).
    """

    name: str
    joint: str
    side: str
    kind: str
    offset: np.ndarray
    half_width: np.ndarray = field(default_factory=lambda: _ro(np.zeros(3)))


def humanoid_urdf_path() -> Path:
    """Path of the DeepMimic humanoid URDF shipped in ``pybullet_data``."""
    import importlib.util

    spec = importlib.util.find_spec("pybullet_data")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("pybullet_data is not installed: `pip install pybullet` provides the humanoid URDF")
    return Path(list(spec.submodule_search_locations)[0]) / "humanoid" / "humanoid.urdf"


def _floats(text: str | None, n: int, default: float = 0.0) -> np.ndarray:
    if text is None:
        return np.full(n, default)
    vals = [float(v) for v in text.split()]
    if len(vals) != n:
        raise ValueError(f"expected {n} numbers, got {text!r}")
    return np.array(vals)


def _origin(el: ET.Element | None, scale: float) -> tuple[np.ndarray, np.ndarray]:
    if el is None:
        return np.zeros(3), rot.identity()
    xyz = _floats(el.get("xyz"), 3) * scale
    rpy = _floats(el.get("rpy"), 3)
    # URDF rpy: fixed-axis roll about x, then pitch about y, then yaw about z
    return xyz, rot.from_euler("xyz", rpy)


class Skeleton:
    """A kinematic tree with masses and collision geometry.

    Build the DeepMimic humanoid with :meth:`humanoid`; any URDF of the same structure loads with :meth:`from_urdf`.

    Attributes:
        name: skeleton name.
        joints: tuple of :class:`Joint`, topological order, root first.
        foot_points: tuple of :class:`FootPoint` (heel and toe of each foot).
        feet: mapping side (``"left"``/``"right"``) to the foot joint name.
        hands: mapping side to the hand (wrist) joint name.
    """

    def __init__(self, name: str, joints: tuple[Joint, ...], feet: Mapping[str, str], hands: Mapping[str, str]):
        self.name = name
        self.joints = tuple(joints)
        self._index = {j.name: j.index for j in self.joints}
        for side, n in {**feet, **hands}.items():
            if n not in self._index:
                raise ValueError(f"skeleton {name!r}: {side} end effector {n!r} is not a joint")
        self.feet = dict(feet)
        self.hands = dict(hands)
        self.foot_points = tuple(p for side in sorted(self.feet) for p in self._foot_points(side))

    # ---- construction -------------------------------------------------------------------------------------------
    @classmethod
    @functools.lru_cache(maxsize=1)
    def humanoid(cls) -> "Skeleton":
        """The DeepMimic humanoid (``pybullet_data/humanoid/humanoid.urdf`` at global scale 0.25)."""
        return cls.from_urdf(humanoid_urdf_path(), scale=HUMANOID_URDF_SCALE,
                             feet={"left": "left_ankle", "right": "right_ankle"},
                             hands={"left": "left_wrist", "right": "right_wrist"}, name="deepmimic_humanoid")

    @classmethod
    def from_urdf(cls, path: str | Path, scale: float = 1.0, *, feet: Mapping[str, str],
                  hands: Mapping[str, str], name: str | None = None) -> "Skeleton":
        """Parse a URDF whose base link carries a single fixed joint to the root link (the DeepMimic layout).

        Args:
            path: URDF file.
            scale: global scale applied to lengths (as PyBullet's ``globalScaling``).
            feet, hands: side -> link name of the end effectors.
            name: skeleton name (default: the URDF robot name).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: URDF not found")
        text = path.read_bytes().replace(b"\x00", b"").decode("utf-8", errors="replace")
        try:
            robot = ET.fromstring(text)
        except ET.ParseError as e:
            raise FormatError(path, f"invalid URDF XML: {e}") from None
        links = {l.get("name"): l for l in robot.findall("link")}
        urdf_joints = robot.findall("joint")
        child_of = {j.find("child").get("link"): j for j in urdf_joints}
        roots = [n for n in links if n not in child_of]
        if len(roots) != 1:
            raise FormatError(path, f"expected one base link, found {roots}")
        base = roots[0]
        # the floating root: the base's only child through a fixed joint, or the base itself
        base_children = [j for j in urdf_joints if j.find("parent").get("link") == base]
        root_link = base
        if len(base_children) == 1 and base_children[0].get("type") == "fixed":
            root_link = base_children[0].find("child").get("link")

        out: list[Joint] = []

        def add(link_name: str, urdf_joint: ET.Element | None, parent: Joint | None):
            link = links[link_name]
            if urdf_joint is None:
                kind: JointKind = "free"
                offset, orot = np.zeros(3), rot.identity()
                axis, limits = np.zeros(3), None
            else:
                t = urdf_joint.get("type")
                kinds = {"spherical": "spherical", "revolute": "revolute", "continuous": "revolute", "fixed": "fixed"}
                if t not in kinds:
                    raise FormatError(path, f"unsupported joint type {t!r}", field=f"joint {urdf_joint.get('name')}")
                kind = kinds[t]  # type: ignore[assignment]
                offset, orot = _origin(urdf_joint.find("origin"), scale)
                axis = np.zeros(3)
                limits = None
                if kind == "revolute":
                    ax = urdf_joint.find("axis")
                    axis = _floats(None if ax is None else ax.get("xyz"), 3, 0.0)
                    if ax is None:
                        axis = np.array([1.0, 0.0, 0.0])
                    axis = axis / np.linalg.norm(axis)
                    lim = urdf_joint.find("limit")
                    if lim is not None and t == "revolute":
                        limits = (float(lim.get("lower", "-inf")), float(lim.get("upper", "inf")))
            inertial = link.find("inertial")
            mass = 0.0
            com = np.zeros(3)
            if inertial is not None:
                m = inertial.find("mass")
                mass = float(m.get("value")) if m is not None else 0.0
                com, _ = _origin(inertial.find("origin"), scale)
            shapes = []
            for c in link.findall("collision"):
                o, r = _origin(c.find("origin"), scale)
                g = c.find("geometry")
                if g is None or len(g) == 0:
                    continue
                s = g[0]
                if s.tag == "sphere":
                    shapes.append(CollisionShape("sphere", _ro(o), _ro(r), radius=float(s.get("radius")) * scale))
                elif s.tag == "capsule":
                    shapes.append(CollisionShape("capsule", _ro(o), _ro(r), radius=float(s.get("radius")) * scale,
                                                 length=float(s.get("length")) * scale))
                elif s.tag == "box":
                    shapes.append(CollisionShape("box", _ro(o), _ro(r), size=_ro(_floats(s.get("size"), 3) * scale)))
            # inertia as Bullet derives it (it ignores the URDF tensor unless told otherwise): from the first shape
            inertia = shapes[0].inertia(mass) if shapes else np.zeros((3, 3))
            j = Joint(name=link_name, kind=kind, index=len(out), parent=None if parent is None else parent.name,
                      parent_index=-1 if parent is None else parent.index, offset=_ro(offset),
                      origin_rotation=_ro(orot), axis=_ro(axis), limits=limits, mass=mass, com=_ro(com),
                      inertia=_ro(inertia), shapes=tuple(shapes))
            out.append(j)
            return j

        added = {root_link: add(root_link, None, None)}
        # joints in document order (PyBullet's URDF_MAINTAIN_LINK_ORDER), each after its parent
        pending = [uj for uj in urdf_joints if uj.find("child").get("link") not in (root_link, base)]
        while pending:
            ready = [uj for uj in pending if uj.find("parent").get("link") in added]
            if not ready:
                raise FormatError(path, "links not connected to the root: "
                                  + ", ".join(uj.find("child").get("link") for uj in pending))
            uj = ready[0]
            pending.remove(uj)
            child = uj.find("child").get("link")
            added[child] = add(child, uj, added[uj.find("parent").get("link")])
        return cls(name or robot.get("name", path.stem), tuple(out), feet=feet, hands=hands)

    def _foot_points(self, side: str) -> list[FootPoint]:
        joint = self.joint(self.feet[side])
        boxes = [s for s in joint.shapes if s.kind == "box"]
        if not boxes:
            raise ValueError(f"foot link {joint.name!r} has no collision box to place heel and toe points on")
        box = boxes[0]
        r = rot.to_matrix(box.rotation)
        half = 0.5 * np.asarray(box.size)
        # the sole is the box face lowest in the zero pose (-y); the foot's length is its longest horizontal edge
        down_axis = int(np.argmax(np.abs(r[1, :])))
        sole = box.origin - r[:, down_axis] * np.sign(r[1, down_axis]) * half[down_axis]
        horizontal = [a for a in range(3) if a != down_axis]
        length_axis = max(horizontal, key=lambda a: half[a])
        width_axis = next(a for a in horizontal if a != length_axis)
        fwd = r[:, length_axis] * half[length_axis]
        across = _ro(r[:, width_axis] * half[width_axis])
        # the toe is the end farther from the ankle joint
        if np.dot(box.origin, fwd) < 0:
            fwd = -fwd
        return [FootPoint(f"{side}_heel", joint.name, side, "heel", _ro(sole - fwd), across),
                FootPoint(f"{side}_toe", joint.name, side, "toe", _ro(sole + fwd), across)]

    # ---- lookup ---------------------------------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """Joint names in skeleton order."""
        return tuple(j.name for j in self.joints)

    @property
    def root(self) -> Joint:
        return self.joints[0]

    def index(self, name: str) -> int:
        """Index of a joint by name (raises ``KeyError`` naming the valid joints)."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"unknown joint {name!r}; joints are {', '.join(self.names)}") from None

    def indices(self, names) -> np.ndarray:
        """Index array for several joint names."""
        return np.array([self.index(n) for n in names], dtype=int)

    def joint(self, name: str) -> Joint:
        return self.joints[self.index(name)]

    def __contains__(self, name: str) -> bool:
        return name in self._index

    @property
    def movable(self) -> tuple[Joint, ...]:
        """Spherical and revolute joints, in skeleton order: the joints a motion stores rotations for."""
        return tuple(j for j in self.joints if j.kind in ("spherical", "revolute"))

    @property
    def spherical(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints if j.kind == "spherical")

    @property
    def revolute(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints if j.kind == "revolute")

    @property
    def end_effectors(self) -> tuple[str, ...]:
        """Hands then feet, as DeepMimic's end-effector reward uses them."""
        return tuple(self.hands[s] for s in sorted(self.hands)) + tuple(self.feet[s] for s in sorted(self.feet))

    @property
    def total_mass(self) -> float:
        """Sum of link masses, kg."""
        return float(sum(j.mass for j in self.joints))

    @property
    def body_contact_links(self) -> tuple[str, ...]:
        """Links other than the feet that carry collision geometry, in skeleton order: where hands, knees, back or
        head may touch the ground (the feet touch it at :attr:`foot_points`)."""
        feet = set(self.feet.values())
        return tuple(j.name for j in self.joints if j.shapes and j.name not in feet)

    @property
    def subtree(self) -> np.ndarray:
        """(J, J) bool, read-only: ``S[j, i]`` when link ``i`` is in the subtree of joint ``j`` (moved by it;
        ``S[j, j]`` is true)."""
        s = np.eye(len(self.joints), dtype=bool)
        for j in self.joints[::-1]:  # children after parents: accumulate bottom-up
            if j.parent_index >= 0:
                s[j.parent_index] |= s[j.index]
        return _ro(s)

    @property
    def masses(self) -> np.ndarray:
        """(J,) link masses in skeleton order, kg."""
        return _ro([j.mass for j in self.joints])

    @property
    def pose_size(self) -> int:
        """Length of a flat pose vector (:meth:`pose_layout`)."""
        return 7 + sum(4 if j.kind == "spherical" else 1 for j in self.movable)

    def pose_layout(self) -> dict[str, slice]:
        """Column slices of a flat pose vector: ``root_position`` (3), ``root_rotation`` (4, xyzw), then every movable
        joint in skeleton order (4 for a spherical quaternion, 1 for a revolute angle)."""
        out = {"root_position": slice(0, 3), "root_rotation": slice(3, 7)}
        c = 7
        for j in self.movable:
            n = 4 if j.kind == "spherical" else 1
            out[j.name] = slice(c, c + n)
            c += n
        return out

    def __repr__(self) -> str:
        return f"Skeleton({self.name!r}, {len(self.joints)} joints, {self.total_mass:.1f} kg)"

    def __eq__(self, other) -> bool:
        if not isinstance(other, Skeleton):
            return NotImplemented
        return self is other or (self.names == other.names and all(
            a.kind == b.kind and a.parent == b.parent and np.allclose(a.offset, b.offset)
            for a, b in zip(self.joints, other.joints)))

    def __hash__(self) -> int:
        return hash(self.names)
