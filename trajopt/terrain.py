"""Terrain meshes as ground: :class:`MeshGround`, heights and normals by ray casts on a trimesh mesh.

``MeshGround.load("stairs.obj")`` reads any mesh trimesh reads (OBJ, STL, PLY, GLB/GLTF, OFF; a scene is merged into one
mesh) in the world frame of :mod:`motionfix.conventions` (y up, metres; ``z_up=True`` converts a z-up file). The
height under ``(x, z)`` is where a vertical ray cast down from above the mesh first meets it (the upper surface), the
normal is that face's normal turned upwards; :meth:`~motionfix.ground.Ground.signed_distance` (height above the
terrain along y) then measures penetration against it, and the dynamics stage orients friction cones along the
normal. A mesh need not be watertight (a terrain is usually an open surface), but it must have faces under every point
it is asked about: elsewhere :meth:`MeshGround.height` raises ``ValueError`` naming the points (or returns NaN with
``on_miss="nan"``).

:func:`stairs` and :func:`slope` build simple terrains (tests, benchmarks, examples).
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from motionfix.conventions import UP_AXIS
from motionfix.errors import FormatError
from motionfix.ground import Ground

__all__ = ["MeshGround", "load_terrain", "stairs", "slope", "MESH_SUFFIXES"]

#: File extensions :meth:`MeshGround.load` accepts.
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
#: Faces whose normal has a smaller y component than this are walls (never stood on).
_MIN_UP = 1e-6


class MeshGround(Ground):
    """Ground given by a triangle mesh (y up, metres).

    Args:
        mesh: a ``trimesh.Trimesh`` with at least one upward-facing face.
        source: where it came from (for messages and :meth:`describe`).
        on_miss: what :meth:`height` / :meth:`normal` do for points with no face under them: ``"raise"`` a
            ``ValueError`` (default) or return ``"nan"``.

    Attributes:
        mesh: the mesh (degenerate faces removed).
        watertight: whether the mesh is closed (informational; open terrain surfaces are fine).
        notes: what was repaired or assumed while loading.
    """

    def __init__(self, mesh, *, source: str | None = None, on_miss: Literal["raise", "nan"] = "raise"):
        import trimesh

        if on_miss not in ("raise", "nan"):
            raise ValueError(f"on_miss must be 'raise' or 'nan', got {on_miss!r}")
        where = "the terrain mesh"  # FormatError puts the file name in front
        if isinstance(mesh, trimesh.Scene):
            geoms = [g for g in mesh.dump() if isinstance(g, trimesh.Trimesh)] if mesh.geometry else []
            if not geoms:
                raise FormatError(source, "the scene holds no triangle mesh to stand on")
            mesh = trimesh.util.concatenate(geoms)
        if not isinstance(mesh, trimesh.Trimesh):
            raise FormatError(source, f"expected a triangle mesh, got {type(mesh).__name__} "
                              "(a point cloud or path has no faces to stand on)")
        notes = []
        faces = np.asarray(mesh.faces)
        verts = np.asarray(mesh.vertices, float)
        if len(faces) == 0:
            raise FormatError(source, f"{where} has no faces")
        if not np.all(np.isfinite(verts)):
            raise FormatError(source, f"{where} has non-finite vertex coordinates")
        mesh = trimesh.Trimesh(vertices=verts, faces=faces, process=False)
        good = mesh.nondegenerate_faces()
        if not good.all():
            notes.append(f"{int((~good).sum())} degenerate faces removed")
            mesh.update_faces(good)
        if len(mesh.faces) == 0:
            raise FormatError(source, f"{where} has only degenerate (zero-area) faces")
        if not np.any(np.abs(mesh.face_normals[:, UP_AXIS]) > 0.1):
            raise FormatError(source, f"{where} has no faces facing up or down: nothing to stand on (is it z-up? "
                              "load it with z_up=True)")
        self.mesh = mesh
        self.source = source
        self.on_miss = on_miss
        self.watertight = bool(mesh.is_watertight)
        if not self.watertight:
            notes.append("mesh is not watertight: heights come from its upper surface")
        self.notes = tuple(notes)
        self._rays = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
        self._top = float(mesh.bounds[1][UP_AXIS]) + 1.0

    # ---- construction -------------------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path, *, z_up: bool = False, scale: float = 1.0,
             on_miss: Literal["raise", "nan"] = "raise") -> "MeshGround":
        """Read a terrain mesh file (:data:`MESH_SUFFIXES`).

        Args:
            path: the file.
            z_up: the file is z-up (as many CAD/STL exports): rotate it to y-up.
            scale: multiply coordinates by this (e.g. 0.001 for millimetres).
            on_miss: see the class.

        Raises:
            FileNotFoundError: no such file.
            FormatError: not a mesh trimesh can read, no faces, or nothing facing up.
        """
        import trimesh

        from motionfix.fileio import check_input_file

        p = check_input_file(path)
        if p.suffix.lower() not in MESH_SUFFIXES:
            raise FormatError(p, f"unsupported terrain file type {p.suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"terrain scale must be positive, got {scale}")
        try:
            loaded = trimesh.load(str(p), force="mesh", process=False)
        except Exception as e:  # noqa: BLE001 - any parser error is the user's file
            raise FormatError(p, f"cannot read terrain mesh: {type(e).__name__}: {e}") from None
        if isinstance(loaded, trimesh.Trimesh):
            loaded = loaded.copy()
            if z_up:
                loaded.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1.0, 0.0, 0.0]))
            if scale != 1.0:
                loaded.apply_scale(scale)
        return cls(loaded, source=str(p), on_miss=on_miss)

    # ---- queries ----------------------------------------------------------------------------------------------
    def _cast(self, xz) -> tuple[np.ndarray, np.ndarray]:
        """Heights (...) and upward normals (..., 3) under ``xz`` (..., 2); NaN where no face is under a point."""
        xz = np.asarray(xz, float)
        if xz.shape[-1:] != (2,):
            raise ValueError(f"terrain queries take (..., 2) horizontal (x, z) positions, got shape {xz.shape}")
        flat = xz.reshape(-1, 2)
        n = len(flat)
        heights = np.full(n, np.nan)
        normals = np.full((n, 3), np.nan)
        finite = np.all(np.isfinite(flat), axis=1)
        if n and finite.any():
            idx = np.flatnonzero(finite)
            origins = np.zeros((len(idx), 3))
            origins[:, 0] = flat[idx, 0]
            origins[:, 2] = flat[idx, 1]
            origins[:, UP_AXIS] = self._top
            down = np.zeros_like(origins)
            down[:, UP_AXIS] = -1.0
            locs, ray, tri = self._rays.intersects_location(origins, down, multiple_hits=True)
            if len(ray):
                fn = self.mesh.face_normals[tri]
                up = np.abs(fn[:, UP_AXIS])
                # highest hit per ray; among equal heights (an edge shared with a wall) the most upward face
                order = np.lexsort((-up, -np.round(locs[:, UP_AXIS], 9), ray))
                first = order[np.concatenate([[True], ray[order][1:] != ray[order][:-1]])]
                target = idx[ray[first]]
                heights[target] = locs[first, UP_AXIS]
                nrm = fn[first] * np.where(fn[first, UP_AXIS] < 0, -1.0, 1.0)[:, None]
                walls = np.abs(nrm[:, UP_AXIS]) < _MIN_UP
                nrm[walls] = np.eye(3)[UP_AXIS]
                normals[target] = nrm
        return heights.reshape(xz.shape[:-1]), normals.reshape(xz.shape[:-1] + (3,))

    def covers(self, xz) -> np.ndarray:
        """(...) bool: whether the mesh has a face under each horizontal position (..., 2)."""
        return np.isfinite(self._cast(xz)[0])

    def _check(self, xz, heights: np.ndarray) -> None:
        if self.on_miss == "raise" and np.any(np.isnan(heights)):
            xz = np.asarray(xz, float).reshape(-1, 2)
            missing = np.flatnonzero(np.isnan(heights.reshape(-1)))
            x, z = xz[missing[0]]
            lo, hi = self.mesh.bounds
            raise ValueError(
                f"{self.source or 'terrain mesh'}: no terrain face under {len(missing)} of {len(xz)} points, first "
                f"(x, z) = ({x:.3f}, {z:.3f}) m; the mesh covers x in [{lo[0]:.3f}, {hi[0]:.3f}], "
                f"z in [{lo[2]:.3f}, {hi[2]:.3f}]")

    def height(self, xz):
        h, _ = self._cast(xz)
        self._check(xz, h)
        return h

    def normal(self, xz):
        h, n = self._cast(xz)
        self._check(xz, h)
        return n

    def surface(self, xz) -> tuple[np.ndarray, np.ndarray]:
        """Heights (...) and normals (..., 3) under ``xz`` (..., 2) with one ray cast."""
        h, n = self._cast(xz)
        self._check(xz, h)
        return h, n

    def describe(self) -> dict:
        lo, hi = self.mesh.bounds
        return {"kind": "mesh", "source": self.source, "faces": int(len(self.mesh.faces)),
                "watertight": self.watertight, "bounds": [lo.tolist(), hi.tolist()], "notes": list(self.notes)}

    def __repr__(self) -> str:
        return f"MeshGround({self.source or 'mesh'}, {len(self.mesh.faces)} faces)"


def load_terrain(path: str | Path, **kwargs) -> MeshGround:
    """:meth:`MeshGround.load` (module-level, as :func:`motionfix.load`)."""
    return MeshGround.load(path, **kwargs)


def stairs(steps: int = 3, rise: float = 0.15, run: float = 0.3, width: float = 2.0, *, start: float = 0.5,
           floor: float = 1.0, direction: int = 0):
    """A watertight staircase mesh (trimesh) on the floor ``y = 0``: flat floor for ``start`` m, then ``steps``
    steps of ``rise`` x ``run`` m going up along +x (``direction=0``) or +z (``2``), then a landing of ``floor`` m;
    ``width`` m across, centred on the other horizontal axis."""
    import trimesh

    if steps < 1 or not (rise > 0 and run > 0 and width > 0 and start > 0 and floor > 0):
        raise ValueError("stairs need steps >= 1 and positive rise, run, width, start and floor lengths")
    if direction not in (0, 2):
        raise ValueError(f"direction must be 0 (x) or 2 (z), got {direction}")
    boxes = []
    thickness = 0.1
    x0 = -1.0
    length = start + steps * run + floor - x0
    boxes.append(_box(x0, x0 + length, -thickness, 0.0, width))
    for k in range(1, steps + 1):
        a = start + (k - 1) * run
        boxes.append(_box(a, x0 + length, (k - 1) * rise, k * rise, width))
    mesh = trimesh.util.concatenate(boxes)
    if direction == 2:
        mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [0.0, 1.0, 0.0]))
    return mesh


def _box(x_lo: float, x_hi: float, y_lo: float, y_hi: float, width: float):
    import trimesh

    box = trimesh.creation.box(extents=[x_hi - x_lo, y_hi - y_lo, width])
    box.apply_translation([(x_lo + x_hi) / 2, (y_lo + y_hi) / 2, 0.0])
    return box


def slope(angle: float = np.deg2rad(10.0), size: float = 6.0, *, axis: int = 0, height: float = 0.0):
    """A square open plane of ``size`` m tilted by ``angle`` rad rising along +x (``axis=0``) or +z (``2``), through
    ``(0, height, 0)``; two triangles."""
    import trimesh

    if axis not in (0, 2):
        raise ValueError(f"axis must be 0 (x) or 2 (z), got {axis}")
    if not (np.isfinite(angle) and abs(angle) < np.pi / 2 and size > 0):
        raise ValueError("slope needs |angle| < pi/2 and a positive size")
    h = size / 2
    corners = np.array([[-h, 0.0, -h], [h, 0.0, -h], [h, 0.0, h], [-h, 0.0, h]])
    corners[:, UP_AXIS] = height + np.tan(angle) * corners[:, axis]
    return trimesh.Trimesh(vertices=corners, faces=[[0, 2, 1], [0, 3, 2]], process=False)
