"""Symbolic (CasADi SX) forward kinematics of a :class:`~motionfix.skeleton.Skeleton` about an input pose.

The optimizer's variables are *local corrections* to the input pose of each frame (see :class:`VariableLayout`):

* ``root_translation`` (3): metres added to the input root position (world frame);
* ``root_rotation`` (3): rotation vector ``d`` applied in the root's body frame, ``R = R_in exp(d)``;
* one rotation vector (3) per spherical joint, in the joint's child frame, ``R = R_in exp(d)`` (so ``|d|`` is
  exactly the geodesic distance to the input rotation);
* one angle (1) per revolute joint, added to the input angle.

:func:`stage_function` builds, once per skeleton, a CasADi function of one frame ``(x (n,), pose (pose_size,),
globals (G,)) -> (features (m,), jacobian (m, n))`` where ``pose`` is the input frame in
:meth:`Skeleton.pose_layout` order and ``globals`` carry the ground normal and the camera. The rows of ``features`` are
named in :class:`FeatureLayout`: the variables themselves, absolute hinge angles, world positions of every joint, link
centre of mass, foot point and the whole-body CoM, heights of foot points and of the lowest point of every collision
shape along the ground normal, and (with a camera) pixel projections.
"""
from __future__ import annotations

import enum
import functools
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from motionfix import rotations as rot
from motionfix.skeleton import Skeleton
from motionfix.arrays import read_only as _ro

__all__ = ["Stage", "VariableLayout", "Feature", "FeatureLayout", "shape_point", "stage_function", "evaluate_stages",
           "evaluate_stages_buffered", "GLOBALS_SIZE",
           "pack_globals", "apply_corrections"]

#: globals vector: ground normal (3), camera fx, fy, cx, cy (4), world-to-camera rotation row-major (9), translation (3)
GLOBALS_SIZE = 19
#: added under the square root of |d|^2 so that exp(d) has finite derivatives at d = 0 (rad^2)
_ROTVEC_EPS = 1e-30


@dataclass(frozen=True)
class VariableLayout:
    """Names and slices of the per-frame correction vector ``x`` (n,).

    Attributes:
        skeleton: the skeleton.
        slices: block name -> slice of ``x``: ``root_translation`` (m), ``root_rotation`` (rad), then every movable
            joint by name (3 rad for spherical, 1 rad for revolute).
        size: n, the number of variables per frame.
        scales: (n,) typical magnitude of each variable (m or rad): the solver's variable scaling.
        twist: spherical joint name -> index in ``x`` of the component about the joint's bone axis.
    """

    skeleton: Skeleton
    slices: Mapping[str, slice]
    size: int
    scales: np.ndarray
    twist: Mapping[str, int]

    @classmethod
    @functools.lru_cache(maxsize=8)
    def of(cls, skeleton: Skeleton, translation_scale: float = 0.02, rotation_scale: float = 0.05
           ) -> "VariableLayout":
        slices = {"root_translation": slice(0, 3), "root_rotation": slice(3, 6)}
        c = 6
        for j in skeleton.movable:
            k = 3 if j.kind == "spherical" else 1
            slices[j.name] = slice(c, c + k)
            c += k
        scales = np.full(c, rotation_scale)
        scales[slices["root_translation"]] = translation_scale
        twist = {name: slices[name].start + _bone_axis(skeleton, name) for name in skeleton.spherical}
        return cls(skeleton, dict(slices), c, _ro(scales), twist)

    def indices(self, name: str) -> np.ndarray:
        """Indices of block ``name`` in ``x``."""
        return np.arange(self.size)[self.slices[name]]


def _bone_axis(skeleton: Skeleton, name: str) -> int:
    """Axis (0, 1, 2) of joint ``name``'s child frame along its bone: towards its farthest child joint, or along its
    first collision shape's longest extent for a leaf link (the foot)."""
    j = skeleton.joint(name)
    children = [c for c in skeleton.joints if c.parent == name]
    if children:
        v = max((c.offset for c in children), key=lambda o: float(np.linalg.norm(o)))
    elif j.shapes and np.linalg.norm(j.shapes[0].origin) > 0:
        v = j.shapes[0].origin
    else:
        v = np.array([0.0, 1.0, 0.0])
    return int(np.argmax(np.abs(v)))


class Feature(str, enum.Enum):
    """The kinds of feature rows of a stage function, each with its per-item row count and unit.

    ``VARIABLES`` (the n variables themselves, one item), ``HINGE`` (absolute revolute angle per revolute joint, 1
    row, rad), ``POSITION`` (world joint position per joint, 3 rows, m), ``LINK_COM`` (world link centre of mass per
    joint, 3 rows, m), ``FOOT`` (world foot point per foot point, 3 rows, m), ``BODY_COM`` (whole-body CoM, one item,
    3 rows, m), ``FOOT_HEIGHT`` (foot point's height along the ground normal, before subtracting the plane's offset,
    1 row, m), ``SHAPE_LOW`` (per support candidate of every collision shape, named by :func:`shape_point`: its
    height along the ground normal minus its radius, 1 row, m; a shape's lowest point is the smallest of its
    candidates), ``UV`` (with a camera: pixel projection per joint and foot point, 2 rows, px).
    """

    VARIABLES = "x"
    HINGE = "hinge"
    POSITION = "position"
    LINK_COM = "com"
    FOOT = "foot"
    BODY_COM = "body_com"
    FOOT_HEIGHT = "foot_height"
    SHAPE_LOW = "shape_low"
    UV = "uv"

    def key(self, name: str | None = None) -> str:
        """The :attr:`FeatureLayout.slices` key of item ``name`` of this kind (``None`` for the single-item kinds
        ``VARIABLES`` and ``BODY_COM``): ``"position:left_ankle"``, ``"body_com"``."""
        return self.value if name is None else f"{self.value}:{name}"


def shape_point(joint: str, shape: int, candidate: int) -> str:
    """The :attr:`Feature.SHAPE_LOW` item name of support candidate ``candidate`` of the ``shape``-th collision shape
    of link ``joint`` (candidates as :func:`_support_candidates` lists them)."""
    return f"{joint}:{shape}:{candidate}"


@dataclass(frozen=True)
class FeatureLayout:
    """Names and slices of the rows of a stage function's ``features`` (m,), by :class:`Feature` kind.

    Rows are chosen through :meth:`rows_of` (``fl.rows_of(Feature.FOOT, ["left_heel"])``), :meth:`slice_of` and
    :meth:`names`; :attr:`slices` is the flat key -> slice map behind them (keys as :meth:`Feature.key` spells them).

    Attributes:
        slices: key -> slice, in layout order.
        size: m.
        camera: whether the ``UV`` rows exist.
        items: kind -> item names of that kind, in layout order (``()`` for a kind with no rows, ``(None,)`` for the
            single-item kinds present).
    """

    slices: Mapping[str, slice]
    size: int
    camera: bool
    items: Mapping[Feature, tuple]

    def names(self, kind: Feature) -> tuple:
        """Item names of ``kind`` in layout order (``()`` where the stage has none)."""
        return tuple(self.items.get(kind, ()))

    def slice_of(self, kind: Feature, name: str | None = None) -> slice:
        """The rows of one item (``name`` ``None`` for ``VARIABLES`` and ``BODY_COM``); ``KeyError`` naming the key if
        the stage has no such item."""
        key = kind.key(name)
        try:
            return self.slices[key]
        except KeyError:
            raise KeyError(f"the stage has no feature {key!r}") from None

    def rows_of(self, kind: Feature, names=None) -> np.ndarray:
        """Concatenated row indices (int) of the items ``names`` of ``kind``, in the order given (default: all of
        them, in layout order); empty for no names."""
        names = self.names(kind) if names is None else tuple(names)
        if not names:
            return np.zeros(0, int)
        return np.concatenate([np.arange(self.size)[self.slice_of(kind, n)] for n in names])


# ---- CasADi helpers -------------------------------------------------------------------------------------------------

def _quat_matrix(ca, q):
    x, y, z, w = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def _rotvec_matrix(ca, v):
    theta = ca.sqrt(ca.dot(v, v) + _ROTVEC_EPS)
    s = ca.sin(0.5 * theta) / theta  # sin(theta/2)/theta, stable for small theta
    q = ca.vertcat(v * s, ca.cos(0.5 * theta))
    return _quat_matrix(ca, q)


def _axis_angle_matrix(ca, axis: np.ndarray, angle):
    half = 0.5 * angle
    q = ca.vertcat(ca.DM(axis) * ca.sin(half), ca.cos(half))
    return _quat_matrix(ca, q)


@dataclass(frozen=True, eq=False)
class Stage:
    """A per-frame CasADi function with its layouts.

    Attributes:
        function: ``(x, pose, globals) -> (features (m,), transposed jacobian (n, m))``.
        values: ``(x, pose, globals) -> features`` (no Jacobian, for line searches).
        variables: :class:`VariableLayout` of ``x``.
        features: :class:`FeatureLayout` of the features.
        library: path of the compiled shared library holding both functions and their loop over frames
            (:data:`_FRAMES_LOOP`), or ``None`` where they run in CasADi's virtual machine.
        jacobian_pattern: (m, n) bool, read-only: the Jacobian's structural non-zeros (``False``: zero for every
            input; a joint's position depends only on the root and the joints above it).
    """

    function: object
    values: object
    variables: VariableLayout
    features: FeatureLayout
    library: str | None = None
    jacobian_pattern: np.ndarray | None = None


@functools.lru_cache(maxsize=8)
def stage_function(skeleton: Skeleton, camera: bool = False):
    """The per-frame CasADi functions and their row layouts, as a :class:`Stage`.

    The function maps ``(x (n,), pose (pose_size,), globals (GLOBALS_SIZE,))`` to ``(features (m,), (d features /
    dx)^T (n, m))``; it is built from the skeleton's data (offsets, joint origin rotations, axes, masses, CoMs, shapes,
    foot points) as SX expressions, then compiled to C (see :func:`_compiled`), so that mapping it over frames is fast.
    """
    import casadi as ca

    vl = VariableLayout.of(skeleton)
    x = ca.SX.sym("x", vl.size)
    pose = ca.SX.sym("pose", skeleton.pose_size)
    glob = ca.SX.sym("globals", GLOBALS_SIZE)
    normal = glob[0:3]
    layout = skeleton.pose_layout()

    pos: dict[str, object] = {}
    mat: dict[str, object] = {}
    root = skeleton.root
    q_in = pose[layout["root_position"].stop:layout["root_rotation"].stop]
    pos[root.name] = pose[layout["root_position"]] + x[vl.slices["root_translation"]]
    mat[root.name] = ca.mtimes(_quat_matrix(ca, q_in),
                               _rotvec_matrix(ca, x[vl.slices["root_rotation"]]))
    hinge_rows = []
    for j in skeleton.joints[1:]:
        r0 = ca.DM(rot.to_matrix(j.origin_rotation))
        if j.kind == "spherical":
            q = pose[layout[j.name]]
            local = ca.mtimes(ca.mtimes(r0, _quat_matrix(ca, q)), _rotvec_matrix(ca, x[vl.slices[j.name]]))
        elif j.kind == "revolute":
            angle = pose[layout[j.name]][0] + x[vl.slices[j.name]][0]
            hinge_rows.append((j.name, angle))
            local = ca.mtimes(r0, _axis_angle_matrix(ca, j.axis, angle))
        else:
            local = r0
        p = j.parent
        pos[j.name] = pos[p] + ca.mtimes(mat[p], ca.DM(j.offset))
        mat[j.name] = ca.mtimes(mat[p], local)

    rows: list[tuple[Feature, str | None, object]] = [(Feature.VARIABLES, None, x)]
    rows += [(Feature.HINGE, name, a) for name, a in hinge_rows]
    rows += [(Feature.POSITION, j.name, pos[j.name]) for j in skeleton.joints]
    coms = {j.name: pos[j.name] + ca.mtimes(mat[j.name], ca.DM(j.com)) for j in skeleton.joints}
    rows += [(Feature.LINK_COM, n, c) for n, c in coms.items()]
    feet = {fp.name: pos[fp.joint] + ca.mtimes(mat[fp.joint], ca.DM(fp.offset)) for fp in skeleton.foot_points}
    rows += [(Feature.FOOT, n, p) for n, p in feet.items()]
    total = skeleton.total_mass
    body_com = sum((j.mass / total) * coms[j.name] for j in skeleton.joints)
    rows.append((Feature.BODY_COM, None, body_com))
    rows += [(Feature.FOOT_HEIGHT, n, ca.dot(normal, p)) for n, p in feet.items()]
    for j in skeleton.joints:
        for k, shape in enumerate(j.shapes):
            for i, (point, radius) in enumerate(_support_candidates(shape)):
                world = pos[j.name] + ca.mtimes(mat[j.name], ca.DM(point))
                rows.append((Feature.SHAPE_LOW, shape_point(j.name, k, i), ca.dot(normal, world) - radius))
    if camera:
        fx, fy, cx, cy = glob[3], glob[4], glob[5], glob[6]
        r_cam = ca.reshape(glob[7:16], 3, 3).T  # row-major in the vector
        t_cam = glob[16:19]
        points = {**{j.name: pos[j.name] for j in skeleton.joints}, **feet}
        for n, p in points.items():
            pc = ca.mtimes(r_cam, p) + t_cam
            rows.append((Feature.UV, n, ca.vertcat(fx * pc[0] / pc[2] + cx, fy * pc[1] / pc[2] + cy)))

    slices = {}
    items: dict[Feature, list] = {}
    c = 0
    for kind, name, expr in rows:
        k = expr.shape[0]
        slices[kind.key(name)] = slice(c, c + k)
        items.setdefault(kind, []).append(name)
        c += k
    f = ca.vertcat(*[e for _, _, e in rows])
    jac = ca.jacobian(f, x)
    # J^T is (n, m) column-major, i.e. the C-ordered (m, n) Jacobian of each frame in the mapped output buffer
    fun = ca.Function("stage", [x, pose, glob], [f, ca.densify(jac.T)], ["x", "pose", "globals"], ["f", "JT"])
    values = ca.Function("stage_values", [x, pose, glob], [f], ["x", "pose", "globals"], ["f"])
    pattern = np.zeros(jac.shape, bool)
    rows, cols = jac.sparsity().get_triplet()
    pattern[rows, cols] = True
    fun, values, library = _compiled(fun, values, _CFLAGS_CAMERA if camera else _CFLAGS)
    feature_layout = FeatureLayout(slices, c, camera, {kind: tuple(names) for kind, names in items.items()})
    return Stage(fun, values, vl, feature_layout, library, _ro(pattern, bool))


#: C compiler flags of the stage library: -O1 for the main stage (it evaluates several times faster than -O0 and
#: compiles once per machine), -O0 for the larger, rarely used camera stage (it compiles several times faster);
#: timings in ``benchmarks/solver_design.md``
_CFLAGS = ("-O1", "-fPIC", "-shared")
_CFLAGS_CAMERA = ("-O0", "-fPIC", "-shared")


#: C source appended to the generated stage library: both functions over consecutive frames of row-major (T, k)
#: arrays in one call (the globals shared), so that Python calls it once per half of the frames, through ``ctypes``,
#: which releases the GIL: two halves run side by side on two cores.
_FRAMES_LOOP = r"""
#include <stdlib.h>
CASADI_SYMBOL_EXPORT int motionfix_stage_frames(casadi_int n_frames, casadi_int jacobian, const casadi_real* x,
                                                casadi_int nx, const casadi_real* pose, casadi_int npose,
                                                const casadi_real* glob, casadi_real* f, casadi_int nf,
                                                casadi_real* jt) {
  const casadi_real* arg[3];
  casadi_real* res[2];
  casadi_int sz_arg, sz_res, sz_iw, sz_w, s;
  casadi_int* iw;
  casadi_real* w;
  int flag = 0;
  if (jacobian) stage_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  else stage_values_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  if (sz_arg > 3 || sz_res > 2) return -1;
  iw = (casadi_int*) malloc((sz_iw > 0 ? sz_iw : 1) * sizeof(casadi_int));
  w = (casadi_real*) malloc((sz_w > 0 ? sz_w : 1) * sizeof(casadi_real));
  if (!iw || !w) { free(iw); free(w); return -2; }
  arg[2] = glob;
  for (s = 0; s < n_frames && !flag; ++s) {
    arg[0] = x + s * nx;
    arg[1] = pose + s * npose;
    res[0] = f + s * nf;
    if (jacobian) {
      res[1] = jt + s * nf * nx;
      flag = stage(arg, res, iw, w, 0);
    } else {
      flag = stage_values(arg, res, iw, w, 0);
    }
  }
  free(iw);
  free(w);
  return flag;
}
"""


def _compiled(fun, values, cflags=_CFLAGS):
    """The stage functions as C code compiled once into a shared library cached on disk (CasADi code generation;
    much faster than CasADi's SX virtual machine; :func:`trajopt.native.build`) and its path, or the SX
    functions unchanged and ``None`` when no C compiler is found, compilation fails, or ``MOTIONFIX_NO_COMPILE=1``."""
    import casadi as ca

    from . import native

    if not native.enabled():
        return fun, values, None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            cg = ca.CodeGenerator("stage.c", {"with_header": False})
            cg.add(fun)
            cg.add(values)
            cg.generate(tmp + os.sep)
            src = Path(tmp, "stage.c").read_bytes() + _FRAMES_LOOP.encode()
        lib = native.build(src, "stage", cflags, salt=ca.__version__.encode())
        if lib is None:
            return fun, values, None
        return ca.external(fun.name(), lib), ca.external(values.name(), lib), lib
    except (OSError, RuntimeError):
        return fun, values, None


def _support_candidates(shape) -> list[tuple[np.ndarray, float]]:
    """Points (link frame) and radii whose lowest ``height - radius`` is a shape's lowest point: the centre of a
    sphere, the two cap centres of a capsule, the eight corners of a box. Smooth in the pose, unlike the support
    function of a box or capsule, which has kinks exactly where a foot lies flat."""
    r = rot.to_matrix(shape.rotation)
    c = np.asarray(shape.origin, float)
    if shape.kind == "sphere":
        return [(c, shape.radius)]
    if shape.kind == "capsule":
        axis = r[:, 2] * 0.5 * shape.length
        return [(c - axis, shape.radius), (c + axis, shape.radius)]
    half = 0.5 * np.asarray(shape.size, float)
    corners = []
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            for sz in (-1.0, 1.0):
                corners.append((c + r @ (half * np.array([sx, sy, sz])), 0.0))
    return corners


def pack_globals(ground_normal=(0.0, 1.0, 0.0), camera=None) -> np.ndarray:
    """The (GLOBALS_SIZE,) globals vector from a ground normal (3,) and an optional :class:`motionfix.Camera`."""
    g = np.zeros(GLOBALS_SIZE)
    g[0:3] = np.asarray(ground_normal, float)
    if camera is not None:
        k = np.asarray(camera.intrinsics, float)
        g[3:7] = [k[0, 0], k[1, 1], k[0, 2], k[1, 2]]
        g[7:16] = np.asarray(camera.rotation, float).reshape(9)
        g[16:19] = np.asarray(camera.translation, float)
    else:
        g[3:5] = 1.0
        g[7:16] = np.eye(3).reshape(9)
        g[18] = 1.0
    return g


#: frames per mapped evaluation: CasADi's map takes time linear in its size to build, so one map of a fixed size
#: is built once per stage and applied chunk by chunk
_CHUNK = 32


@functools.lru_cache(maxsize=16)
def _chunk_maps(stage: "Stage"):
    return stage.function.map(_CHUNK), stage.values.map(_CHUNK)


class _MappedEvaluator:
    """Evaluates a :class:`Stage` over ``T`` frames through CasADi's buffer interface (no DM conversions), in chunks
    of ``_CHUNK`` frames (the last one padded with copies of the final frame)."""

    def __init__(self, stage: Stage, n_frames: int):
        t, n, m = n_frames, stage.variables.size, stage.features.size
        self.shape = (t, n, m)
        self.chunks = -(-t // _CHUNK)
        tp = self.chunks * _CHUNK
        full, vals = _chunk_maps(stage)
        self._buf_full, self._eval_full = full.buffer()
        self._buf_vals, self._eval_vals = vals.buffer()
        # CasADi is column-major: a C-contiguous (T, k) array is the (k, T) argument of the mapped function
        self._x = np.zeros((tp, n))
        self._pose = np.zeros((tp, stage.variables.skeleton.pose_size))
        self._glob = np.zeros((tp, GLOBALS_SIZE))

    def _run(self, jacobian: bool):
        """Evaluate into fresh output arrays (returned, so nothing is copied afterwards)."""
        tp = self.chunks * _CHUNK
        _, n, m = self.shape
        f = np.empty((tp, m))
        jac = np.empty((tp, m, n)) if jacobian else None  # column-major (n, m T): frame s's (m, n) Jacobian
        buf, ev = (self._buf_full, self._eval_full) if jacobian else (self._buf_vals, self._eval_vals)
        for c in range(self.chunks):
            sl = slice(c * _CHUNK, (c + 1) * _CHUNK)
            buf.set_arg(0, memoryview(self._x[sl]))
            buf.set_arg(1, memoryview(self._pose[sl]))
            buf.set_arg(2, memoryview(self._glob[sl]))
            buf.set_res(0, memoryview(f[sl]))
            if jacobian:
                buf.set_res(1, memoryview(jac[sl]))
            ev()
        return f, jac

    def __call__(self, x: np.ndarray, poses: np.ndarray, globals_: np.ndarray, jacobian: bool = True):
        t = self.shape[0]
        self._x[:t] = x
        self._x[t:] = x[-1]
        self._pose[:t] = poses
        self._pose[t:] = poses[-1]
        self._glob[...] = globals_
        f, jac = self._run(jacobian)
        if not jacobian:
            return f[:t]
        return f[:t], jac[:t]


@functools.lru_cache(maxsize=16)
def _frames_loop(library: str):
    """The compiled library's loop over frames (:data:`_FRAMES_LOOP`) as a ``ctypes`` function."""
    import ctypes

    fn = ctypes.CDLL(library).motionfix_stage_frames
    i, p = ctypes.c_longlong, ctypes.c_void_p
    fn.argtypes = [i, i, p, i, p, i, p, p, i, p]
    fn.restype = ctypes.c_int
    return fn


class _FrameLoopEvaluator:
    """Evaluates a compiled :class:`Stage` over ``T`` frames by its library's loop over frames, one call per half of
    the frames (through ``ctypes``, which releases the GIL: on two cores the halves run side by side)."""

    def __init__(self, stage: Stage, n_frames: int):
        self.shape = (n_frames, stage.variables.size, stage.features.size)
        self.pose_size = stage.variables.skeleton.pose_size
        self.loop = _frames_loop(stage.library)

    def __call__(self, x: np.ndarray, poses: np.ndarray, globals_: np.ndarray, jacobian: bool = True):
        from motionfix.threads import split_frames

        t, n, m = self.shape
        x = np.ascontiguousarray(x, np.float64)
        poses = np.ascontiguousarray(poses, np.float64)
        glob = np.ascontiguousarray(globals_, np.float64)
        if x.shape != (t, n) or poses.shape != (t, self.pose_size) or glob.shape != (GLOBALS_SIZE,):
            raise ValueError(f"stage evaluation needs x ({t}, {n}), poses ({t}, {self.pose_size}) and globals "
                             f"({GLOBALS_SIZE},), got {x.shape}, {poses.shape} and {glob.shape}")
        f = np.empty((t, m))
        jac = np.empty((t, m, n)) if jacobian else None  # frame s's (m, n) Jacobian: its (n, m) column-major J^T

        def frames(lo: int, hi: int) -> None:
            flag = self.loop(hi - lo, int(jacobian), x[lo:].ctypes.data, n, poses[lo:].ctypes.data, self.pose_size,
                             glob.ctypes.data, f[lo:].ctypes.data, m, jac[lo:].ctypes.data if jacobian else None)
            if flag != 0:
                raise RuntimeError(f"compiled stage evaluation failed (code {flag}) on frames {lo}..{hi - 1}")

        if t:
            split_frames(frames, t)
        return (f, jac) if jacobian else f


def evaluate_stages_buffered(stage: Stage, n_frames: int):
    """A reusable evaluator ``(x (T, n), poses (T, pose_size), globals (G,), jacobian=True) -> features (T, m)
    [, Jacobians d features / d x (T, m, n)]`` of ``stage`` over ``n_frames`` frames: the compiled library's loop
    over frames where there is one, else CasADi's mapped function in chunks."""
    if stage.library is not None:
        return _FrameLoopEvaluator(stage, n_frames)
    return _MappedEvaluator(stage, n_frames)


def evaluate_stages(stage: Stage, x: np.ndarray, poses: np.ndarray, globals_: np.ndarray, jacobian: bool = True):
    """Evaluate a stage over frames once.

    Args:
        stage: from :func:`stage_function`.
        x: (T, n) corrections.
        poses: (T, pose_size) input poses.
        globals_: (GLOBALS_SIZE,).

    Returns:
        features (T, m) and, if ``jacobian``, (T, m, n) Jacobians d features / d x.
    """
    return evaluate_stages_buffered(stage, x.shape[0])(x, poses, globals_, jacobian)


def apply_corrections(skeleton: Skeleton, poses: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(T, pose_size) poses after applying corrections ``x`` (T, n) as :func:`stage_function` does, in numpy."""
    vl = VariableLayout.of(skeleton)
    layout = skeleton.pose_layout()
    out = np.array(poses, float, copy=True)
    out[:, layout["root_position"]] += x[:, vl.slices["root_translation"]]
    out[:, layout["root_rotation"]] = rot.multiply(rot.normalize(poses[:, layout["root_rotation"]])[0],
                                                   rot.from_rotvec(x[:, vl.slices["root_rotation"]]))
    for j in skeleton.movable:
        if j.kind == "spherical":
            out[:, layout[j.name]] = rot.multiply(rot.normalize(poses[:, layout[j.name]])[0],
                                                  rot.from_rotvec(x[:, vl.slices[j.name]]))
        else:
            out[:, layout[j.name]] = poses[:, layout[j.name]] + x[:, vl.slices[j.name]]
    return out
