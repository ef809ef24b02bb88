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
  the ground, m, inequality), ``joint_limits_lower`` / ``joint_limits_upper`` (hinge angle minus its lower limit /
  upper limit minus hinge angle, rad, inequality).

Terms are made with :func:`cost`, :func:`equality` and :func:`inequality` (or :class:`Term` by keyword); their rows
are chosen through :meth:`trajopt.symbolic.FeatureLayout.rows_of` by :class:`~trajopt.symbolic.Feature` kind.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import numpy as np

from motionfix.motion import Motion

# CleanConfig (trajopt.config, the type of build_problem's config) is not imported: trajopt.config imports
# trajopt.solver for its nested solver options, and trajopt.solver imports this module
from .symbolic import Feature, Stage, evaluate_stages, pack_globals, shape_point, stage_function

__all__ = ["Term", "Problem", "cost", "equality", "inequality", "build_problem", "contact_tilt_of", "ground_plane",
           "JOINT_LIMITS_LOWER", "JOINT_LIMITS_UPPER", "INEQUALITY_SOFTNESS"]

TermKind = Literal["cost", "equality", "inequality"]

#: constraint penalty weights (1/unit^2) the augmented Lagrangian starts from, relative to the stiffest cost weight
_PENALTY_RELATIVE = 300.0
#: inequality penalty weights relative to the equality penalty (no multipliers: their stiffness alone keeps them)
_INEQUALITY_RELATIVE = 10.0
#: width of the quadratic start of an inequality's smoothed hinge, in the residual's unit (m or rad): a sharp hinge
#: costs rejected steps as shapes enter and leave the active set
INEQUALITY_SOFTNESS = 1e-3
#: anchor weights relative to 1 / scale^2 of each variable: pinned frames barely move
_ANCHOR_RELATIVE = 1e4
#: names of the two sides of the joint limits: ``angle - lower >= 0`` and ``upper - angle >= 0``
JOINT_LIMITS_LOWER = "joint_limits_lower"
JOINT_LIMITS_UPPER = "joint_limits_upper"
#: cost terms left out of the stiffest-cost reference of the constraint penalties (they are not data terms)
_NOT_STIFFNESS_REFERENCE = ("anchor", "regularization")


@dataclass(frozen=True, eq=False, kw_only=True)
class Term:
    """One named residual block over feature rows (construct by keyword, or with :func:`cost`, :func:`equality`,
    :func:`inequality`).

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

    Raises:
        ValueError: ``target`` and ``weight`` are not both (T', k) for the k rows, or k is not a multiple of
            ``group``.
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
    softness: float = INEQUALITY_SOFTNESS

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


def _term(kind: TermKind, name: str, rows, weight, target, stencil, **extra) -> Term:
    weight = np.asarray(weight, float)
    target = np.zeros_like(weight) if target is None else np.asarray(target, float)
    return Term(name=name, kind=kind, rows=rows, stencil=tuple(stencil), target=target, weight=weight, **extra)


def cost(name: str, rows, weight, *, target=None, stencil=(1.0,), huber: float | None = None, group: int = 1,
         unit: str = "") -> Term:
    """A cost term ``sum weight * residual^2`` (robust beyond ``huber`` per ``group`` of rows); ``target`` defaults to
    zeros of ``weight``'s shape. See :class:`Term` for the arguments' shapes and units."""
    return _term("cost", name, rows, weight, target, stencil, huber=huber, group=group, unit=unit)


def equality(name: str, rows, weight, *, target=None, stencil=(1.0,), unit: str = "") -> Term:
    """An equality constraint ``residual = 0`` where ``weight > 0`` (``weight``: the initial penalty, 1/unit^2);
    ``target`` defaults to zeros."""
    return _term("equality", name, rows, weight, target, stencil, unit=unit)


def inequality(name: str, rows, weight, *, target=None, stencil=(1.0,), unit: str = "",
               softness: float = INEQUALITY_SOFTNESS) -> Term:
    """An inequality constraint ``residual >= 0`` where ``weight > 0``, kept by the stiff smoothed-hinge penalty
    ``weight * s(residual)^2`` of width ``softness``; ``target`` defaults to zeros."""
    return _term("inequality", name, rows, weight, target, stencil, unit=unit, softness=softness)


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
        """T."""
        return self.poses.shape[0]

    @property
    def variables(self):
        """The stage's :class:`~trajopt.symbolic.VariableLayout`."""
        return self.stage.variables

    @property
    def features(self):
        """The stage's :class:`~trajopt.symbolic.FeatureLayout`."""
        return self.stage.features

    @property
    def bandwidth(self) -> int:
        """Frames coupled by the longest stencil (K)."""
        return max((len(t.stencil) for t in self.terms), default=1)

    def term(self, name: str) -> Term:
        """The first term called ``name``; ``KeyError`` listing the terms if there is none."""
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


def _edge_corners(skeleton, foot_point) -> list[str]:
    """:attr:`Feature.SHAPE_LOW` item names of the two bottom corners of a foot box along the edge through
    ``foot_point`` (its heel or toe edge), ``[]`` if the foot has no box."""
    from .symbolic import _support_candidates

    joint = skeleton.joint(foot_point.joint)
    for k, shape in enumerate(joint.shapes):
        if shape.kind != "box":
            continue
        corners = np.array([p for p, _ in _support_candidates(shape)])
        dist = np.linalg.norm(corners - np.asarray(foot_point.offset, float), axis=1)
        nearest = np.argsort(dist)[:2]
        return [shape_point(joint.name, k, int(i)) for i in sorted(nearest)]
    return []


def contact_tilt_of(motion: Motion, mask: np.ndarray, normal=(0.0, 1.0, 0.0)) -> np.ndarray:
    """(T, P) sideways tilt of each foot point's sole edge (height of its first edge corner above its second along
    the ground normal, m), held constant over each contact episode of its foot (the frames where any of the foot's
    points is in contact, ``mask`` (T, P) over ``skeleton.foot_points``): the median over the episode of the foot's
    mean edge tilt. A stance point is locked in place for its whole interval, so its height, half the tilt, must not
    vary; computed once for a whole clip, so that windows agree."""
    from motionfix.contacts import true_runs

    sk = motion.skeleton
    edges = [_edge_corners(sk, fp) for fp in sk.foot_points]
    t = motion.n_frames
    if not all(edges):
        return np.zeros((t, len(edges)))
    stage = stage_function(sk)
    rows = stage.features.rows_of(Feature.SHAPE_LOW, [k for e in edges for k in e])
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

    Returns:
        The :class:`Problem`: its terms in the order data fidelity, observations, smoothness, hooks, constraints
        (the module docstring lists them); the constraints' initial penalties are ``_PENALTY_RELATIVE`` times the
        stiffest data cost weight.

    Raises:
        ValueError: ``com_target``, ``contact_likelihood`` or ``contact_tilt`` has the wrong shape.
        KeyError: an observed 3D point names no joint or foot point.
    """
    obs = motion.observations
    camera = bool(obs.keypoints2d) and obs.camera is not None
    stage = stage_function(motion.skeleton, camera=camera)
    normal, offset = ground_plane(ground)
    terms = _fidelity_terms(motion, config, stage, joint_confidence)
    terms += _observation_terms(motion, config, stage, camera)
    terms += _smoothness_terms(motion, config, stage, reference)
    terms += _hook_terms(motion, stage, com_target, com_sigma, anchor)
    stiff = max(float(np.max(tm.weight)) for tm in terms
                if tm.kind == "cost" and tm.weight.size and tm.name not in _NOT_STIFFNESS_REFERENCE)
    penalty = _PENALTY_RELATIVE * stiff
    fp_names = [fp.name for fp in motion.skeleton.foot_points]
    mask = contacts.mask_of(fp_names) if contacts is not None else np.zeros((motion.n_frames, len(fp_names)), bool)
    terms += _contact_terms(motion, config, stage, mask, penalty, contact_likelihood, contact_tilt, normal, offset)
    terms += _inequality_terms(motion, config, stage, penalty, offset)
    poses = motion.to_array()
    return Problem(stage, poses, pack_globals(normal, obs.camera if camera else None), tuple(terms),
                   config.constraint_tolerance, offset, config.inequality_tolerance)


def _fidelity_terms(motion: Motion, config: CleanConfig, stage: Stage, joint_confidence) -> list[Term]:
    """``rotation_fidelity``, ``hinge_fidelity``, ``translation_fidelity`` and ``regularization``."""
    vl, fl, sk = stage.variables, stage.features, motion.skeleton
    t = motion.n_frames
    conf = np.asarray(motion.confidence, float)
    x_rows = fl.rows_of(Feature.VARIABLES)
    terms = []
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
    terms.append(cost("rotation_fidelity", rows, w, huber=config.huber, group=3, unit="rad"))
    if sk.revolute:
        rows = np.concatenate([x_rows[vl.slices[n]] for n in sk.revolute])
        w = _per_frame(conf, len(rows)) / config.rotation_sigma ** 2 * joint_weights(sk.revolute, 1)
        terms.append(cost("hinge_fidelity", rows, w, huber=config.huber, unit="rad"))
    rows = x_rows[vl.slices["root_translation"]]
    w = _per_frame(conf, 3) / config.translation_sigma ** 2
    terms.append(cost("translation_fidelity", rows, w, huber=config.huber, group=3, unit="m"))
    if config.regularization > 0:
        w = np.repeat((config.regularization / np.asarray(vl.scales) ** 2)[None], t, axis=0)
        terms.append(cost("regularization", x_rows, w, unit="rad|m"))
    return terms


def _observation_terms(motion: Motion, config: CleanConfig, stage: Stage, camera: bool) -> list[Term]:
    """``points3d`` (observed 3D joint or foot point positions) and, with a camera, ``keypoints2d``."""
    obs, fl, sk = motion.observations, stage.features, motion.skeleton
    t = motion.n_frames
    foot_names = {fp.name for fp in sk.foot_points}
    terms = []

    def point_rows(name: str) -> np.ndarray:
        if name in foot_names:
            return fl.rows_of(Feature.FOOT, [name])
        sk.index(name)  # a joint, or KeyError naming the joints
        return fl.rows_of(Feature.POSITION, [name])

    if obs.points3d:
        names = sorted(obs.points3d)
        rows = np.concatenate([point_rows(n) for n in names])
        target, c = _observed_targets(obs.points3d, obs.points3d_confidence, names, t)
        terms.append(cost("points3d", rows, c / config.point_sigma ** 2, target=target, huber=config.huber, group=3,
                          unit="m"))
    if camera:
        names = sorted(obs.keypoints2d)
        rows = fl.rows_of(Feature.UV, names)
        target, c = _observed_targets(obs.keypoints2d, obs.keypoints2d_confidence, names, t)
        terms.append(cost("keypoints2d", rows, c / config.keypoint_sigma ** 2, target=target, huber=config.huber,
                          group=2, unit="px"))
    return terms


def _second_difference(a: np.ndarray) -> np.ndarray:
    return a[:-2] - 2.0 * a[1:-1] + a[2:]


def _smoothness_terms(motion: Motion, config: CleanConfig, stage: Stage, reference: Motion | None) -> list[Term]:
    """``acceleration`` and ``hinge_acceleration`` (relative to ``reference``'s where one is given) and ``jerk``."""
    fl, sk = stage.features, motion.skeleton
    t, fps = motion.n_frames, motion.fps
    mrows = np.concatenate([fl.rows_of(Feature.POSITION), fl.rows_of(Feature.LINK_COM), fl.rows_of(Feature.FOOT)])
    ref_markers = ref_hinges = None
    if reference is not None and t >= 3:
        rk = reference.kinematics
        ref_markers = np.concatenate([np.asarray(rk.positions), np.asarray(rk.link_coms),
                                      np.asarray(rk.foot_points)], axis=1).reshape(t, -1)
        ref_hinges = np.stack([np.asarray(reference.joint_rotations[n]) for n in sk.revolute], axis=1) \
            if sk.revolute else np.zeros((t, 0))
        if ref_markers.shape[1] != len(mrows):
            raise ValueError("reference marker layout does not match the stage's")  # pragma: no cover
    terms = []
    if t >= 3:
        w = np.full((t - 2, len(mrows)), fps ** 4 / config.accel_sigma ** 2)
        target = None if ref_markers is None else _second_difference(ref_markers)
        terms.append(cost("acceleration", mrows, w, target=target, stencil=(1.0, -2.0, 1.0), unit="m/s^2"))
        hrows = fl.rows_of(Feature.HINGE)
        if len(hrows):
            w = np.full((t - 2, len(hrows)), fps ** 4 / config.hinge_accel_sigma ** 2)
            target = None if ref_hinges is None else _second_difference(ref_hinges)
            terms.append(cost("hinge_acceleration", hrows, w, target=target, stencil=(1.0, -2.0, 1.0),
                              unit="rad/s^2"))
    if t >= 4 and config.jerk_sigma > 0:
        w = np.full((t - 3, len(mrows)), fps ** 6 / config.jerk_sigma ** 2)
        terms.append(cost("jerk", mrows, w, stencil=(-1.0, 3.0, -3.0, 1.0), unit="m/s^3"))
    return terms


def _hook_terms(motion: Motion, stage: Stage, com_target, com_sigma: float, anchor) -> list[Term]:
    """``com_target`` (the dynamics stage's hook) and ``anchor`` (frames pinned by a previous window)."""
    vl, fl = stage.variables, stage.features
    t = motion.n_frames
    terms = []
    if com_target is not None:
        ct = np.asarray(com_target, float)
        if ct.shape != (t, 3):
            raise ValueError(f"com_target must have shape ({t}, 3), got {ct.shape}")
        bad = ~np.isfinite(ct)
        w = np.where(bad, 0.0, 1.0 / com_sigma ** 2)
        terms.append(cost("com_target", fl.rows_of(Feature.BODY_COM), w, target=np.where(bad, 0.0, ct), group=3,
                          unit="m"))
    if anchor is not None:
        mask, xa = anchor
        w = np.where(np.asarray(mask, bool)[:, None], _ANCHOR_RELATIVE / np.asarray(vl.scales)[None] ** 2, 0.0)
        terms.append(cost("anchor", fl.rows_of(Feature.VARIABLES), w, target=np.asarray(xa, float), unit="rad|m"))
    return terms


def _contact_terms(motion: Motion, config: CleanConfig, stage: Stage, mask: np.ndarray, penalty: float,
                   contact_likelihood, contact_tilt, normal, offset: float) -> list[Term]:
    """``stance``, ``soft_stance`` (a cost), ``ground_contact`` and ``flat_contact`` for the contact ``mask`` (T, P)
    over the foot points; ``penalty``: the equalities' initial weight, 1/m^2."""
    fl, sk = stage.features, motion.skeleton
    t, fps = motion.n_frames, motion.fps
    fp_names = [fp.name for fp in sk.foot_points]
    terms = []
    if config.stance and t >= 2 and mask.any():
        both = mask[1:] & mask[:-1]  # consecutive frames of the same interval
        w = np.repeat(np.where(both, penalty, 0.0), 3, axis=1)
        terms.append(equality("stance", fl.rows_of(Feature.FOOT, fp_names), w, stencil=(-1.0, 1.0), unit="m"))
    if config.soft_stance_sigma > 0 and contact_likelihood is not None and t >= 2:
        lk = np.asarray(contact_likelihood, float)
        if lk.shape != (t, len(fp_names)):
            raise ValueError(f"contact_likelihood must have shape ({t}, {len(fp_names)}), got {lk.shape}")
        pair = np.minimum(lk[1:], lk[:-1]) * ~(mask[1:] & mask[:-1] if config.stance else np.zeros((t - 1, 1), bool))
        if pair.any():
            from motionfix.conventions import HORIZONTAL_AXES

            axes = list(HORIZONTAL_AXES)
            rows = np.concatenate([fl.rows_of(Feature.FOOT, [n])[axes] for n in fp_names])
            w = np.repeat(pair, len(axes), axis=1) * (fps ** 2 / config.soft_stance_sigma ** 2)
            terms.append(cost("soft_stance", rows, w, stencil=(-1.0, 1.0), unit="m"))
    if config.ground_contact and mask.any():
        edges = [_edge_corners(sk, fp) for fp in sk.foot_points]
        flat = config.flat_contact and all(edges)
        centre = np.full(mask.shape, offset)
        if flat:
            # the contact edge keeps the tilt it has in the (low-pass) reference, its lower corner on the ground:
            # a sole tilted by ``d`` across the edge has its corners at 0 and |d| and the stance point at |d| / 2
            tilt = contact_tilt_of(motion, mask, normal) if contact_tilt is None else np.asarray(contact_tilt, float)
            if tilt.shape != mask.shape:
                raise ValueError(f"contact_tilt must have shape {mask.shape}, got {tilt.shape}")
            corner_rows = fl.rows_of(Feature.SHAPE_LOW, [k for e in edges for k in e])
            corners = offset + np.stack([np.maximum(tilt, 0.0), np.maximum(-tilt, 0.0)], axis=-1)
            centre = offset + 0.5 * np.abs(tilt)
        rows = fl.rows_of(Feature.FOOT_HEIGHT, fp_names)
        w = np.where(mask, penalty, 0.0)
        terms.append(equality("ground_contact", rows, w, target=centre, unit="m"))
        if flat:
            w = np.repeat(np.where(mask, penalty, 0.0), 2, axis=1)
            terms.append(equality("flat_contact", corner_rows, w, target=corners.reshape(t, -1), unit="m"))
    return terms


def _inequality_terms(motion: Motion, config: CleanConfig, stage: Stage, penalty: float, offset: float
                      ) -> list[Term]:
    """``penetration`` and the two sides of the joint limits, at ``_INEQUALITY_RELATIVE`` times ``penalty``."""
    fl, sk = stage.features, motion.skeleton
    t = motion.n_frames
    terms = []
    if config.penetration:
        rows = fl.rows_of(Feature.SHAPE_LOW)
        w = np.full((t, len(rows)), _INEQUALITY_RELATIVE * penalty)
        target = np.full(w.shape, offset + config.penetration_margin)
        terms.append(inequality("penetration", rows, w, target=target, unit="m"))
    if config.joint_limits:
        lim = [(n, sk.joint(n).limits) for n in sk.revolute if sk.joint(n).limits is not None]
        if lim:
            rows = fl.rows_of(Feature.HINGE, [n for n, _ in lim])
            lo = np.array([l[0] for _, l in lim])
            hi = np.array([l[1] for _, l in lim])
            w = np.full((t, len(rows)), _INEQUALITY_RELATIVE * penalty)
            # the penalty admits violations up to the tolerance: aim that far inside, so that none remains
            margin = config.inequality_tolerance
            terms.append(inequality(JOINT_LIMITS_LOWER, rows, w, target=np.repeat(lo[None] + margin, t, 0),
                                    unit="rad"))
            terms.append(inequality(JOINT_LIMITS_UPPER, rows, w.copy(), target=np.repeat(-hi[None] + margin, t, 0),
                                    stencil=(-1.0,), unit="rad"))
    return terms
