"""Two-bone inverse kinematics: put the humanoid's ankles and wrists on target paths.

Retargeting by rotation (:func:`motionfix.retarget.retarget_rotations`) copies segment orientations, so where the
source skeleton's proportions differ from the humanoid's (pelvis width, thigh-to-shin ratio, zero-length hip joints
carrying large rotations) its hands and feet land elsewhere and a locked source foot slides. :func:`follow_end_effectors`
corrects each limb after the rotation transfer: for a chain upper joint -> hinge -> end joint (hip -> knee -> ankle,
shoulder -> elbow -> wrist) the hinge angle is solved in closed form for the upper-to-end distance, and the upper
joint is turned by the smallest rotation that points the limb at the target. The end link keeps its world
orientation (a foot keeps its pitch and roll), and nothing above the limb moves.

Shapes: ``T`` frames. Positions in metres in motionfix's y-up world; rotations (T, 3, 3) world from link.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from . import rotations as rot
from .motion import Motion
from .retarget import HINGE_CHAINS, minimal_rotation

__all__ = ["follow_end_effectors", "LimbFit"]

@dataclass(frozen=True)
class LimbFit:
    """How far the corrected end joints are from their targets.

    Attributes:
        error_before_m: end joint name -> (T,) distance to the target before the correction, metres.
        error_after_m: end joint name -> (T,) distance after it (non-zero only where the target is out of reach).
    """

    error_before_m: Mapping[str, np.ndarray]
    error_after_m: Mapping[str, np.ndarray]

    def summary(self) -> dict[str, float]:
        """Mean distances in millimetres, per end joint, before and after."""
        out = {}
        for name in self.error_before_m:
            out[f"{name}_before_mm"] = float(np.mean(self.error_before_m[name]) * 1000)
            out[f"{name}_after_mm"] = float(np.mean(self.error_after_m[name]) * 1000)
        return out


def _hinge_angle_for_distance(o_hinge: np.ndarray, r_origin: np.ndarray, axis: np.ndarray, o_end: np.ndarray,
                              distance: np.ndarray, current: np.ndarray, limits) -> np.ndarray:
    """(T,) hinge angles ``q`` with ``|o_hinge + R_origin R_axis(q) o_end| = distance``, nearest to ``current``.

    ``o_hinge`` (3,): hinge origin in the upper link frame; ``r_origin`` (3, 3): hinge origin rotation; ``axis`` (3,)
    unit hinge axis; ``o_end`` (3,): end joint origin in the hinge link frame. Distances out of reach are clamped to
    the reachable range first.
    """
    a = r_origin.T @ o_hinge
    e_par = np.dot(o_end, axis) * axis
    e_perp = o_end - e_par
    c0 = float(np.dot(a, e_par))
    ca = float(np.dot(a, e_perp))
    cb = float(np.dot(a, np.cross(axis, e_perp)))
    amp = float(np.hypot(ca, cb))
    phi = float(np.arctan2(cb, ca))
    base = float(np.dot(o_hinge, o_hinge) + np.dot(o_end, o_end))
    lo = np.sqrt(max(base + 2 * (c0 - amp), 0.0))
    hi = np.sqrt(base + 2 * (c0 + amp))
    d = np.clip(distance, lo, hi)
    cos = np.clip(((d ** 2 - base) / 2 - c0) / max(amp, 1e-12), -1.0, 1.0)
    delta = np.arccos(cos)
    candidates = np.stack([phi + delta, phi - delta])  # (2, T)
    candidates = (candidates + np.pi) % (2 * np.pi) - np.pi
    if limits is not None:
        inside = (candidates >= limits[0] - 1e-9) & (candidates <= limits[1] + 1e-9)
    else:
        inside = np.ones_like(candidates, dtype=bool)
    cost = np.abs(candidates - current[None]) + np.where(inside, 0.0, 10.0)
    chosen = candidates[np.argmin(cost, axis=0), np.arange(candidates.shape[1])]
    if limits is not None:
        chosen = np.clip(chosen, limits[0], limits[1])
    return chosen


def _aim(v_end: np.ndarray, v_pole: np.ndarray, d_end: np.ndarray, d_pole: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations taking ``v_end`` onto ``d_end`` exactly and turning ``v_pole`` into the plane of
    ``d_end`` and ``d_pole`` (all (T, 3)); frames where a pole is parallel to its end direction keep the smallest
    rotation's result."""
    def frame(a, b):
        x = a / np.linalg.norm(a, axis=1, keepdims=True)
        y = b - np.sum(b * x, axis=1, keepdims=True) * x
        ny = np.linalg.norm(y, axis=1, keepdims=True)
        return np.stack([x, y / np.maximum(ny, 1e-12), np.cross(x, y / np.maximum(ny, 1e-12))], axis=-1), ny[:, 0]

    f_local, n_local = frame(v_end, v_pole)
    f_world, n_world = frame(d_end, d_pole)
    out = f_world @ np.swapaxes(f_local, -1, -2)
    degenerate = (n_local < 1e-6 * np.linalg.norm(v_pole, axis=1)) | (n_world < 1e-6 * np.linalg.norm(d_pole, axis=1))
    if np.any(degenerate):
        out[degenerate] = minimal_rotation(v_end[degenerate], d_end[degenerate])
    return out


def follow_end_effectors(motion: Motion, targets: Mapping[str, np.ndarray], *,
                         poles: Mapping[str, np.ndarray] | None = None,
                         weights: Mapping[str, np.ndarray] | None = None) -> tuple[Motion, LimbFit]:
    """Move the named end joints (``left_ankle``, ``right_ankle``, ``left_wrist``, ``right_wrist``) onto ``targets``.

    Args:
        motion: a motion on the humanoid (or a skeleton with the same limb chains, :data:`~motionfix.retarget.HINGE_CHAINS`).
        targets: end joint name -> (T, 3) target world positions, metres.
        poles: end joint name -> (T, 3) world positions the limb's hinge (knee, elbow) should point to (the source's
            knee or elbow): the limb's bending plane is turned through it. Without one, the upper joint turns by the
            smallest rotation and the bending plane stays the rotation transfer's.
        weights: end joint name -> (T,) share of the way from the end joint's position to its target to go, in
            [0, 1] (default 1 everywhere): the limb is solved for the blended target.

    Returns:
        The corrected motion (root and every joint outside the limbs unchanged; end links keep their world
        orientation) and a :class:`LimbFit`.

    Raises:
        ValueError: an end joint without a two-bone chain, or a target of the wrong shape or not finite.
    """
    sk = motion.skeleton
    end_to_chain = {e: (u, h) for h, (u, _, e) in HINGE_CHAINS.items()}
    fk = motion.kinematics
    joints = {name: np.asarray(q) for name, q in motion.joint_rotations.items()}
    before, after = {}, {}
    for end, target in targets.items():
        if end not in end_to_chain:
            raise ValueError(f"follow_end_effectors: {end!r} is not the end of a two-bone limb; "
                             f"known: {', '.join(sorted(end_to_chain))}")
        target = np.asarray(target, float)
        if target.shape != (motion.n_frames, 3) or not np.all(np.isfinite(target)):
            raise ValueError(f"follow_end_effectors: target of {end!r} must be finite with shape "
                             f"({motion.n_frames}, 3), got {target.shape}")
        upper, hinge = end_to_chain[end]
        ju, jh, je = sk.joint(upper), sk.joint(hinge), sk.joint(end)
        p_upper = fk.position(upper)
        r_upper = fk.rotation(upper)
        r_end = fk.rotation(end)
        r_parent = fk.rotation(ju.parent) @ rot.to_matrix(ju.origin_rotation)
        before[end] = np.linalg.norm(fk.position(end) - target, axis=1)

        if weights is not None and end in weights:
            w = np.clip(np.asarray(weights[end], float), 0.0, 1.0)[:, None]
            target = fk.position(end) + w * (target - fk.position(end))
        r_origin_h = rot.to_matrix(jh.origin_rotation)
        q_old = joints[hinge]
        q_new = _hinge_angle_for_distance(jh.offset, r_origin_h, jh.axis, je.offset,
                                          np.linalg.norm(target - p_upper, axis=1), q_old, jh.limits)
        r_hinge_local = r_origin_h @ rot.to_matrix(rot.from_axis_angle(jh.axis, q_new))  # (T, 3, 3)
        v = jh.offset + np.einsum("tij,j->ti", r_hinge_local, je.offset)  # (T, 3) end in the upper frame
        current_dir = np.einsum("tij,tj->ti", r_upper, v)
        wanted_dir = target - p_upper
        if poles is not None and end in poles:
            pole = np.asarray(poles[end], float)
            turn = _aim(current_dir, np.einsum("tij,j->ti", r_upper, jh.offset), wanted_dir, pole - p_upper)
        else:
            turn = minimal_rotation(current_dir, wanted_dir)
        r_upper_new = turn @ r_upper
        joints[upper] = rot.continuous(rot.from_matrix(np.swapaxes(r_parent, -1, -2) @ r_upper_new))
        joints[hinge] = q_new
        r_hinge_world = r_upper_new @ r_hinge_local
        if je.kind == "spherical":
            r_end_parent = r_hinge_world @ rot.to_matrix(je.origin_rotation)
            joints[end] = rot.continuous(rot.from_matrix(np.swapaxes(r_end_parent, -1, -2) @ r_end))
        p_end = p_upper + np.einsum("tij,tj->ti", r_upper_new, v)
        after[end] = np.linalg.norm(p_end - target, axis=1)
    out = motion.replace(joint_rotations=joints)
    return out, LimbFit(before, after)

