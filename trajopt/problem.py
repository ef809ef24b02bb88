"""The kinematic cleaning problem, specified independently of how it is solved.

A :class:`Problem` is a list of named :class:`Term` objects over the rows of the per-frame stage function
(:mod:`trajopt.symbolic`): costs (data fidelity, smoothness, targets) and constraints (stance, ground contact,
penetration, joint limits), each with its weights already converted from the config's physical scales. How the terms
become a linear system is :mod:`trajopt.solver`'s business.

Term catalogue (name: residual, unit):

* ``rotation_fidelity``: rotation-vector correction of the root and each spherical joint (geodesic deviation), rad;
  ``hinge_fidelity``: hinge angle correction, rad; ``translation_fidelity``: root position correction, m.
* ``regularization``: all corrections, confidence-independent, small.
* ``points3d``: world joint positions minus observed 3D points, m; ``keypoints2d``: projections minus observed 2D
  keypoints, px.
* ``acceleration`` / ``jerk``: second / third differences of joint, link-CoM and foot-point positions, m/s^2, m/s^3
  (the acceleration minus that of the low-pass reference when one is given: only high-frequency content is
  penalised); ``hinge_acceleration``: second differences of hinge angles, rad/s^2.
* ``com_target``: whole-body CoM minus a target trajectory (the dynamics stage's hook), m.
* ``anchor``: corrections of frames fixed by a previous window, rad or m.
* ``soft_stance``: horizontal motion of a foot point between consecutive frames, weighted by how likely it is in
  contact there (low and slow in the low-pass reference) while no stance constraint holds it, m per frame.
* constraints ``stance`` (a stance point's motion between consecutive contact frames, m), ``ground_contact`` (stance
  point height above the ground, m), ``flat_contact`` (heights of the two sole corners at a stance point's heel or toe
  edge, m: the edge keeps the tilt it has in the reference, its lower corner on the ground; the stance point's
  ``ground_contact`` height is then half that tilt), ``penetration`` (lowest point of every collision shape above
  the ground, m, inequality), ``joint_limits`` (hinge angles inside their limits, rad, inequality).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import numpy as np

from motionfix.motion import Motion

# CleanConfig (trajopt.config, the type of build_problem's config) is not imported: trajopt.config imports
# trajopt.solver for its nested solver options, and trajopt.solver imports this module
from .symbolic import Stage, evaluate_stages, pack_globals, stage_function

__all__ = ["Term", "Problem", "build_problem", "contact_tilt_of", "ground_plane"]

TermKind = Literal["cost", "equality", "inequality"]

#: constraint penalty weights (1/unit^2) the augmented Lagrangian starts from, relative to the stiffest cost weight
_PENALTY_RELATIVE = 300.0
#: inequality penalty weights relative to the equality penalty (no multipliers: their stiffness alone keeps them)
_INEQUALITY_RELATIVE = 10.0
#: width (m or rad) of the quadratic start of the inequalities' smoothed hinge (a sharp hinge, measured, costs many
#: rejected steps as shapes enter and leave the active set)
_SOFTNESS = 1e-3


@dataclass(frozen=True, eq=False)
class Term:
    """One named residual block.

    For output frame ``t`` the residual rows are ``sum_a stencil[a] * features[t + a, rows] - target[t]``.

    Attributes:
        name: term name (see the module docstring).
        kind: ``"cost"`` (sum of ``weight * residual^2``), ``"equality"`` (residual = 0) or ``"inequality"``
            (residual >= 0); constraints use ``weight`` as their initial penalty and ignore zero-weight entries.
        rows: (k,) feature rows.
        stencil: temporal coefficients (length K: the term couples K consecutive frames).
        target: (T - K + 1, k) targets, in the feature's unit.
        weight: (T - K + 1, k) weights, 1/unit^2 (0 switches an entry off).
        huber: robust-loss threshold on the weighted residual norm of each group (``None``: plain least squares).
        group: rows per robust group (3 for a point or rotation vector).
        unit: unit of the residual, for reports.
        softness: width of an inequality's smooth one-sided penalty, in the residual's unit.
    """

    name: str
    kind: TermKind
    rows: np.ndarray
    stencil: tuple[float, ...]
    target: np.ndarray
    weight: np.ndarray
    huber: float | None = None
    group: int = 1
    unit: str = ""
    softness: float = 1e-3

    def __post_init__(self):
        k = len(self.rows)
        if self.target.shape != self.weight.shape or self.target.ndim != 2 or self.target.shape[1] != k:
            raise ValueError(f"term {self.name}: target {self.target.shape} / weight {self.weight.shape} do not match "
                             f"{k} rows")
        if k % self.group:
            raise ValueError(f"term {self.name}: {k} rows are not a multiple of the group size {self.group}")

    @functools.cached_property
    def index(self) -> slice | np.ndarray:
        """``rows`` as a slice where they are consecutive (so that selecting them makes a view, not a copy), else
        the (k,) array itself."""
        r = np.asarray(self.rows)
        if r.size and np.array_equal(r, np.arange(r[0], r[0] + r.size)):
            return slice(int(r[0]), int(r[0]) + r.size)
        return r


@dataclass(frozen=True, eq=False)
class Problem:
    """A cleaning problem over ``T`` frames.

    Attributes:
        stage: the per-frame CasADi stage (:class:`trajopt.symbolic.Stage`).
        poses: (T, pose_size) input poses the corrections apply to.
        globals: (GLOBALS_SIZE,) ground normal and camera.
        terms: the named terms.
        tolerance: largest equality-constraint violation accepted as converged, m or rad.
        inequality_tolerance: largest inequality violation accepted as converged (penetration depth, m; joint
            limit excess, rad).
        ground_offset: the ground plane's offset along its normal, m (``normal . x = offset`` on the ground).
    """

    stage: Stage
    poses: np.ndarray
    globals: np.ndarray
    terms: tuple[Term, ...]
    tolerance: float
    ground_offset: float
    inequality_tolerance: float = 1e-3

    @property
    def n_frames(self) -> int:
        return self.poses.shape[0]

    @property
    def variables(self):
        return self.stage.variables

    @property
    def features(self):
        return self.stage.features

    @property
    def bandwidth(self) -> int:
        """Frames coupled by the longest stencil (K)."""
        return max((len(t.stencil) for t in self.terms), default=1)

    def term(self, name: str) -> Term:
        for t in self.terms:
            if t.name == name:
                return t
        raise KeyError(f"problem has no term {name!r}; terms: {', '.join(t.name for t in self.terms)}")


def ground_plane(ground) -> tuple[np.ndarray, float]:
    """(unit normal (3,), offset) of a ground, ``normal . x = offset`` on it; non-planar grounds are replaced by their
    tangent plane under the origin."""
    if hasattr(ground, "normal_vector") and hasattr(ground, "point"):
        n = np.asarray(ground.normal_vector, float)
        return n, float(n @ np.asarray(ground.point, float))
    n = np.asarray(ground.normal(np.zeros(2)), float)
    p = np.array([0.0, float(ground.height(np.zeros(2))), 0.0])
    return n, float(n @ p)


def _edge_corner_keys(skeleton, foot_point) -> list[str]:
    """Feature keys of the two bottom corners of a foot box along the edge through ``foot_point`` (its heel or toe
    edge), ``[]`` if the foot has no box."""
    from .symbolic import _support_candidates

    joint = skeleton.joint(foot_point.joint)
    for k, shape in enumerate(joint.shapes):
        if shape.kind != "box":
            continue
        corners = np.array([p for p, _ in _support_candidates(shape)])
        dist = np.linalg.norm(corners - np.asarray(foot_point.offset, float), axis=1)
        nearest = np.argsort(dist)[:2]
        return [f"shape_low:{joint.name}:{k}:{i}" for i in sorted(nearest)]
    return []


def contact_tilt_of(motion: Motion, mask: np.ndarray, normal=(0.0, 1.0, 0.0)) -> np.ndarray:
    """(T, P) sideways tilt of each foot point's sole edge (height of its first edge corner above its second along
    the ground normal, m), held constant over each contact episode of its foot (the frames where any of the foot's
    points is in contact, ``mask`` (T, P) over ``skeleton.foot_points``): the median over the episode of the foot's
    mean edge tilt. A stance point is locked in place for its whole interval, so its height, half the tilt, must not
    vary; computed once for a whole clip, so that windows agree."""
    from motionfix.contacts import true_runs

    sk = motion.skeleton
    edges = [_edge_corner_keys(sk, fp) for fp in sk.foot_points]
    t = motion.n_frames
    if not all(edges):
        return np.zeros((t, len(edges)))
    stage = stage_function(sk)
    rows = stage.features.rows([k for e in edges for k in e])
    feats = evaluate_stages(stage, np.zeros((t, stage.variables.size)), motion.to_array(), pack_globals(normal),
                            jacobian=False)
    h = feats[:, rows].reshape(t, len(edges), 2)
    tilt = h[..., 0] - h[..., 1]
    out = np.array(tilt, float, copy=True)
    sides = [fp.side for fp in sk.foot_points]
    for side in dict.fromkeys(sides):
        cols = [j for j, s_ in enumerate(sides) if s_ == side]
        foot = tilt[:, cols].mean(axis=1)
        for a, b in true_runs(np.asarray(mask, bool)[:, cols].any(axis=1)):
            out[a:b, cols] = np.median(foot[a:b])
    return out


def _per_frame(values: np.ndarray, k: int) -> np.ndarray:
    return np.repeat(np.asarray(values, float)[:, None], k, axis=1)


def _observed_targets(values, confidences, names, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Observed positions of ``names`` side by side, (T, D * len(names)), and their per-component confidence weights
    (1 where none is given); missing (non-finite) observations get target 0 and weight 0."""
    target = np.concatenate([np.asarray(values[n], float) for n in names], axis=1)
    dim = target.shape[1] // len(names)
    c = np.concatenate([np.repeat(np.asarray(confidences.get(n, np.ones(n_frames)), float)[:, None], dim, 1)
                        for n in names], axis=1)
    bad = ~np.isfinite(target)
    return np.where(bad, 0.0, target), np.where(bad, 0.0, c)


def build_problem(motion: Motion, config: CleanConfig, contacts, ground, *, com_target: np.ndarray | None = None,
                  com_sigma: float = 0.01, anchor: tuple[np.ndarray, np.ndarray] | None = None,
                  joint_confidence: dict | None = None, reference: Motion | None = None,
                  contact_likelihood: np.ndarray | None = None,
                  contact_tilt: np.ndarray | None = None) -> Problem:
    """Specify the cleaning problem of ``motion``.

    Args:
        motion: the input (its poses are the linearisation point; corrections are relative to them).
        config: weights and switches.
        contacts: a :class:`motionfix.contacts.ContactSchedule` of ``motion``'s frames.
        ground: a :class:`motionfix.ground.Ground`.
        com_target: optional (T, 3) whole-body CoM targets, m (NaN rows are ignored) — the dynamics stage's hook.
        com_sigma: scale of the CoM target term, m.
        anchor: optional ``(mask (T,) bool, x (T, n))``: frames whose corrections are pinned to ``x`` (windows).
        joint_confidence: optional block name (``"root_rotation"`` or a movable joint) -> (T,) weights in [0, 1]
            multiplying that joint's rotation fidelity (0 where its input rotation is an outlier).
        reference: optional low-pass copy of ``motion`` (same frames): the acceleration terms then penalise the
            deviation from *its* accelerations (high-frequency content) instead of all acceleration, so that real,
            fast motion is not flattened.
        contact_likelihood: optional (T, P) values in [0, 1] over ``skeleton.foot_points``: how likely each foot
            point is in contact; with ``config.soft_stance_sigma > 0`` the horizontal motion of a point between two
            frames not joined by a stance constraint costs ``(speed / soft_stance_sigma)^2`` times the smaller of the
            two likelihoods (a soft lock where the contact labels are uncertain).
        contact_tilt: optional (T, P) sideways tilt (m) of each foot point's sole edge that the ``flat_contact``
            constraint keeps, from :func:`contact_tilt_of` (default: that of ``motion`` itself).
    """
    obs = motion.observations
    camera = bool(obs.keypoints2d) and obs.camera is not None
    stage = stage_function(motion.skeleton, camera=camera)
    vl, fl = stage.variables, stage.features
    sk = motion.skeleton
    t = motion.n_frames
    fps = motion.fps
    conf = np.asarray(motion.confidence, float)
    normal, offset = ground_plane(ground)
    terms: list[Term] = []
    x_rows = np.arange(fl.size)[fl.slices["x"]]

    # ---- data fidelity -----------------------------------------------------------------------------------------
    rot_blocks = ["root_rotation", *sk.spherical]
    rows = np.concatenate([x_rows[vl.slices[b]] for b in rot_blocks])
    sig = np.concatenate([np.full(3, config.root_rotation_sigma if b == "root_rotation" else config.rotation_sigma)
                          for b in rot_blocks])
    for name, idx in vl.twist.items():
        sig[list(rows).index(x_rows[idx])] = min(config.twist_sigma, config.rotation_sigma)
    jc = joint_confidence or {}

    def joint_weights(blocks, per_block: int) -> np.ndarray:
        return np.concatenate([np.repeat(np.asarray(jc.get(b, np.ones(t)), float)[:, None], per_block, axis=1)
                               for b in blocks], axis=1)

    w = conf[:, None] / sig[None] ** 2 * joint_weights(rot_blocks, 3)
    terms.append(Term("rotation_fidelity", "cost", rows, (1.0,), np.zeros((t, len(rows))), w, config.huber, 3, "rad"))
    if sk.revolute:
        rows = np.concatenate([x_rows[vl.slices[n]] for n in sk.revolute])
        w = _per_frame(conf, len(rows)) / config.rotation_sigma ** 2 * joint_weights(sk.revolute, 1)
        terms.append(Term("hinge_fidelity", "cost", rows, (1.0,), np.zeros_like(w), w, config.huber, 1, "rad"))
    rows = x_rows[vl.slices["root_translation"]]
    w = _per_frame(conf, 3) / config.translation_sigma ** 2
    terms.append(Term("translation_fidelity", "cost", rows, (1.0,), np.zeros_like(w), w, config.huber, 3, "m"))
    if config.regularization > 0:
        w = np.repeat((config.regularization / np.asarray(vl.scales) ** 2)[None], t, axis=0)
        terms.append(Term("regularization", "cost", x_rows, (1.0,), np.zeros_like(w), w, None, 1, "rad|m"))

    # ---- observations ------------------------------------------------------------------------------------------
    foot_names = {fp.name for fp in sk.foot_points}

    def point_key(name: str) -> str:
        if name in foot_names:
            return f"foot:{name}"
        sk.index(name)
        return f"position:{name}"

    if obs.points3d:
        names = sorted(obs.points3d)
        rows = fl.rows([point_key(n) for n in names])
        target, c = _observed_targets(obs.points3d, obs.points3d_confidence, names, t)
        terms.append(Term("points3d", "cost", rows, (1.0,), target, c / config.point_sigma ** 2, config.huber, 3, "m"))
    if camera:
        names = sorted(obs.keypoints2d)
        rows = fl.rows([f"uv:{n}" for n in names])
        target, c = _observed_targets(obs.keypoints2d, obs.keypoints2d_confidence, names, t)
        terms.append(Term("keypoints2d", "cost", rows, (1.0,), target, c / config.keypoint_sigma ** 2, config.huber, 2,
                          "px"))

    # ---- smoothness ------------------------------------------------------------------------------------------------
    markers = fl.keys("position:") + fl.keys("com:") + fl.keys("foot:")
    mrows = fl.rows(markers)
    ref_markers = ref_hinges = None
    if reference is not None and t >= 3:
        rk = reference.kinematics
        ref_markers = np.concatenate([np.asarray(rk.positions), np.asarray(rk.link_coms),
                                      np.asarray(rk.foot_points)], axis=1).reshape(t, -1)
        ref_hinges = np.stack([np.asarray(reference.joint_rotations[n]) for n in sk.revolute], axis=1) \
            if sk.revolute else np.zeros((t, 0))
        if ref_markers.shape[1] != len(mrows):
            raise ValueError("reference marker layout does not match the stage's")  # pragma: no cover

    def second_difference(a):
        return a[:-2] - 2.0 * a[1:-1] + a[2:]

    if t >= 3:
        w = np.full((t - 2, len(mrows)), fps ** 4 / config.accel_sigma ** 2)
        target = np.zeros_like(w) if ref_markers is None else second_difference(ref_markers)
        terms.append(Term("acceleration", "cost", mrows, (1.0, -2.0, 1.0), target, w, None, 1, "m/s^2"))
        hrows = fl.rows(fl.keys("hinge:"))
        if len(hrows):
            w = np.full((t - 2, len(hrows)), fps ** 4 / config.hinge_accel_sigma ** 2)
            target = np.zeros_like(w) if ref_hinges is None else second_difference(ref_hinges)
            terms.append(Term("hinge_acceleration", "cost", hrows, (1.0, -2.0, 1.0), target, w, None, 1,
                              "rad/s^2"))
    if t >= 4 and config.jerk_sigma > 0:
        w = np.full((t - 3, len(mrows)), fps ** 6 / config.jerk_sigma ** 2)
        terms.append(Term("jerk", "cost", mrows, (-1.0, 3.0, -3.0, 1.0), np.zeros_like(w), w, None, 1, "m/s^3"))

    # ---- hooks: CoM targets and window anchors ------------------------------------------------------------------
    if com_target is not None:
        ct = np.asarray(com_target, float)
        if ct.shape != (t, 3):
            raise ValueError(f"com_target must have shape ({t}, 3), got {ct.shape}")
        bad = ~np.isfinite(ct)
        w = np.where(bad, 0.0, 1.0 / com_sigma ** 2)
        terms.append(Term("com_target", "cost", fl.rows(["body_com"]), (1.0,), np.where(bad, 0.0, ct), w, None, 3, "m"))
    if anchor is not None:
        mask, xa = anchor
        w = np.where(np.asarray(mask, bool)[:, None], 1e4 / np.asarray(vl.scales)[None] ** 2, 0.0)
        terms.append(Term("anchor", "cost", x_rows, (1.0,), np.asarray(xa, float), w, None, 1, "rad|m"))

    # ---- constraints -------------------------------------------------------------------------------------------
    stiff = max(float(np.max(tm.weight)) for tm in terms
                if tm.kind == "cost" and tm.weight.size and tm.name not in ("anchor", "regularization"))
    penalty = _PENALTY_RELATIVE * stiff
    fp_names = [fp.name for fp in sk.foot_points]
    mask = contacts.mask_of(fp_names) if contacts is not None else np.zeros((t, len(fp_names)), bool)
    if config.stance and t >= 2 and mask.any():
        both = mask[1:] & mask[:-1]  # consecutive frames of the same interval
        w = np.repeat(np.where(both, penalty, 0.0), 3, axis=1)
        rows = fl.rows([f"foot:{n}" for n in fp_names])
        terms.append(Term("stance", "equality", rows, (-1.0, 1.0), np.zeros_like(w), w, None, 1, "m"))
    if config.soft_stance_sigma > 0 and contact_likelihood is not None and t >= 2:
        lk = np.asarray(contact_likelihood, float)
        if lk.shape != (t, len(fp_names)):
            raise ValueError(f"contact_likelihood must have shape ({t}, {len(fp_names)}), got {lk.shape}")
        pair = np.minimum(lk[1:], lk[:-1]) * ~(mask[1:] & mask[:-1] if config.stance else np.zeros((t - 1, 1), bool))
        if pair.any():
            from motionfix.conventions import HORIZONTAL_AXES

            axes = list(HORIZONTAL_AXES)
            rows = np.concatenate([fl.rows([f"foot:{n}"])[axes] for n in fp_names])
            w = np.repeat(pair, len(axes), axis=1) * (fps ** 2 / config.soft_stance_sigma ** 2)
            terms.append(Term("soft_stance", "cost", rows, (-1.0, 1.0), np.zeros_like(w), w, None, 1, "m"))
    if config.ground_contact and mask.any():
        edges = [_edge_corner_keys(sk, fp) for fp in sk.foot_points]
        flat = config.flat_contact and all(edges)
        centre = np.full(mask.shape, offset)
        if flat:
            # the contact edge keeps the tilt it has in the (low-pass) reference, its lower corner on the ground:
            # a sole tilted by ``d`` across the edge has its corners at 0 and |d| and the stance point at |d| / 2
            tilt = contact_tilt_of(motion, mask, normal) if contact_tilt is None else np.asarray(contact_tilt, float)
            if tilt.shape != mask.shape:
                raise ValueError(f"contact_tilt must have shape {mask.shape}, got {tilt.shape}")
            corner_rows = fl.rows([k for e in edges for k in e])
            corners = offset + np.stack([np.maximum(tilt, 0.0), np.maximum(-tilt, 0.0)], axis=-1)
            centre = offset + 0.5 * np.abs(tilt)
        rows = fl.rows([f"foot_height:{n}" for n in fp_names])
        w = np.where(mask, penalty, 0.0)
        terms.append(Term("ground_contact", "equality", rows, (1.0,), centre, w, None, 1, "m"))
        if flat:
            w = np.repeat(np.where(mask, penalty, 0.0), 2, axis=1)
            terms.append(Term("flat_contact", "equality", corner_rows, (1.0,), corners.reshape(t, -1), w, None, 1,
                              "m"))
    if config.penetration:
        rows = fl.rows(fl.keys("shape_low:"))
        w = np.full((t, len(rows)), _INEQUALITY_RELATIVE * penalty)
        target = np.full(w.shape, offset + config.penetration_margin)
        terms.append(Term("penetration", "inequality", rows, (1.0,), target, w, None, 1, "m", softness=_SOFTNESS))
    if config.joint_limits:
        lim = [(n, sk.joint(n).limits) for n in sk.revolute if sk.joint(n).limits is not None]
        if lim:
            rows = fl.rows([f"hinge:{n}" for n, _ in lim])
            lo = np.array([l[0] for _, l in lim])
            hi = np.array([l[1] for _, l in lim])
            w = np.full((t, len(rows)), _INEQUALITY_RELATIVE * penalty)
            # the penalty admits violations up to the tolerance: aim that far inside, so that none remains
            margin = config.inequality_tolerance
            terms.append(Term("joint_limits", "inequality", rows, (1.0,), np.repeat(lo[None] + margin, t, 0), w, None,
                              1, "rad", softness=_SOFTNESS))
            terms.append(Term("joint_limits", "inequality", rows, (-1.0,), np.repeat(-hi[None] + margin, t, 0),
                              w.copy(), None, 1, "rad", softness=_SOFTNESS))
    poses = motion.to_array()
    return Problem(stage, poses, pack_globals(normal, obs.camera if camera else None), tuple(terms),
                   config.constraint_tolerance, offset, config.inequality_tolerance)
