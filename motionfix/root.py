"""Root recovery: the root translation of a root-relative estimate, from contacts, the ground and gravity.

3D-keypoint lifters (VideoPose3D, MHFormer, MotionBERT) give joints relative to the pelvis; their readers hold the
root at a constant height (metadata ``"root": "absent"``), and VIBE's weak-perspective root is camera-relative with a
fixed depth (``"root": "camera"``). Cleaning such a motion as if its root were true turns a squat into a tuck jump.
:func:`recover_root` replaces the root translation by the one the pose itself implies; the root orientation and the
joint rotations are kept.

The body's points relative to the root, ``rel = world FK - root position`` (root orientation kept), are all the
evidence there is. Two small problems over the frames (numpy/scipy only):

1. **Height** (a segmentation by dynamic programming over the frames, :func:`_solve_height`): every frame is either
   *supported*, its lowest point (of any link's collision geometry) on the floor ``y = 0``, so the root height is
   ``h_t = -m_t`` with ``m_t`` the lowest point relative to the root; or inside a *flight* from a take-off to a
   landing frame (both supported, both on the feet), during which the CoM follows the parabola through them with
   acceleration ``-g`` and no point goes below the floor. The segmentation of least cost wins: a flight costs a
   prior (:attr:`RootRecoveryConfig.flight_cost`) plus the time integral of its height above the floor hypothesis;
   a supported frame whose CoM would fall faster than gravity (contacts only push) costs the velocity it loses in
   excess of ``g``; a landing that stops the body faster than :attr:`RootRecoveryConfig.max_push` costs its excess
   too; a take-off needs :attr:`RootRecoveryConfig.min_stance` of support after the last landing. So the lowest
   point is on the ground wherever the motion can be supported (a squat stays a squat), and the body leaves it where
   the ground hypothesis would make it fall faster than gravity (legs tucked or hanging after a take-off), as one
   parabolic flight (a jump stays a jump). Flight frames whose lowest point is above
   :attr:`RootRecoveryConfig.flight_height` are reported as flight.

2. **Horizontal** (sparse weighted least squares, iteratively reweighted, :func:`_solve_horizontal`): a point near
   the ground does not slide, ``r_t - r_{t-1} = -(step of the point relative to the root)`` for the planted points
   (foot heel and toe points, and the material point under the other links' lowest points: a rolling back rolls
   without slipping), weighted by how close to the ground the point is in both frames and, robustly (Cauchy), by how
   well it agrees with the others; the root's acceleration is weakly penalised, and in flight the CoM moves at
   constant horizontal velocity. The first frame keeps the input's horizontal position (the gauge).

Contact evidence: where the recovered root still needs the planted points to slide (no foot point or body link
is still on the ground in at least :attr:`RootRecoveryConfig.min_evidence` of the supported frames), the clip has no
usable contact evidence; :func:`recover_root` then leaves the root as it was and says why in
:attr:`RootRecovery.warnings` (and in the motion's metadata), and ``trajopt.clean`` assumes no ground contact. (A
lifter's cyclist passes this test: its lowest pedal foot looks planted for a moment under a root that sways with it;
see ``benchmarks/bench_root_recovery.md``.)

Observed 3D points (a lifter reader's joint positions about its constant root) move with the recovered root.

Units: metres, seconds; y-up (:data:`motionfix.conventions.UP_AXIS`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .arrays import read_only
from .conventions import GRAVITY, UP_AXIS
from .motion import Motion

__all__ = ["RootRecoveryConfig", "RootRecovery", "root_needs_recovery", "constant_root", "recover_root",
           "relative_root", "WEAK_ROOTS"]

#: Values of the metadata key ``"root"`` whose root translation is not evidence (a missing key means ``"world"``).
WEAK_ROOTS: tuple[str, ...] = ("absent", "camera")

_HORIZONTAL = tuple(i for i in range(3) if i != UP_AXIS)


@dataclass(frozen=True)
class RootRecoveryConfig:
    """Settings of :func:`recover_root` (SI units).

    Attributes:
        flight_height: a frame whose lowest point is above the floor by more than this after the height solve is in
            flight, m.
        contact_height: a point this far above the ground (or less) counts fully as planted in the horizontal
            solve; the weight falls linearly to 0 at twice this height, m.
        slide_speed: scale of the robust (Cauchy) weight on a planted point's world speed, m/s: a point sliding
            at this speed under the current root estimate weighs half.
        accel_sigma: scale of the penalty on the root's horizontal acceleration, m/s^2 (weak: the planted points
            decide).
        flight_accel_sigma: scale of the CoM's horizontal acceleration in flight, m/s^2 (strong: ballistic).
        iterations: reweighting passes of the horizontal solve.
        max_flight: the longest flight the height segmentation considers, s (:func:`_solve_height`).
        min_stance: the shortest support between a landing and the next take-off, s (a push takes time).
        flight_cost: the cost of one flight in the height segmentation, m s (its prior against hops).
        gravity_weight: cost of a supported frame per m/s of velocity lost faster than gravity allows, m s / (m/s)
            (between the 0.032 a real jump's hanging legs need and the 0.077 at which 5 mm jitter at 30 fps would
            make hops of a stance).
        max_push: the largest upward CoM acceleration a landing gives, m/s^2 (one that stops the body faster is an
            impact the legs did not absorb: it costs as a fall faster than gravity does; not applied to supported
            frames, whose floor hypothesis has upward kinks where the lowest point passes from one link to another).
        penetration: how far a flight's parabola may pass below the floor hypothesis, m.
        min_evidence: in at least this share of the supported (non-flight) frames some point near the ground must
            be planted with weight >= 0.5 (slide slower than ``slide_speed`` under the recovered root), else the
            clip has no usable contact evidence and the root is left as it was.
        gravity: m/s^2.
    """

    flight_height: float = 0.03
    contact_height: float = 0.04
    slide_speed: float = 0.15
    accel_sigma: float = 10.0
    flight_accel_sigma: float = 0.1
    iterations: int = 8
    max_flight: float = 0.8
    min_stance: float = 0.1
    flight_cost: float = 0.04
    gravity_weight: float = 0.05
    max_push: float = 40.0
    penetration: float = 0.002
    min_evidence: float = 0.5
    gravity: float = float(np.linalg.norm(GRAVITY))

    def __post_init__(self):
        for name in ("flight_height", "contact_height", "slide_speed", "accel_sigma", "flight_accel_sigma",
                     "max_flight", "min_stance", "flight_cost", "gravity_weight", "max_push", "penetration", "gravity"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"RootRecoveryConfig.{name} must be positive and finite, got {v!r}")
        if not 0.0 <= self.min_evidence <= 1.0:
            raise ValueError(f"RootRecoveryConfig.min_evidence must be in [0, 1], got {self.min_evidence!r}")
        if self.iterations < 1:
            raise ValueError(f"RootRecoveryConfig.iterations must be >= 1, got {self.iterations!r}")


@dataclass(frozen=True, eq=False)
class RootRecovery:
    """What :func:`recover_root` found (arrays read-only).

    Attributes:
        applied: whether the root translation was replaced.
        root_position: (T, 3) recovered root position, m (the candidate, also where it was not applied).
        lowest: (T,) height of the lowest point above the floor under the recovered root, m.
        flight: (T,) bool, frames in flight (lowest point above ``flight_height``).
        points: names of the horizontal evidence points (foot points, then ``<link>_lowest``).
        planted: (T, P) weights in [0, 1] of the points as planted in the last horizontal pass.
        evidence: share of supported (non-flight) frames where some planted point is still in the world.
        warnings: what went wrong or was assumed, in words.
    """

    applied: bool
    root_position: np.ndarray
    lowest: np.ndarray
    flight: np.ndarray
    points: tuple[str, ...]
    planted: np.ndarray
    evidence: float
    warnings: tuple[str, ...] = field(default=())

    def __post_init__(self):
        for name in ("root_position", "lowest", "flight", "planted"):
            a = getattr(self, name)
            object.__setattr__(self, name, read_only(a, a.dtype))

    @property
    def flight_share(self) -> float:
        """Share of frames in flight."""
        return float(self.flight.mean()) if self.flight.size else 0.0


#: A root translation within this range on every axis over the whole clip does not move, m.
CONSTANT_ROOT_M = 1e-4
#: ... over at least this many frames ...
CONSTANT_ROOT_MIN_FRAMES = 10
#: ... while some foot point moves farther than this relative to the root, m (a body that does something).
MOVING_BODY_M = 0.05


def constant_root(motion: Motion) -> bool:
    """Whether the motion's root translation never moves while its body does: every axis of the root position within
    :data:`CONSTANT_ROOT_M` over at least :data:`CONSTANT_ROOT_MIN_FRAMES` frames, and some foot point moving more
    than :data:`MOVING_BODY_M` relative to the root. Such a root is a placeholder, not a measurement (video2bvh's BVH
    of VideoPose3D joints, an animation made in place), whatever the file calls it."""
    if motion.n_frames < CONSTANT_ROOT_MIN_FRAMES:
        return False
    root = np.asarray(motion.root_position)
    if np.ptp(root, axis=0).max() > CONSTANT_ROOT_M:
        return False
    feet = np.asarray(motion.kinematics.foot_points) - root[:, None, :]
    return bool(np.ptp(feet, axis=0).max() > MOVING_BODY_M)


def root_needs_recovery(motion: Motion, weak: tuple[str, ...] = WEAK_ROOTS) -> bool:
    """Whether the motion's root translation is not evidence: its metadata ``"root"`` is one of ``weak``
    (``"absent"``: a 3D-keypoint lifter's constant height; ``"camera"``: a camera-relative fixed-depth root), or the
    root never moves while the body does (:func:`constant_root`). A motion without the key is taken for ``"world"``;
    a ``"recovered"`` root is kept."""
    key = str(motion.metadata.get("root", "world"))
    return key in weak or (key != "recovered" and constant_root(motion))


def _relative_points(motion: Motion):
    """(names, rel (T, P, 3) evidence points, lowest (T,) lowest point height, com (T, 3)), relative to the root,
    on_feet (T,) bool: the lowest point is a foot's, and steps (T-1, P, 3): the material points' steps
    (:func:`_material_steps`)."""
    fk = motion.kinematics
    root = motion.root_position[:, None, :]
    sk = motion.skeleton
    feet = set(sk.feet.values())
    names = [fp.name for fp in sk.foot_points]
    links = [sk.index(fp.joint) for fp in sk.foot_points]
    pts = [np.asarray(fk.foot_points)]
    low = np.asarray(fk.lowest_point_positions)  # (T, J, 3), NaN for links without geometry
    others = [j for j in sk.joints if j.shapes and j.name not in feet]
    if others:
        idx = np.array([j.index for j in others])
        pts.append(low[:, idx])
        names += [f"{j.name}_lowest" for j in others]
        links += [j.index for j in others]
    rel = np.concatenate(pts, axis=1) - root
    heights = np.where(np.isnan(low[..., UP_AXIS]), np.inf, low[..., UP_AXIS])
    lowest = heights.min(axis=1) - motion.root_position[:, UP_AXIS]
    foot_idx = np.array([j.index for j in sk.joints if j.name in feet])
    on_feet = heights[:, foot_idx].min(axis=1) <= heights.min(axis=1) + 0.01
    com = np.asarray(fk.com) - motion.root_position
    return tuple(names), rel, lowest, com, on_feet, _material_steps(fk, motion.root_position, rel, np.array(links))


def _material_steps(fk, root: np.ndarray, rel: np.ndarray, links: np.ndarray) -> np.ndarray:
    """(T-1, P, 3) root-relative step t-1 -> t of the *material* point of each evidence point's link that is at
    the point at frame t, m. A foot's heel or toe point is a material point (its step is ``rel_t - rel_{t-1}``);
    a link's lowest point is not: a rolling back's or a pivoting foot's lowest point moves along the link while
    the material point touching the floor stands still (rolling without slipping)."""
    origin = np.asarray(fk.positions)[:, links] - root[:, None, :]  # (T, P, 3)
    rot = np.asarray(fk.rotations)[:, links]  # (T, P, 3, 3) world from link
    local = np.einsum("tpji,tpj->tpi", rot[1:], rel[1:] - origin[1:])  # the point in its link at frame t
    before = origin[:-1] + np.einsum("tpij,tpj->tpi", rot[:-1], local)  # the same material point at t-1
    nan = np.isnan(rel[1:]) | np.isnan(before)
    out = rel[1:] - before
    out[nan] = np.nan
    return out


def _second_difference(n: int):
    import scipy.sparse as sp

    if n < 3:
        return sp.csr_matrix((0, n))
    return sp.diags([np.ones(n - 2), -2.0 * np.ones(n - 2), np.ones(n - 2)], [0, 1, 2], shape=(n - 2, n),
                    format="csr")


def _first_difference(n: int):
    import scipy.sparse as sp

    return sp.diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], shape=(n - 1, n), format="csr")


def _solve_height(lowest: np.ndarray, com_y: np.ndarray, dt: float, config: "RootRecoveryConfig",
                  on_feet: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Root heights (T,) and the ballistic frames (T,) bool of the height segmentation (module docstring).

    Every frame is either supported (its lowest point on the floor: ``h = floor``) or inside a flight between a
    take-off and a landing frame, both supported, during which the CoM follows the parabola through them with
    acceleration ``-g`` (and no point may go below the floor by more than ``penetration``). Dynamic programming
    over the frames picks the segmentation of least cost (m s): a flight costs ``flight_cost`` plus the time
    integral of its lowest point's height above the floor; a supported frame whose CoM would fall faster than
    ``g`` (legs tucked or hanging below a body in the air) costs ``gravity_weight`` times the velocity it loses
    in excess of gravity (m/s: the excess of its downward second difference over ``g dt^2``, divided by ``dt``). So a flight is found where the floor hypothesis violates gravity,
    and as one flight, not a hop on the hanging legs mid-air. A flight takes off and lands on the feet (``on_feet``
    (T,) bool, where given: the lowest point is a foot's; a rolling back's or a hand's lowest point passes from one
    link to another, and the kinks of that floor hypothesis are no take-off)."""
    n = lowest.shape[0]
    floor = -lowest
    ballistic = np.zeros(n, bool)
    if n < 3:
        return floor, ballistic
    g = config.gravity
    z = floor + com_y  # CoM height under the floor hypothesis
    lo, hi = -g * dt * dt, config.max_push * dt * dt  # the second difference a supported CoM can have, m

    def excess(d2z, impact=False):  # the velocity lost faster than gravity allows (or, landing, stopped), m/s
        out = np.maximum(0.0, lo - d2z)
        return (out + np.maximum(0.0, d2z - hi)) / dt if impact else out / dt

    stance_cost = np.zeros(n)
    stance_cost[1:-1] = config.gravity_weight * excess(z[2:] - 2.0 * z[1:-1] + z[:-2])
    longest = max(2, int(round(config.max_flight / dt)))
    min_stance = max(1, int(round(config.min_stance / dt)))
    cost = np.full(n, np.inf)
    prev = np.full(n, -1)
    run = np.zeros(n, int)  # supported frames since the last landing (on the best path to each frame)
    cost[0] = 0.0
    run[0] = min_stance  # the clip may start with a take-off
    for t in range(1, n):
        best, arg = cost[t - 1] + stance_cost[t - 1], t - 1
        a = np.arange(max(0, t - longest), t - 1)
        a = a[run[a] >= min_stance]  # a take-off needs a push: no bounce off a single frame
        if on_feet is not None and not on_feet[t]:
            a = a[:0]
        elif on_feet is not None:
            a = a[on_feet[a]]
        for a0 in a[np.isfinite(cost[a])]:
            k = np.arange(a0 + 1, t)
            frac = (k - a0) / (t - a0)
            para = z[a0] + frac * (z[t] - z[a0]) + 0.5 * g * (k - a0) * (t - k) * dt * dt
            above = (para - com_y[k]) - floor[k]
            if above.min() < -config.penetration:
                continue
            c = cost[a0] + config.flight_cost + np.maximum(above, 0.0).sum() * dt
            if a0 >= 1:  # the take-off's push
                c += config.gravity_weight * excess(para[0] - 2.0 * z[a0] + z[a0 - 1])
            if t <= n - 2:  # the landing's impact: a supported frame after it is charged from there on
                c += config.gravity_weight * excess(z[t + 1] - 2.0 * z[t] + para[-1], True) - stance_cost[t]
            if c < best:
                best, arg = c, a0
        cost[t], prev[t] = best, arg
        run[t] = run[t - 1] + 1 if arg == t - 1 else 1
    h = floor.copy()
    t = n - 1
    while t > 0:
        a0 = prev[t]
        if a0 < t - 1:
            k = np.arange(a0 + 1, t)
            frac = (k - a0) / (t - a0)
            para = z[a0] + frac * (z[t] - z[a0]) + 0.5 * g * (k - a0) * (t - k) * dt * dt
            h[k] = np.maximum(para - com_y[k], floor[k])
            ballistic[k] = True
        t = a0
    return h, ballistic


def _solve_horizontal(rel: np.ndarray, steps: np.ndarray, heights: np.ndarray, flight: np.ndarray, com: np.ndarray,
                      start: np.ndarray,
                      dt: float, config: RootRecoveryConfig) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal root positions (T, 2) and the last planted weights (T, P) (module docstring).

    Args:
        rel: (T, P, 2) horizontal evidence points relative to the root, m.
        steps: (T-1, P, 2) their material points' steps relative to the root (:func:`_material_steps`), m.
        heights: (T, P) their world heights under the recovered root heights, m (NaN: no geometry).
        flight: (T,) bool flight frames.
        com: (T, 2) horizontal CoM relative to the root, m.
        start: (2,) the first frame's horizontal root position, m.
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    n, p = rel.shape[:2]
    if n < 2:
        return np.repeat(start[None], n, 0), np.zeros((n, p))
    h = np.nan_to_num(heights, nan=np.inf)
    near = np.clip(2.0 - h / config.contact_height, 0.0, 1.0)  # 1 up to contact_height, 0 at twice it
    near[flight] = 0.0
    base = np.minimum(near[1:], near[:-1])  # (T-1, P): planted over the step t-1 -> t
    drel = np.nan_to_num(steps)  # (T-1, P, 2), the material points' steps relative to the root, m
    d1 = _first_difference(n)
    d2 = _second_difference(n)
    # the root's step v_t = r_t - r_{t-1}; weighted mean of -drel over planted points, plus smoothness
    w = base.copy()
    acc_w = (dt * dt * config.accel_sigma) ** -2
    fl = flight[1:-1] if n >= 3 else np.zeros(0, bool)
    fl_w = np.where(fl, (dt * dt * config.flight_accel_sigma) ** -2, acc_w)
    rhs_flight = -(d2 @ com) if n >= 3 else np.zeros((0, 2))  # D2 r = -D2 com in flight (ballistic horizontally)
    rhs_flight[~fl] = 0.0
    gauge = sp.csr_matrix(([1.0], ([0], [0])), shape=(1, n))
    step_w = (dt * config.slide_speed) ** -2
    r = np.repeat(start[None], n, 0)
    for _ in range(config.iterations):
        wt = w.sum(axis=1)  # (T-1,)
        target = -np.einsum("tp,tpk->tk", w, drel) / np.maximum(wt, 1e-12)[:, None]
        a = (d1.T @ sp.diags(step_w * wt) @ d1 + d2.T @ sp.diags(fl_w) @ d2 + gauge.T @ gauge).tocsc()
        b = d1.T @ (step_w * wt[:, None] * target) + d2.T @ (fl_w[:, None] * rhs_flight) + gauge.T @ start[None]
        r = np.asarray(spsolve(a, b)).reshape(n, 2)
        v = d1 @ r
        slide = np.linalg.norm(v[:, None, :] + drel, axis=-1) / dt  # (T-1, P) world speed of each point, m/s
        w = base / (1.0 + (slide / config.slide_speed) ** 2)
    planted = np.zeros((n, p))
    planted[1:] = w
    planted[0] = w[0]
    return r, planted


def recover_root(motion: Motion, config: RootRecoveryConfig = RootRecoveryConfig()) -> tuple[Motion, RootRecovery]:
    """The motion with its root translation recovered from contacts, the ground and gravity (module docstring).

    Returns ``(motion, info)``; where the clip holds no usable contact evidence, ``motion`` is the input with a
    warning in its metadata and ``info.applied`` is False. The recovered motion's metadata ``"root"`` is
    ``"recovered"`` and ``"root_recovery"`` summarises ``info``.
    """
    n = motion.n_frames
    dt = motion.dt
    names, rel, lowest, com, on_feet, steps = _relative_points(motion)
    warnings: list[str] = []
    h, ballistic = _solve_height(lowest, com[:, UP_AXIS], dt, config, on_feet)
    above = h + lowest
    flight = ballistic & (above > config.flight_height)
    heights = h[:, None] + rel[..., UP_AXIS]
    hor = list(_HORIZONTAL)
    r_h, planted = _solve_horizontal(rel[..., hor], steps[..., hor], heights, ballistic, com[:, hor],
                                     np.asarray(motion.root_position[0, hor]), dt, config)
    root = np.empty((n, 3))
    root[:, hor] = r_h
    root[:, UP_AXIS] = h
    # evidence: under the recovered root, is some near-ground point still in the world in the supported frames?
    supported = ~flight
    evidence = float((planted.max(axis=1)[supported] >= 0.5).mean()) if supported.any() else 0.0
    if n >= 3 and evidence < config.min_evidence:
        msg = (f"root recovery: no usable contact evidence (in only {100 * evidence:.0f} % of the supported frames "
               f"is a point near the ground still in the world (slower than {config.slide_speed:g} m/s) under the "
               "best smooth root path: the body is not standing on anything, e.g. swimming or cycling); the root was left as it "
               "was and no ground contact should be assumed")
        warnings.append(msg)
        info = RootRecovery(False, root, above, flight, names, planted, evidence, tuple(warnings))
        meta = motion.metadata_dict()
        meta.setdefault("warnings", []).append(msg)
        meta["root_recovery"] = {"applied": False, "evidence": evidence}
        return motion.replace(metadata=meta), info
    info = RootRecovery(True, root, above, flight, names, planted, evidence, tuple(warnings))
    meta = motion.metadata_dict()
    meta.setdefault("assumptions", []).append(
        f"root translation recovered from contacts, the ground (y = 0) and gravity (motionfix.root): "
        f"{100 * info.flight_share:.0f} % of the frames in flight, contact evidence in {100 * evidence:.0f} % of "
        "the supported frames")
    meta["root_recovery"] = {"applied": True, "evidence": evidence, "flight_share": info.flight_share,
                             "previous_root": str(motion.metadata.get("root", "world"))}
    meta["root"] = "recovered"
    return motion.replace(root_position=root, metadata=meta, observations=_moved_observations(motion, root)), info


def _moved_observations(motion: Motion, root: np.ndarray):
    """The motion's observations with its observed 3D points moved with the root (they were placed about the old,
    untrustworthy root, e.g. by a lifter's reader; left where they are, their fidelity term would pull the root
    back there). 2D keypoints are kept: they were seen through a camera, not placed about the root."""
    from .motion import Observations

    obs = motion.observations
    if not obs.points3d:
        return obs
    shift = root - np.asarray(motion.root_position)
    return Observations({k: np.asarray(v) + shift for k, v in obs.points3d.items()}, dict(obs.points3d_confidence),
                        dict(obs.keypoints2d), dict(obs.keypoints2d_confidence), obs.camera)


def relative_root(motion: Motion, height: float | None = None) -> Motion:
    """``motion`` made root-relative as a 3D-keypoint lifter gives it: the root translation replaced by a constant
    (the first frame's horizontal position, ``height`` or the mean root height), metadata ``"root": "absent"``.
    For tests and benchmarks."""
    rp = np.asarray(motion.root_position, float)
    const = rp[0].copy()
    const[UP_AXIS] = float(rp[:, UP_AXIS].mean()) if height is None else float(height)
    meta = motion.metadata_dict()
    meta["root"] = "absent"
    return motion.replace(root_position=np.repeat(const[None], motion.n_frames, 0), metadata=meta)



