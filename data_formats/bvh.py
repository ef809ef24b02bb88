"""Biovision BVH: read any skeleton (any channel order), retarget it onto the humanoid; write the humanoid.

* :func:`read` returns the raw skeleton and channels (:class:`BVH`), lengths converted to metres by a detected or
  given unit (:data:`UNITS`: m, cm, mm, inch, or CMU's ASF unit of about 5.6 cm, chosen by leg length).
* :func:`load` returns a humanoid :class:`~motionfix.Motion`: a BVH written by :func:`save` (joints named as the
  humanoid's) maps back exactly; other skeletons are retargeted by rotation through a joint-name map
  (:data:`JOINT_MAPS`: CMU 31-joint and Mixamo; or pass ``joint_map=``), see :mod:`motionfix.retarget`.
* :func:`save` writes the humanoid, y up and in metres (or ``units="cm"``), rotations as ``Zrotation Yrotation
  Xrotation`` in degrees, wrists and the head/toe tips as End Sites: what Blender's BVH importer reads with its
  default axes (Y up).

Rotation channels compose in the listed order (``Zrotation Yrotation Xrotation`` is ``Rz Ry Rx``, intrinsic);
a joint's position channels replace its offset.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
from scipy.spatial.transform import Rotation

from motionfix import limits as _limits
from motionfix import rotations as rot
from motionfix.errors import FormatError
from motionfix.fileio import atomic_write, check_input_file
from motionfix.motion import Motion
from motionfix.limb_ik import follow_end_effectors
from motionfix.retarget import (JointMap, SourceSkeleton, axis_conversion, humanoid_leg_length, leg_length,
                                TRUNK_FRAMES, posed_body_frame, rest_body_frame, retarget_rotations,
                                source_leg_length)
from motionfix.skeleton import Skeleton

__all__ = ["load", "save", "read", "dumps", "BVH", "BVHJoint", "JOINT_MAPS", "UNITS", "detect_units"]

EXTENSIONS = (".bvh",)

#: Length units a BVH may use: name -> metres per unit.
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45}
#: Leg length (hip to ankle) a unit guess aims for, metres.
_TYPICAL_LEG_M = 0.82

_CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


def _side_map(hip, knee, ankle, shoulder, elbow, wrist, prefix=""):
    out = {}
    for side, cap in (("left", "Left"), ("right", "Right")):
        for hum, src in (("hip", hip), ("knee", knee), ("ankle", ankle), ("shoulder", shoulder),
                         ("elbow", elbow), ("wrist", wrist)):
            out[f"{side}_{hum}"] = prefix + src.format(side=cap)
    return out


#: Built-in joint maps, humanoid joint -> BVH joint; the first whose joints all exist is used.
JOINT_MAPS: dict[str, dict[str, str]] = {
    "cmu": {"root": "Hips", "chest": "Spine1", "neck": "Head",
            **_side_map("{side}UpLeg", "{side}Leg", "{side}Foot", "{side}Arm", "{side}ForeArm", "{side}Hand")},
    "mixamo": {"root": "mixamorig:Hips", "chest": "mixamorig:Spine2", "neck": "mixamorig:Head",
               **_side_map("{side}UpLeg", "{side}Leg", "{side}Foot", "{side}Arm", "{side}ForeArm", "{side}Hand",
                           prefix="mixamorig:")},
    # KevinLTT/video2bvh's H36M skeleton in CMU names, without a Head joint: Neck1 is the head
    "video2bvh": {"root": "Hips", "chest": "Spine1", "neck": "Neck1",
                  **_side_map("{side}UpLeg", "{side}Leg", "{side}Foot", "{side}Arm", "{side}ForeArm", "{side}Hand")},
}


@dataclass(frozen=True, eq=False)
class BVHJoint:
    """One joint: ``name``, ``parent`` index (-1 root), ``offset`` (3,) in file units, ``channels`` names, and the
    End Site offset (3,) if it has one."""

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple[str, ...]
    end_site: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class BVH:
    """A parsed BVH file.

    Attributes:
        joints: joints in file order (parents first).
        frame_time: seconds per frame.
        values: (T, C) channel values in file order (degrees, file length units).
        unit: metres per file unit (detected or given); ``unit_name`` its name.
        source: the file path.
    """

    joints: tuple[BVHJoint, ...]
    frame_time: float
    values: np.ndarray
    unit: float
    unit_name: str
    source: str = ""
    frame_time_text: str = ""

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def n_frames(self) -> int:
        return self.values.shape[0]

    def _columns(self) -> list[dict[str, int]]:
        out, c = [], 0
        for j in self.joints:
            out.append({ch: c + k for k, ch in enumerate(j.channels)})
            c += len(j.channels)
        return out

    def local_rotations(self) -> np.ndarray:
        """(T, J, 3, 3) local rotation matrices (rotation channels composed in their listed order)."""
        cols = self._columns()
        out = np.broadcast_to(np.eye(3), (self.n_frames, len(self.joints), 3, 3)).copy()
        for i, j in enumerate(self.joints):
            rch = [ch for ch in j.channels if ch.endswith("rotation")]
            if rch:
                seq = "".join(ch[0].upper() for ch in rch)
                ang = self.values[:, [cols[i][ch] for ch in rch]]
                out[:, i] = Rotation.from_euler(seq, ang, degrees=True).as_matrix()
        return out

    def local_translations(self) -> np.ndarray:
        """(T, J, 3) local translations in metres: position channels where present, else the offset."""
        cols = self._columns()
        out = np.empty((self.n_frames, len(self.joints), 3))
        for i, j in enumerate(self.joints):
            out[:, i] = j.offset
            for k, axis in enumerate("XYZ"):
                ch = f"{axis}position"
                if ch in cols[i]:
                    out[:, i, k] = self.values[:, cols[i][ch]]
        return out * self.unit

    def source_skeleton(self, up=(0.0, 1.0, 0.0)) -> SourceSkeleton:
        """The rest skeleton (offsets in metres; the root at the origin)."""
        rest = np.zeros((len(self.joints), 3))
        for i, j in enumerate(self.joints):
            if j.parent >= 0:
                rest[i] = rest[j.parent] + j.offset * self.unit
        return SourceSkeleton(Path(self.source).stem or "bvh", self.names, tuple(j.parent for j in self.joints), rest,
                              np.asarray(up, float))

    def positions(self) -> np.ndarray:
        """(T, J, 3) world joint positions, metres."""
        g = self.local_rotations()
        t = self.local_translations()
        out = np.empty_like(t)
        glob = np.empty_like(g)
        for i, j in enumerate(self.joints):
            if j.parent < 0:
                glob[:, i] = g[:, i]
                out[:, i] = t[:, i]
            else:
                glob[:, i] = glob[:, j.parent] @ g[:, i]
                out[:, i] = out[:, j.parent] + np.einsum("tij,tj->ti", glob[:, j.parent], t[:, i])
        return out


# ---- reading -----------------------------------------------------------------------------------------------------

def detect_units(leg_in_file_units: float) -> str:
    """Name of the unit (:data:`UNITS`) that makes a hip-to-ankle length most like a person's (0.82 m)."""
    if not np.isfinite(leg_in_file_units) or leg_in_file_units <= 0:
        raise ValueError(f"cannot detect units from a leg length of {leg_in_file_units}")
    return min(UNITS, key=lambda u: abs(math.log(leg_in_file_units * UNITS[u] / _TYPICAL_LEG_M)))


def _parse_hierarchy(path: Path, tokens: list[str]) -> tuple[list[BVHJoint], int]:
    joints: list[BVHJoint] = []
    i = 0

    def expect(tok: str):
        nonlocal i
        if i >= len(tokens) or tokens[i] != tok:
            got = tokens[i] if i < len(tokens) else "end of file"
            raise FormatError(path, f"expected {tok!r}, got {got!r}", field="HIERARCHY")
        i += 1

    def floats(k: int, what: str) -> np.ndarray:
        nonlocal i
        try:
            v = np.array([float(t) for t in tokens[i:i + k]])
        except ValueError:
            raise FormatError(path, f"{what}: expected {k} numbers, got {tokens[i:i + k]}", field="HIERARCHY") from None
        if len(v) != k or not np.all(np.isfinite(v)):
            raise FormatError(path, f"{what}: expected {k} finite numbers", field="HIERARCHY")
        i += k
        return v

    max_joints = _limits.current().max_joints

    def channels_of(name: str) -> tuple[str, ...]:
        nonlocal i
        if i < len(tokens) and tokens[i] == "CHANNELS":
            i += 1
            try:
                k = int(tokens[i])
            except (ValueError, IndexError):
                raise FormatError(path, f"CHANNELS of {name}: expected a count", field="HIERARCHY") from None
            if not 0 <= k <= 6:
                raise FormatError(path, f"joint {name!r}: {k} channels (at most 6)", field="CHANNELS")
            i += 1
            chans = tuple(tokens[i:i + k])
            bad = [c for c in chans if c not in _CHANNELS]
            if len(chans) != k or bad:
                raise FormatError(path, f"joint {name!r}: unknown channels {bad or chans}", field="CHANNELS")
            if len(set(chans)) != len(chans):
                raise FormatError(path, f"joint {name!r}: repeated channels {chans}", field="CHANNELS")
            i += k
            return chans
        return ()

    def open_joint(parent: int) -> int:
        """Parse ``NAME { OFFSET x y z [CHANNELS ...]`` and append the joint; return its index."""
        nonlocal i
        if i >= len(tokens):
            raise FormatError(path, "expected a joint name, got end of file", field="HIERARCHY")
        name = tokens[i]
        i += 1
        if name in names:
            raise FormatError(path, f"duplicate joint name {name!r}", field="HIERARCHY")
        if len(joints) >= max_joints:
            raise _limits.LimitError(path, f"more than {max_joints} joints", limit="max_joints", field="HIERARCHY")
        expect("{")
        expect("OFFSET")
        offset = floats(3, f"OFFSET of {name}")
        channels = channels_of(name)
        names.add(name)
        joints.append(BVHJoint(name, parent, offset, channels))
        return len(joints) - 1

    # iterative (a recursive descent would overflow Python's stack on a deep skeleton)
    names: set[str] = set()
    ends: dict[int, np.ndarray] = {}

    def parse_root():
        nonlocal i
        stack = [open_joint(-1)]
        while stack:
            idx = stack[-1]
            if i >= len(tokens):
                raise FormatError(path, "expected '}', got end of file", field="HIERARCHY")
            tok = tokens[i]
            if tok == "}":
                i += 1
                stack.pop()
            elif tok == "JOINT":
                i += 1
                stack.append(open_joint(idx))
            elif tok == "End" and i + 1 < len(tokens) and tokens[i + 1] == "Site":
                i += 2
                expect("{")
                expect("OFFSET")
                ends[idx] = floats(3, f"End Site of {joints[idx].name}")
                expect("}")
            else:
                raise FormatError(path, f"unexpected {tok!r} in joint {joints[idx].name!r}", field="HIERARCHY")
        for idx, end in ends.items():
            j = joints[idx]
            joints[idx] = BVHJoint(j.name, j.parent, j.offset, j.channels, end)

    expect("HIERARCHY")
    expect("ROOT")
    parse_root()
    if i < len(tokens) and tokens[i] == "ROOT":
        raise FormatError(path, "several ROOT skeletons in one file are not supported", field="HIERARCHY")
    return joints, i


def read(path: str | Path, *, units: str | None = None, joint_map: Mapping[str, str] | None = None) -> BVH:
    """Parse a BVH file. ``units``: a key of :data:`UNITS`, or ``None`` to detect from the leg length (the joints
    of ``joint_map``, a built-in map, or the longest chain below the root)."""
    path = check_input_file(path)
    _limits.check_count(path, None, path.stat().st_size, "max_text_bytes", "file size (bytes)")
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError:
        raise FormatError(path, "not a text file") from None
    m = re.search(r"^\s*MOTION\s*$", text, flags=re.M)
    if not m:
        raise FormatError(path, "no MOTION section (truncated file?)", field="MOTION")
    joints, _ = _parse_hierarchy(path, text[:m.start()].split())
    body = text[m.end():].strip().splitlines()
    hdr = {}
    for key in ("Frames", "Frame Time"):
        if not body or not body[0].strip().startswith(key + ":"):
            raise FormatError(path, f"expected '{key}:' after MOTION", field=key)
        hdr[key] = body.pop(0).split(":", 1)[1].strip()
    try:
        n = int(hdr["Frames"])
        frame_time = float(hdr["Frame Time"])
    except ValueError:
        raise FormatError(path, f"bad header values {hdr}", field="Frames") from None
    if n < 1:
        raise FormatError(path, f"{n} frames", field="Frames")
    _limits.check_count(path, "Frames", n, "max_frames", "frames")
    if not np.isfinite(frame_time) or frame_time <= 0 or frame_time < 1e-3 or frame_time > 10:
        raise FormatError(path, f"frame time {frame_time} s is zero, negative or absurd (1 ms to 10 s)",
                          field="Frame Time")
    width = sum(len(j.channels) for j in joints)
    rows = [ln for ln in body if ln.strip()]
    if len(rows) < n:
        raise FormatError(path, f"header says {n} frames but the file has {len(rows)} (truncated?)", field="Frames")
    if len(rows) > n:
        raise FormatError(path, f"header says {n} frames but the file has {len(rows)} rows of channel values "
                                "(correct the Frames: line)", field="Frames")
    values = np.empty((n, width))
    for t in range(n):
        parts = rows[t].split()
        if len(parts) != width:
            raise FormatError(path, f"expected {width} channel values, got {len(parts)}", field="MOTION", frame=t)
        try:
            values[t] = [float(v) for v in parts]
        except ValueError:
            raise FormatError(path, "non-numeric channel value", field="MOTION", frame=t) from None
    bad = np.argwhere(~np.isfinite(values))
    if len(bad):
        raise FormatError(path, "non-finite channel value", field="MOTION", frame=int(bad[0][0]),
                          column=int(bad[0][1]))
    raw = BVH(tuple(joints), frame_time, values, 1.0, "file", str(path), hdr["Frame Time"])
    if units is None:
        leg = _leg_in_file_units(raw, joint_map)
        if not np.isfinite(leg) or leg <= 0:
            raise FormatError(path, f"cannot detect the length unit: the leg is {leg} long (hip to ankle "
                                    "offsets); pass units=", field="OFFSET")
        units = detect_units(leg)
    elif units not in UNITS:
        raise ValueError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
    _check_magnitudes(path, joints, values, UNITS[units])
    values.setflags(write=False)
    return BVH(tuple(joints), frame_time, values, UNITS[units], units, str(path), hdr["Frame Time"])


def _check_magnitudes(path: Path, joints, values: np.ndarray, unit: float) -> None:
    offsets = np.array([j.offset for j in joints] + [j.end_site for j in joints if j.end_site is not None])
    _limits.check_magnitude(path, "OFFSET", offsets * unit, "max_position_m", "offset (metres)")
    pos, ang = [], []
    c = 0
    for j in joints:
        for ch in j.channels:
            (pos if ch.endswith("position") else ang).append(c)
            c += 1
    if pos:
        _limits.check_magnitude(path, "MOTION (positions)", values[:, pos] * unit, "max_position_m",
                                "position (metres)")
    if ang:
        _limits.check_magnitude(path, "MOTION (rotations)", np.radians(values[:, ang]), "max_angle_rad",
                                "rotation (radians)")


def _choose_map(bvh: BVH, joint_map: Mapping[str, str] | None) -> tuple[str, dict[str, str]]:
    names = set(bvh.names)
    if joint_map is not None:
        missing = sorted(v for v in joint_map.values() if v not in names)
        if missing:
            raise FormatError(bvh.source, f"joint map names joints the file does not have: {missing}",
                              field="joint_map")
        return "given", dict(joint_map)
    for name, mp in JOINT_MAPS.items():
        if all(v in names for v in mp.values()):
            return name, mp
    raise FormatError(bvh.source, f"unknown skeleton: its joints {sorted(names)} match neither the humanoid nor a "
                                  f"built-in joint map ({', '.join(JOINT_MAPS)}); pass joint_map= (humanoid joint -> "
                                  "BVH joint)", field="HIERARCHY")


def _is_humanoid(bvh: BVH, skeleton: Skeleton) -> bool:
    return {j.name for j in skeleton.movable} | {"root"} <= set(bvh.names)


def _leg_in_file_units(bvh: BVH, joint_map: Mapping[str, str] | None) -> float:
    sk = Skeleton.humanoid()
    rest = bvh.source_skeleton()
    if _is_humanoid(bvh, sk):
        mp = {n: n for n in bvh.names}
        mp.update({f"{s}_ankle": f"{s}_ankle" for s in ("left", "right")})
    else:
        _, mp = _choose_map(bvh, joint_map)
    pos = {k: rest.rest_positions[rest.index(v)] for k, v in mp.items() if v in bvh.names}
    return leg_length(pos)


def load(path: str | Path, *, units: str | None = None, joint_map: Mapping[str, str] | None = None,
         resample_fps: float | None = None, skeleton: Skeleton | None = None) -> Motion:
    """Read a BVH file as a humanoid motion (exact for files :func:`save` wrote; retargeted otherwise).

    Args:
        units: file length unit (:data:`UNITS`), default detected from the leg length.
        joint_map: humanoid joint -> BVH joint for skeletons without a built-in map.
        resample_fps: resample to this rate (slerp for rotations).

    Raises:
        FormatError: malformed or truncated file, bad frame time, unknown skeleton joint names.
    """
    skeleton = skeleton or Skeleton.humanoid()
    bvh = read(path, units=units, joint_map=joint_map)
    assumptions = [f"lengths in {bvh.unit_name} ({bvh.unit:g} m per unit)"
                   + (" detected from the leg length" if units is None else " (given)")]
    meta = {"source": str(path), "format": "bvh", "root": "world", "assumptions": assumptions, "warnings": []}
    rate = bvh.fps
    printed = bvh.frame_time_text.split(".")[-1] if "." in bvh.frame_time_text else ""
    resolution = 0.5 * 10.0 ** -len(printed) if printed.isdigit() else 0.0
    if round(rate) > 0 and 0 < abs(1.0 / round(rate) - bvh.frame_time) <= 1.01 * resolution:
        # a rounded frame time (CMU's .0083333): the rate it was rounded from
        assumptions.append(f"frame time {bvh.frame_time_text} s read as {round(rate)} fps")
        rate = float(round(rate))
    local = bvh.local_rotations()
    if _is_humanoid(bvh, skeleton):
        motion = _direct(bvh, local, rate, skeleton, meta)
    else:
        name, mp = _choose_map(bvh, joint_map)
        jm = JointMap(name, mp)
        world = _up_convention(bvh.source_skeleton(), jm)
        if world != "y-up":
            assumptions.append(f"the rest pose stands along {world[0]}: read as a {world} world")
        w = axis_conversion(world)
        source = bvh.source_skeleton(up=w.T @ np.array([0.0, 1.0, 0.0]))
        g = source.global_rotations(local)
        pos = bvh.positions()  # (T, S, 3) in the file's world, metres
        leg = source_leg_length(source, jm)
        if not np.isfinite(leg) or leg < 1e-6:
            raise FormatError(bvh.source, f"the legs ({mp['left_hip']} to {mp['left_ankle']} offsets) are {leg:g} m "
                                          "long: cannot scale the skeleton", field="OFFSET")
        scale = humanoid_leg_length(skeleton) / leg
        hips = 0.5 * (pos[:, source.index(mp["left_hip"])] + pos[:, source.index(mp["right_hip"])])
        assumptions.append(f"skeleton retargeted by rotation with the {name!r} joint map; positions scaled by "
                           f"{scale:.3f} (humanoid / source leg length)")
        motion = retarget_rotations(source, jm, g, scale * hips @ w.T, rate, world=w, skeleton=skeleton,
                                    metadata=meta, body=_body_frames(source, jm, g, pos, assumptions))
        motion = _keep_end_effector_paths(motion, source, jm, scale * pos @ w.T)
    if resample_fps is not None:
        from motionfix.resample import resample

        motion = resample(motion, resample_fps)
    return motion


#: angle (rad) between the rest pose's and the clip's body axes beyond which the rest pose is not trusted
REST_POSE_MISMATCH_RAD = math.radians(30.0)


def _up_convention(source: SourceSkeleton, mapping: JointMap) -> str:
    """``"y-up"`` (the BVH convention) unless the rest pose's hips -> head line runs along z (``"z-up"``, as
    video2bvh writes)."""
    rest = source.rest_positions
    hips = 0.5 * (rest[source.index(mapping.source("left_hip"))] + rest[source.index(mapping.source("right_hip"))])
    up = rest[source.index(mapping.source("neck"))] - hips
    return "z-up" if abs(up[2]) > max(abs(up[0]), abs(up[1])) and up[2] > 0 else "y-up"


def _body_frames(source: SourceSkeleton, mapping: JointMap, g: np.ndarray, positions: np.ndarray,
                 assumptions: list[str]) -> dict:
    """Trunk segment -> body frame for the rotation transfer, for each segment (root, chest) whose rest pose puts
    the body's up axis or left-right line more than :data:`REST_POSE_MISMATCH_RAD` from where the clip's poses put
    it in that segment's frame (then the clip's median frame is used; otherwise the rest pose's, by omission)."""
    out = {}
    for segment in TRUNK_FRAMES:
        rest = rest_body_frame(source, mapping, segment)
        posed = posed_body_frame(source, mapping, g, positions, segment)
        angles = [math.acos(float(np.clip(np.dot(a, b), -1.0, 1.0)))
                  for a, b in ((rest.up, posed.up), (rest.hip_line, posed.hip_line))]
        if max(angles) > REST_POSE_MISMATCH_RAD:
            out[segment] = posed
            assumptions.append(f"{segment}: the rest pose's body axes are {math.degrees(angles[0]):.0f} deg (up) and "
                               f"{math.degrees(angles[1]):.0f} deg (left-right) from the clip's in its frame: aligned "
                               "to the clip's median body frame instead")
    return out


#: humanoid end joints whose paths a retargeted motion keeps from the source (scaled): feet stay where the source's
#: are (a locked source foot stays locked), hands reach what the source's reach.
END_EFFECTORS = ("left_ankle", "right_ankle", "left_wrist", "right_wrist")


def _keep_end_effector_paths(motion: Motion, source: SourceSkeleton, mapping: JointMap, positions: np.ndarray
                             ) -> Motion:
    """Correct the rotation transfer's limbs so that ankles and wrists follow the source's scaled paths.

    ``positions``: (T, S, 3) source joint positions already scaled to the humanoid, metres."""
    from motionfix.retarget import HINGE_CHAINS

    hinge_of = {e: h for h, (_, _, e) in HINGE_CHAINS.items()}
    targets = {e: positions[:, source.index(mapping.source(e))] for e in END_EFFECTORS}
    poles = {e: positions[:, source.index(mapping.source(hinge_of[e]))] for e in END_EFFECTORS}
    corrected, fit = follow_end_effectors(motion, targets, poles=poles)
    summary = fit.summary()
    return corrected.with_note(
        "assumptions", "ankles and wrists put on the source's scaled paths by two-bone IK (mean distance "
        + ", ".join(f"{e} {summary[e + '_before_mm']:.0f} -> {summary[e + '_after_mm']:.0f} mm" for e in END_EFFECTORS)
        + ")")


def _direct(bvh: BVH, local: np.ndarray, fps: float, skeleton: Skeleton, meta: dict) -> Motion:
    idx = {n: i for i, n in enumerate(bvh.names)}
    trans = bvh.local_translations()
    joints = {}
    for j in skeleton.movable:
        q = rot.from_matrix(local[:, idx[j.name]])
        if j.kind == "spherical":
            joints[j.name] = q
        else:
            _, angle = rot.swing_twist(q, j.axis)
            joints[j.name] = angle
    meta["assumptions"].append("joints named as the humanoid's: read without retargeting")
    return Motion(skeleton, fps, trans[:, idx["root"]], rot.from_matrix(local[:, idx["root"]]), joints,
                  metadata=meta)


# ---- writing -----------------------------------------------------------------------------------------------------

def _fmt(v: float) -> str:
    return repr(float(v))


def dumps(motion: Motion, units: str = "m") -> str:
    """The BVH text of a humanoid motion (y up, ``units`` ``"m"`` or ``"cm"``, full float precision)."""
    if units not in ("m", "cm"):
        raise ValueError(f"units must be 'm' or 'cm', got {units!r}")
    k = 1.0 / UNITS[units]
    sk = motion.skeleton
    children = {j.name: [c for c in sk.joints if c.parent == j.name] for j in sk.joints}
    tips = {fp.joint: fp.offset for fp in sk.foot_points if fp.kind == "toe"}
    order: list[str] = []
    lines = ["HIERARCHY"]

    def tip(j) -> np.ndarray:
        if j.name in tips:
            return tips[j.name]
        if j.shapes:
            return 2.0 * np.asarray(j.shapes[0].origin)
        return np.zeros(3)

    def emit(j, depth: int):
        pad = "\t" * depth
        if j.kind == "fixed":  # e.g. wrists: no rotation, an End Site
            return
        lines.append(f"{pad}{'ROOT' if j.parent is None else 'JOINT'} {j.name}")
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET " + " ".join(_fmt(v * k) for v in j.offset))
        chans = ("Xposition Yposition Zposition " if j.parent is None else "") + "Zrotation Yrotation Xrotation"
        lines.append(f"{pad}\tCHANNELS {len(chans.split())} {chans}")
        order.append(j.name)
        movable = [c for c in children[j.name] if c.kind != "fixed"]
        fixed = [c for c in children[j.name] if c.kind == "fixed"]
        for c in movable:
            emit(c, depth + 1)
        if not movable:
            end = fixed[0].offset if fixed else tip(j)
            lines.append(f"{pad}\tEnd Site")
            lines.append(pad + "\t{")
            lines.append(f"{pad}\t\tOFFSET " + " ".join(_fmt(v * k) for v in end))
            lines.append(pad + "\t}")
        lines.append(pad + "}")

    emit(sk.root, 0)
    # the exact float, zero-padded so that a reader does not take it for a rounded frame time
    ft = _fmt(motion.dt)
    if "e" not in ft and "." in ft:
        whole, frac = ft.split(".")
        ft = f"{whole}.{frac.ljust(17, '0')}"
    lines += ["MOTION", f"Frames: {motion.n_frames}", f"Frame Time: {ft}"]
    cols = []
    for name in order:
        j = sk.joint(name)
        if j.parent is None:
            cols.append(motion.root_position * k)
            q = motion.root_rotation
        elif j.kind == "spherical":
            q = motion.joint_rotations[name]
        else:
            q = rot.from_axis_angle(j.axis, motion.joint_rotations[name])
        cols.append(Rotation.from_quat(q).as_euler("ZYX", degrees=True))
    data = np.concatenate(cols, axis=1)
    lines += [" ".join(_fmt(v) for v in row) for row in data]
    return "\n".join(lines) + "\n"


def save(motion: Motion, path: str | Path, units: str = "m") -> Path:
    """Write a humanoid motion as BVH atomically (refuses to overwrite the motion's source file)."""
    if "root" not in motion.skeleton or any(n not in motion.skeleton for n in ("chest", "neck")):
        raise ValueError(f"BVH export writes the humanoid; {motion.skeleton.name!r} is not it (retarget first)")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock: the angles still encode the rotation
        text = dumps(motion, units)
    return atomic_write(path, text, inputs=[motion.metadata.get("source")])
