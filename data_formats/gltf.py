"""glTF 2.0 binary (``.glb``) writer: the humanoid's collision shapes on its joint hierarchy, animated.

Every link of the skeleton is a node named after its joint (``root``, ``chest``, ..., ``left_wrist``), parented like
the skeleton, at its joint offset (and origin rotation) in its parent; a link with collision shapes carries one mesh
of them (spheres, capsules, boxes as triangles, in the link frame), so the mesh is *parented*, not skinned. The
animation holds one channel per node and path: the root's ``translation`` and ``rotation`` (world), every movable
joint's ``rotation`` (its origin rotation times its own rotation), sampled at the motion's frame times with
``LINEAR`` interpolation. glTF is y-up, metres, quaternions (x, y, z, w), like motionfix, so nothing is converted.
"""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from motionfix import rotations as rot
from motionfix.fileio import atomic_write
from motionfix.motion import Motion
from motionfix.skeleton import CollisionShape, Skeleton

__all__ = ["save", "dumps", "shape_mesh"]

EXTENSIONS = (".glb",)

_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _sphere(radius: float, centre_z: float = 0.0, half: int = 0, rings: int = 8, segments: int = 16):
    """Vertices (V, 3), normals (V, 3) and triangles (F, 3) of a UV sphere (``half`` +1/-1: only the upper/lower
    hemisphere, moved to ``centre_z`` along z, for capsule caps)."""
    lo, hi = (0.0, np.pi) if half == 0 else ((0.0, np.pi / 2) if half > 0 else (np.pi / 2, np.pi))
    theta = np.linspace(lo, hi, rings + 1)
    phi = np.linspace(0.0, 2 * np.pi, segments + 1)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    n = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1).reshape(-1, 3)
    v = radius * n + [0.0, 0.0, centre_z]
    tris = []
    for i in range(rings):
        for j in range(segments):
            a, b = i * (segments + 1) + j, (i + 1) * (segments + 1) + j
            tris += [(a, b, a + 1), (a + 1, b, b + 1)]
    return v, n, np.array(tris)


def _capsule(radius: float, length: float, rings: int = 4, segments: int = 16):
    """A capsule along z: cylinder of ``length`` and two hemispherical caps."""
    top = _sphere(radius, 0.5 * length, +1, rings, segments)
    bottom = _sphere(radius, -0.5 * length, -1, rings, segments)
    phi = np.linspace(0.0, 2 * np.pi, segments + 1)
    ring = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=-1)
    cyl_v = np.concatenate([radius * ring + [0, 0, 0.5 * length], radius * ring - [0, 0, 0.5 * length]])
    cyl_n = np.concatenate([ring, ring])
    k = segments + 1
    cyl_t = np.array([t for j in range(segments) for t in ((j, k + j, j + 1), (j + 1, k + j, k + j + 1))])
    return _merge([top, bottom, (cyl_v, cyl_n, cyl_t)])


def _box(size: np.ndarray):
    """A box of full edge lengths ``size`` (3,), four vertices per face (flat normals)."""
    h = 0.5 * np.asarray(size, float)
    verts, norms, tris = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u, w = [a for a in range(3) if a != axis]
            corners = []
            for cu, cw in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis], p[u], p[w] = sign * h[axis], cu * h[u], cw * h[w]
                corners.append(p)
            base = len(verts)
            verts += corners
            norms += [n] * 4
            # counter-clockwise seen from outside: orient by the face normal
            a, b, c = corners[0], corners[1], corners[2]
            if np.dot(np.cross(b - a, c - a), n) > 0:
                tris += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
            else:
                tris += [(base, base + 2, base + 1), (base, base + 3, base + 2)]
    return np.array(verts), np.array(norms), np.array(tris)


def _merge(parts):
    vs, ns, ts, off = [], [], [], 0
    for v, n, t in parts:
        vs.append(v)
        ns.append(n)
        ts.append(t + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(ns), np.concatenate(ts)


def _outward(v: np.ndarray, n: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Triangles turned counter-clockwise seen from outside (glTF front faces), judged by the vertex normals."""
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    face = np.cross(b - a, c - a)
    flip = np.sum(face * (n[t[:, 0]] + n[t[:, 1]] + n[t[:, 2]]), axis=-1) < 0
    t = t.copy()
    t[flip] = t[flip][:, [0, 2, 1]]
    area = np.linalg.norm(face, axis=-1)
    return t[area > 1e-14]  # drop the degenerate triangles at the poles


def shape_mesh(shape: CollisionShape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(vertices (V, 3) metres, unit normals (V, 3), triangles (F, 3))`` of a collision shape in its link frame."""
    if shape.kind == "sphere":
        v, n, t = _sphere(shape.radius)
    elif shape.kind == "capsule":
        v, n, t = _capsule(shape.radius, shape.length)
    else:
        v, n, t = _box(shape.size)
    t = _outward(v, n, t)
    r = rot.to_matrix(shape.rotation)
    return v @ r.T + shape.origin, n @ r.T, t


class _Builder:
    """Accumulates the binary buffer, buffer views and accessors of one glTF file."""

    def __init__(self):
        self.blob = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, kind: str, component: int, target: int | None = None,
            min_max: bool = False) -> int:
        data = np.ascontiguousarray(array, dtype={_FLOAT: "<f4", _USHORT: "<u2", _UINT: "<u4"}[component])
        while len(self.blob) % 4:
            self.blob.append(0)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": data.nbytes}
        if target is not None:
            view["target"] = target
        self.blob += data.tobytes()
        self.views.append(view)
        count = data.shape[0] if kind != "SCALAR" or data.ndim == 1 else data.size
        acc = {"bufferView": len(self.views) - 1, "componentType": component, "count": int(count), "type": kind}
        if min_max:
            flat = data.reshape(int(count), -1)
            acc["min"] = [float(x) if component == _FLOAT else int(x) for x in flat.min(axis=0)]
            acc["max"] = [float(x) if component == _FLOAT else int(x) for x in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _node_rotations(motion: Motion) -> dict[str, np.ndarray]:
    """Joint name -> (T, 4) local node rotation (x, y, z, w): origin rotation times the joint's own rotation."""
    sk: Skeleton = motion.skeleton
    out = {}
    for j in sk.joints[1:]:
        if j.kind == "spherical":
            own = motion.joint_rotations[j.name]
        elif j.kind == "revolute":
            own = rot.from_axis_angle(j.axis, motion.joint_rotations[j.name])
        else:
            continue
        out[j.name] = rot.continuous(rot.multiply(np.broadcast_to(j.origin_rotation, own.shape), own))
    return out


def dumps(motion: Motion) -> bytes:
    """The ``.glb`` bytes of ``motion`` (see the module docstring)."""
    sk = motion.skeleton
    b = _Builder()
    meshes, nodes = [], []
    children: dict[int, list[int]] = {j.index: [] for j in sk.joints}
    for j in sk.joints:
        if j.parent_index >= 0:
            children[j.parent_index].append(j.index)
    for j in sk.joints:
        node: dict = {"name": j.name}
        if j.index == 0:
            node["translation"] = [float(x) for x in motion.root_position[0]]
            node["rotation"] = [float(x) for x in rot.normalize(motion.root_rotation[0])[0]]
        else:
            if np.any(j.offset):
                node["translation"] = [float(x) for x in j.offset]
            if not np.allclose(j.origin_rotation, [0, 0, 0, 1]):
                node["rotation"] = [float(x) for x in j.origin_rotation]
        if j.shapes:
            v, n, t = _merge([shape_mesh(s) for s in j.shapes])
            pos = b.add(v, "VEC3", _FLOAT, _ARRAY_BUFFER, min_max=True)
            nrm = b.add(n / np.linalg.norm(n, axis=-1, keepdims=True), "VEC3", _FLOAT, _ARRAY_BUFFER)
            idx = b.add(t.reshape(-1), "SCALAR", _USHORT if len(v) < 65535 else _UINT, _ELEMENT_ARRAY_BUFFER)
            meshes.append({"name": f"{j.name}_collision",
                           "primitives": [{"attributes": {"POSITION": pos, "NORMAL": nrm}, "indices": idx,
                                           "material": 0}]})
            node["mesh"] = len(meshes) - 1
        if children[j.index]:
            node["children"] = children[j.index]
        nodes.append(node)
    # the animation: one sampler per channel, all on the frame times
    times = b.add(motion.times, "SCALAR", _FLOAT, min_max=True)
    samplers, channels = [], []

    def channel(node: int, path: str, values: np.ndarray, kind: str):
        samplers.append({"input": times, "output": b.add(values, kind, _FLOAT), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})

    channel(0, "translation", motion.root_position, "VEC3")
    channel(0, "rotation", rot.continuous(motion.root_rotation), "VEC4")
    for name, q in _node_rotations(motion).items():
        channel(sk.index(name), "rotation", q, "VEC4")
    doc = {
        "asset": {"version": "2.0", "generator": "motionfix data_formats.gltf"},
        "scene": 0,
        "scenes": [{"name": sk.name, "nodes": [0]}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": [{"name": "collision", "pbrMetallicRoughness": {"baseColorFactor": [0.55, 0.6, 0.7, 1.0],
                                                                      "metallicFactor": 0.0,
                                                                      "roughnessFactor": 0.8}}],
        "animations": [{"name": Path(str(motion.metadata.get("source") or "motion")).stem,
                        "samplers": samplers, "channels": channels}],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": 0}],
    }
    while len(b.blob) % 4:
        b.blob.append(0)
    doc["buffers"][0]["byteLength"] = len(b.blob)
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(b.blob)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
            + struct.pack("<I4s", len(b.blob), b"BIN\x00") + bytes(b.blob))


def save(motion: Motion, path: str | Path) -> Path:
    """Write a ``.glb`` atomically (refuses to overwrite the motion's source file)."""
    return atomic_write(path, dumps(motion), inputs=[motion.metadata.get("source")])
