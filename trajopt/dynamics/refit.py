"""The pose re-fit: a damped Gauss-Newton IK per frame (:func:`refit_com`) that moves root and joints so the pose's
CoM reaches a target while pinned points (:func:`sole_points`, touching body links) stay at theirs, and the pinned
points' targets (:func:`_point_targets`)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motionfix import rotations as rot
from motionfix.arrays import read_only as _ro
from motionfix.conventions import UP_AXIS
from motionfix.ground import Ground
from motionfix.motion import Motion
from motionfix.threads import split_frames

__all__ = ["refit_com", "RefitInfo", "sole_points"]


@dataclass(frozen=True)
class _Dof:
    """One block of pose degrees of freedom: ``kind`` "translation" (3), "rotation" (3, world axes), "angle" (1)."""

    joint: str
    kind: str
    columns: slice


def _dof_layout(skeleton) -> list[_Dof]:
    """The re-fit's DoF blocks in column order: root translation (3), root rotation (3, world axes), then each
    movable joint's rotation (3, world axes) or hinge angle (1)."""
    out, c = [], 0
    root = skeleton.root.name
    out.append(_Dof(root, "translation", slice(c, c + 3)))
    c += 3
    out.append(_Dof(root, "rotation", slice(c, c + 3)))
    c += 3
    for j in skeleton.movable:
        n = 3 if j.kind == "spherical" else 1
        out.append(_Dof(j.name, "rotation" if n == 3 else "angle", slice(c, c + n)))
        c += n
    return out


def sole_points(skeleton) -> tuple[tuple[str, np.ndarray], ...]:
    """The re-fit's pinned points: every foot point ``(joint name, (3,) offset in the link frame, m)`` and, per foot,
    a corner of the sole beside the heel point (:attr:`FootPoint.half_width` across from it), so that a stance
    foot's three points fix its orientation too (with heel and toe alone it may roll about its centre line and put a
    sole corner into the ground)."""
    out = [(fp.joint, np.asarray(fp.offset, float)) for fp in skeleton.foot_points]
    return tuple(out + [(fp.joint, np.asarray(fp.offset, float) + np.asarray(fp.half_width, float))
                        for fp in skeleton.foot_points if fp.kind == "heel"])


def _points_world(motion: Motion, points) -> np.ndarray:
    """(T, len(points), 3) world positions of ``(joint, offset)`` points; an offset is (3,) in the link frame, or
    (T, 3), one per frame (a body link's lowest point, which wanders over its surface)."""
    fk = motion.kinematics
    out = []
    for j, off in points:
        off = np.asarray(off, float)
        if off.ndim == 1:
            out.append(fk.transform_points(j, off[None])[:, 0])
        else:
            i = motion.skeleton.index(j)
            out.append(fk.positions[:, i] + np.einsum("tij,tj->ti", fk.rotations[:, i], off))
    return np.stack(out, axis=1)


#: Frame-coupled Gauss-Newton steps of a smoothed re-fit (``refit_com(smooth_hz=...)``), after the per-frame ones:
#: near the per-frame solution the problem is almost linear, and three banded solves reach the coupled optimum.
_COUPLED_STEPS = 3

#: Weight of a touching body link's lowest point in the pose re-fit, relative to a foot point's.
_BODY_POINT_WEIGHT = 1e-4


def _body_points(motion: Motion, links) -> tuple[tuple[str, np.ndarray], ...]:
    """``(link, (T, 3) offset)`` of each link's lowest point in ``motion``, in the link frame (for
    :func:`refit_com`)."""
    fk = motion.kinematics
    out = []
    for name in links:
        i = motion.skeleton.index(name)
        rel = np.asarray(fk.lowest_point_positions)[:, i] - fk.positions[:, i]
        out.append((name, np.einsum("tji,tj->ti", fk.rotations[:, i], rel)))
    return tuple(out)


def _refit_jacobian(motion: Motion, layout: list[_Dof], subtree: np.ndarray, foot_link: np.ndarray,
                    feet: np.ndarray) -> np.ndarray:
    """Jacobian (T, 3 + 3P, n_dof) of the CoM and the pinned points (``feet`` (T, P, 3), on the links
    ``foot_link`` (P,)) w.r.t. the DoFs."""
    sk = motion.skeleton
    fk = motion.kinematics
    pos = np.asarray(fk.positions)  # (T, J, 3)
    mat = np.asarray(fk.rotations)
    link_com = np.asarray(fk.link_coms)
    m = sk.masses
    total = m.sum()
    sub_masses = subtree * m  # (J, J): the mass of every link in each joint's subtree
    sub_mass = sub_masses.sum(axis=1)  # (J,)
    sub_com = sub_masses @ link_com / np.maximum(sub_mass, 1e-12)[None, :, None]  # (T, J, 3)
    T, P = feet.shape[:2]
    n_dof = layout[-1].columns.stop
    # built DoF-major, (n_dof, comp, T, 1 + P), so that each DoF's entries are written as contiguous blocks
    jac = np.zeros((n_dof, 3, T, 1 + P))
    for d in layout:
        if d.kind == "translation":
            jac[np.arange(d.columns.start, d.columns.stop), np.arange(3)] = 1.0
    # a rotation about axis a moves a point at lever r by a x r: every row block the joint's subtree holds (the CoM
    # moves by a x the subtree's mass share times its CoM's lever); all rotating joints at once, R of them
    turning = [d for d in layout if d.kind != "translation"]
    joints = np.array([sk.index(d.joint) for d in turning])  # (R,)
    origin = np.moveaxis(pos[:, joints], 0, -1)  # (R, 3, T)
    share = (sub_mass[joints] / total)[:, None, None]
    arm = share * (np.moveaxis(sub_com[:, joints], 0, -1) - origin)  # (R, 3, T)
    levers = np.concatenate([arm[..., None], np.moveaxis(feet, -1, 0)[None] - origin[..., None]], axis=3)  # CoM, P
    holds = np.concatenate([np.ones((len(joints), 1), bool), subtree[joints][:, foot_link]], axis=1)  # (R, 1 + P)
    levers = np.where(holds[:, None, None, :], levers, 0.0)  # (R, 3, T, 1 + P)
    world = [k for k, d in enumerate(turning) if d.kind == "rotation"]  # about the world axes (3 columns each)
    if world:  # e_k x r is column k of -skew(r) = [[0, r2, -r1], [-r2, 0, r0], [r1, -r0, 0]]
        r0, r1, r2 = np.moveaxis(levers[world], 1, 0)  # (R_w, T, 1 + P) each
        x_col = np.array([turning[k].columns.start for k in world])  # the columns of the x axes (y, z follow)
        for comp, axis, value in ((0, 1, r2), (0, 2, -r1), (1, 0, -r2), (1, 2, r0), (2, 0, r1), (2, 1, -r0)):
            jac[x_col + axis, comp] = value
    hinges = [k for k, d in enumerate(turning) if d.kind == "angle"]  # about one joint axis (1 column each)
    if hinges:
        axes = []
        for k in hinges:
            j = sk.joint(turning[k].joint)
            frame = mat[:, j.parent_index] @ rot.to_matrix(j.origin_rotation)
            axes.append(frame @ j.axis)  # (T, 3)
        moved = _cross(np.stack(axes)[:, :, None], np.moveaxis(levers[hinges], 1, -1))  # (R_h, T, 1 + P, 3)
        jac[[turning[k].columns.start for k in hinges]] = np.moveaxis(moved, -1, 1)
    jac = np.ascontiguousarray(jac.transpose(2, 3, 1, 0))  # (T, 1 + P, 3, n_dof)
    return jac.reshape(T, 3 + 3 * P, n_dof)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis (length 3), broadcast (``numpy.cross`` without its per-call overhead)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _apply_step(motion: Motion, layout: list[_Dof], step: np.ndarray) -> Motion:
    """The motion with the pose step (T, n_dof) applied (world-axis rotations of each joint's subtree)."""
    sk = motion.skeleton
    mat = np.asarray(motion.kinematics.rotations)
    root_pos = np.array(motion.root_position)
    root_rot = np.array(motion.root_rotation)
    joints = {k: np.array(v) for k, v in motion.joint_rotations.items()}
    for d in layout:
        v = step[:, d.columns]
        j = sk.joint(d.joint)
        if d.kind == "translation":
            root_pos = root_pos + v
        elif j.kind == "free":
            root_rot = rot.multiply(rot.from_rotvec(v), root_rot)
        elif d.kind == "rotation":
            frame = mat[:, j.parent_index] @ rot.to_matrix(j.origin_rotation)  # joint frame in the world
            local = np.einsum("tji,tj->ti", frame, v)  # frame^T v
            joints[j.name] = rot.multiply(rot.from_rotvec(local), joints[j.name])
        else:
            a = joints[j.name] + v[:, 0]
            if j.limits is not None:
                a = np.clip(a, j.limits[0], j.limits[1])
            joints[j.name] = a
    return motion.replace(root_position=root_pos, root_rotation=root_rot, joint_rotations=joints)


@dataclass(frozen=True)
class RefitInfo:
    """How the pose re-fit went: largest CoM and foot-point errors left (m), Gauss-Newton steps taken and the DoF
    change in total, (T, n_dof) (the steps summed: what the re-fit's regularisation prices; a later re-fit to nearby
    targets may start from it, ``start=``)."""

    com_error: float
    point_error: float
    iterations: int
    change: np.ndarray | None = None


def refit_com(motion: Motion, com_target: np.ndarray, point_targets: np.ndarray | None = None, *,
              iterations: int = 6, tolerance: float = 1e-7, com_sigma: float = 1e-4, point_sigma: float = 1e-5,
              translation_sigma: float = 0.1, rotation_sigma: float = 0.3, points=None,
              point_weights: np.ndarray | None = None, max_step: float = 0.25, root_rotation_sigma: float | None = None,
              hanging_sigma: float | None = None, start: np.ndarray | None = None,
              smooth_hz: float | None = None) -> tuple[Motion, RefitInfo]:
    """Move root and joints so the CoM follows ``com_target`` while the foot points stay at ``point_targets``.

    Per frame, damped Gauss-Newton on ``|c(q) - c*|/com_sigma`` and ``|p(q) - p*|/point_sigma`` plus the total change
    ``|dq|`` (root translation over ``translation_sigma`` m, rotations over ``rotation_sigma`` rad) from the input
    pose; Jacobians are analytic (each joint rotates its subtree). The feet weigh more than the CoM
    (``point_sigma < com_sigma``): where a CoM target is out of the legs' reach the feet stay and the CoM falls short.

    Without ``smooth_hz`` frames are independent. The CoM and the pins fix only some directions of the pose change;
    the rest is chosen per frame by the regularisation, and where the Jacobian changes fast (a leg reaching its
    stretch at a take-off, pins switching between follow and stay) that choice jumps from one frame to the next: the
    free arms swing in a frame or two. ``smooth_hz`` couples the frames: it prices the second difference of the total
    change too, ``k |c[t-1] - 2 c[t] + c[t+1]|^2`` per DoF with the regularisation's weights and
    ``k = (fps / (2 pi smooth_hz))^4``, so that the change has no content much above ``smooth_hz`` where the targets
    leave it free (a second-order low-pass of that cut-off); the targets themselves are still met per frame. The
    per-frame steps run first, then three frame-coupled ones (one banded solve each) move the change to the coupled
    optimum.

    Args:
        motion: the pose trajectory to adjust.
        com_target: (T, 3) CoM to reach, m.
        point_targets: (T, P, 3) foot point positions to keep, m (default: the input's own).
        points: the ``P`` pinned points as ``(joint name, (3,) or (T, 3) offset)`` pairs (default: the skeleton's
            foot points; :func:`sole_points` adds a sole corner per foot).
        point_weights: (T, P) in [0, 1], how much each point's target counts per frame (default all 1): a body
            link is held only near the frames where it touches the ground. The reported point error counts the
            points with weight 1 only.
        iterations: Gauss-Newton steps at most.
        tolerance: the per-frame steps stop once every frame's CoM is within this of its target and every point of
            weight 1 within 10 times it (m).
        max_step: largest change of any DoF in one Gauss-Newton step (m or rad); a longer step is shortened (where
            the targets are out of reach, full steps overshoot and the iteration can run away).
        root_rotation_sigma: rotation scale of the root instead of ``rotation_sigma`` (rad; ``None``: the same).
        hanging_sigma: rotation scale of the joints whose subtree holds no pinned point of non-zero weight (rad;
            ``None``: ``rotation_sigma``): small values move the CoM with the root and the joints that carry the
            contacts, not with free limbs.
        start: optional (T, n_dof) DoF change to start from (applied as one step, and counted in the total the
            regularisation prices), e.g. a scaled :attr:`RefitInfo.change` of a re-fit to targets nearby: the steps
            then only correct what the change misses.
        smooth_hz: cut-off of the change where the targets leave it free, Hz (``None``: frames independent).
    """
    sk = motion.skeleton
    target = np.asarray(com_target, float)
    if target.shape != (motion.n_frames, 3):
        raise ValueError(f"com_target must have shape ({motion.n_frames}, 3), got {target.shape}")
    if smooth_hz is not None and not (np.isfinite(smooth_hz) and smooth_hz > 0):
        raise ValueError(f"refit_com: smooth_hz must be positive and finite (or None), got {smooth_hz!r}")
    layout = _dof_layout(sk)
    subtree = sk.subtree
    def pinned_world(m: Motion) -> np.ndarray:  # (T, P, 3) the pinned points of ``m``
        return np.asarray(m.kinematics.foot_points) if points is None else _points_world(m, points)

    pts_target = np.asarray(pinned_world(motion) if point_targets is None else point_targets, float)
    n_dof = layout[-1].columns.stop
    reg = np.empty(n_dof)
    P = pts_target.shape[1]
    pw = np.ones((motion.n_frames, P)) if point_weights is None else np.asarray(point_weights, float)
    if pw.shape != (motion.n_frames, P):
        raise ValueError(f"point_weights must have shape ({motion.n_frames}, {P}), got {pw.shape}")
    pinned_joints = [fp.joint for fp in sk.foot_points] if points is None else [j for j, _ in points]
    held_links = [sk.index(j) for k, j in enumerate(pinned_joints) if np.any(pw[:, k] > 0)]
    carries = subtree[:, held_links].any(axis=1) if held_links else np.zeros(len(sk.joints), bool)
    for d in layout:
        sigma = translation_sigma if d.kind == "translation" else rotation_sigma
        if d.kind != "translation":
            if d.joint == sk.root.name and root_rotation_sigma is not None:
                sigma = root_rotation_sigma
            elif not carries[sk.index(d.joint)] and hanging_sigma is not None:
                sigma = hanging_sigma
        reg[d.columns] = 1.0 / sigma ** 2
    held = np.repeat(pw >= 1.0, 3, axis=1)  # (T, 3P) rows whose error is reported
    w = np.concatenate([np.full((motion.n_frames, 3), 1.0 / com_sigma ** 2),
                        np.repeat(pw, 3, axis=1) / point_sigma ** 2], axis=1)  # (T, 3 + 3P)
    total = np.zeros((motion.n_frames, n_dof))
    current = motion
    if start is not None:
        total = np.array(start, float, copy=True)
        if total.shape != (motion.n_frames, n_dof):
            raise ValueError(f"start must have shape ({motion.n_frames}, {n_dof}), got {total.shape}")
        current = _apply_step(motion, layout, total)
    com_err = point_err = np.inf
    done = 0
    smooth = None  # the second-difference price's factor k, where the frames are coupled
    if smooth_hz is not None and motion.n_frames >= 3:
        smooth = (motion.fps / (2.0 * np.pi * smooth_hz)) ** 4
    foot_link = sk.indices(pinned_joints)
    coupled = 0  # frame-coupled steps taken (they follow the per-frame steps: see smooth_hz)
    while True:
        feet = pinned_world(current)
        err = np.concatenate([target - np.asarray(current.kinematics.com),
                              (pts_target - feet).reshape(motion.n_frames, -1)], axis=1)  # (T, 3 + 3P)
        com_err = float(np.abs(err[:, :3]).max())
        point_err = float(np.abs(np.where(held, err[:, 3:], 0.0)).max()) if P else 0.0
        per_frame = not coupled and done < iterations and not (com_err < tolerance and point_err < 10 * tolerance)
        if not per_frame and (smooth is None or coupled >= _COUPLED_STEPS):
            break
        jac = _refit_jacobian(current, layout, subtree, foot_link, feet)
        jwt = np.swapaxes(jac * w[:, :, None], 1, 2)
        lhs = jwt @ jac + np.diag(reg)[None]
        rhs = (jwt @ err[..., None])[..., 0] - reg[None] * total
        if per_frame:
            step = np.empty_like(total)

            def solve_frames(lo, hi, lhs=lhs, rhs=rhs, step=step):  # LAPACK releases the GIL: two halves side by side
                step[lo:hi] = np.linalg.solve(lhs[lo:hi], rhs[lo:hi, :, None])[..., 0]

            split_frames(solve_frames, motion.n_frames)
            done += 1
        else:
            step = _coupled_step(lhs, rhs, reg, smooth, total)
            coupled += 1
        step *= np.minimum(1.0, max_step / np.maximum(np.abs(step).max(axis=1, keepdims=True), 1e-300))
        total += step
        current = _apply_step(current, layout, step)
    done += coupled
    return current, RefitInfo(com_err, point_err, done, _ro(total))


def _second_difference_weights(n_frames: int) -> np.ndarray:
    """(3, T) the bands of ``D2^T D2`` (``D2`` the (T - 2, T) second-difference matrix, rows ``(1, -2, 1)``): row 0
    the diagonal, row 1 the entries (t, t + 1), row 2 the entries (t, t + 2) (the last one or two unused)."""
    stencil = np.array([1.0, -2.0, 1.0])
    out = np.zeros((3, n_frames))
    rows = np.arange(n_frames - 2)
    for a in range(3):  # each row r of D2 adds stencil[a] stencil[b] at (r + a, r + b)
        for b in range(a, 3):
            np.add.at(out[b - a], rows + a, stencil[a] * stencil[b])
    return out


def _coupled_step(lhs: np.ndarray, rhs: np.ndarray, reg: np.ndarray, k: float, total: np.ndarray) -> np.ndarray:
    """The Gauss-Newton step (T, n) with the frames coupled: the per-frame normal equations ``lhs`` (T, n, n),
    ``rhs`` (T, n) plus the price ``k sum_t |reg^(1/2) (c[t-1] - 2 c[t] + c[t+1])|^2`` of the total change
    ``c = total + step`` (``reg`` (n,) the regularisation's weights). One banded Cholesky solve on one BLAS thread: in
    frame-major order the matrix is symmetric positive definite with ``3 n - 1`` bands above the diagonal (a block
    factorisation frame by frame, or a general sparse LU, measured slower)."""
    from scipy.linalg import solveh_banded

    from .._blas import single_threaded_blas

    t_n, n = rhs.shape
    price = k * _second_difference_weights(t_n)[:, :, None] * reg[None, None, :]  # (3, T, n): (t, d) with (t + s, d)
    u = 3 * n - 1
    ab = np.zeros((u + 1, t_n * n))  # upper form: ab[u + i - j, j] = A[i, j] for i <= j
    for off in range(n):  # the frames' own blocks: A[t n + a, t n + a + off]
        cols = (np.arange(t_n)[:, None] * n + np.arange(off, n)[None, :]).reshape(-1)
        ab[u - off, cols] = np.diagonal(lhs, off, axis1=1, axis2=2).reshape(-1)
    for s in range(3):
        ab[u - s * n, s * n:] += price[s, :t_n - s].reshape(-1)
    c = np.asarray(total, float)
    pull = price[0] * c  # the price's gradient at the change so far
    for s in (1, 2):
        pull[:-s] += price[s, :t_n - s] * c[s:]
        pull[s:] += price[s, :t_n - s] * c[:-s]
    with single_threaded_blas():
        return solveh_banded(ab, (rhs - pull).reshape(-1), check_finite=False).reshape(t_n, n)


def _swing_follow(allowed: np.ndarray, ramp: int) -> np.ndarray:
    """(T, P) in [0, 1]: 0 where a point may touch the ground, rising to 1 over ``ramp`` frames away from it (1 for a
    point that never touches)."""
    t_n, p_n = allowed.shape
    dist = np.full((t_n, p_n), np.inf)
    frames = np.arange(t_n)
    for k in range(p_n):
        on = np.flatnonzero(allowed[:, k])
        if len(on):
            pos = np.searchsorted(on, frames)
            left = np.abs(frames - on[np.clip(pos - 1, 0, len(on) - 1)])
            right = np.abs(on[np.clip(pos, 0, len(on) - 1)] - frames)
            dist[:, k] = np.minimum(left, right)
    return np.clip(dist / ramp, 0.0, 1.0)


def _point_targets(feet: np.ndarray, follow: np.ndarray, shift: np.ndarray, ground: Ground,
                   groups: np.ndarray | None = None, low: float = 0.03, deep: float = 0.0) -> np.ndarray:
    """Pinned point targets (T, P, 3): the points as the input has them (points more than ``deep`` m inside the
    terrain lifted onto it; shallower ones stay, so a stance foot the kinematic stage placed within its tolerance
    does not move), moved with the CoM ``shift`` (T, 3) away from contact (``follow``); a point within ``low`` m of
    the ground is never moved lower than that (a swing foot skimming the floor would put its sole's edge in).
    Points of one foot (equal ``groups`` (P,) labels) move together, with the foot's smallest ``follow`` and largest
    such lift, so a moving foot only translates and its sole keeps its clearance."""
    if groups is None:
        groups = np.arange(feet.shape[1])
    base = np.array(feet, float)
    h0 = _heights(ground, base)
    base[..., UP_AXIS] -= np.where(h0 < -deep, h0, 0.0)
    h0 = np.maximum(h0, np.where(h0 < -deep, 0.0, h0))
    follow = np.array(follow, float)
    for g in np.unique(groups):
        follow[:, groups == g] = follow[:, groups == g].min(axis=1, keepdims=True)
    target = base + follow[..., None] * shift[:, None, :]
    lift = np.maximum(np.minimum(h0, low) - _heights(ground, target), 0.0)  # up to where it may not go below
    for g in np.unique(groups):
        lift[:, groups == g] = lift[:, groups == g].max(axis=1, keepdims=True)
    target[..., UP_AXIS] += lift
    return target


def _heights(ground: Ground, points: np.ndarray) -> np.ndarray:
    """(...,) signed heights of ``points`` (..., 3) above ``ground``, m (``ValueError`` over no terrain face)."""
    return np.asarray(ground.signed_distance(points), float)
