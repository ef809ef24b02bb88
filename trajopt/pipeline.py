"""The pipeline: the kinematic stage (:mod:`trajopt.kinematic`), then the dynamics stage (:mod:`trajopt.dynamics`)
on its result, behind the checks that keep the kinematic guarantees.

Both stages sit below this module and import neither it nor each other; :func:`clean` is ``trajopt.clean``.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Literal

import numpy as np

from motionfix.motion import Motion

from .config import CleanConfig
from .dynamics import (DynamicsConfig, DynamicsResult, ballistic_within_limits, keep_quality, penetration, rescore,
                       solve_dynamics)
from .kinematic import solve_kinematic
from .result import CleanResult
from .solver import SolverOptions

__all__ = ["clean", "apply_to_clean", "ik_violation"]


def clean(motion: Motion, config: CleanConfig = CleanConfig(), contacts=None, ground=None, *,
          com_target: np.ndarray | None = None, com_sigma: float = 0.01,
          options: SolverOptions | None = None) -> CleanResult:
    """Clean ``motion``: smooth, foot-locked, on and above the ground, within joint limits, close to the input, and
    (with ``config.dynamics``) consistent with centroidal dynamics.

    Args:
        motion: the input (never modified).
        config: :class:`CleanConfig` (its ``dynamics_options`` configure the dynamics stage, its ``solver`` the
            kinematic solver).
        contacts: a :class:`~motionfix.contacts.ContactSchedule` (default: detected).
        ground: a :class:`~motionfix.ground.Ground` (default: ``config.terrain``, ``config.ground_height`` or
            estimated).
        com_target: optional (T, 3) whole-body CoM targets of the kinematic stage, m, weighted by ``com_sigma`` (m).
        options: solver settings overriding ``config.solver``.

    Returns:
        :class:`CleanResult`; check ``status`` (the kinematic solve's: a non-converged result must not be used
        silently). The dynamics stage runs only after a converged kinematic solve and reports in ``dynamics``.

    Raises:
        TypeError: ``motion`` is not a :class:`Motion`.
        ValueError: a motion with zero confidence in every frame, contradictory contact overrides, or a contact
            schedule / CoM target of the wrong length.
    """
    result = solve_kinematic(motion, config, contacts, ground, com_target=com_target, com_sigma=com_sigma,
                             options=options)
    if config.dynamics and result.status == "converged":
        result = apply_to_clean(result)
    return result


def ik_violation(motion: Motion, result: CleanResult) -> str:
    """Why the IK re-fit ``motion`` fails a kinematic guarantee of the kinematic result ``result`` (``""`` if it
    keeps them all): penetration within the kinematic stage's ``inequality_tolerance``, joint limits no worse than
    the kinematic result's (or within that tolerance), and every stance interval's foot point as still as in the
    kinematic result (0.1 mm slack)."""
    from motionfix.metrics import joint_limit_violations

    tol = float(result.config.inequality_tolerance)
    depth = penetration(motion, result.ground)
    if depth > tol:
        return f"the IK re-fit puts the body {depth * 1000:.2f} mm into the ground"
    before = joint_limit_violations(result.motion).max_excess_rad
    for name, excess in joint_limit_violations(motion).max_excess_rad.items():
        if excess > max(tol, before.get(name, 0.0) + 1e-6):
            return f"the IK re-fit takes joint {name} {excess:.4f} rad beyond its limits"
    feet = np.asarray(motion.kinematics.foot_points)
    feet_kin = np.asarray(result.motion.kinematics.foot_points)
    for k, name in enumerate(result.contacts.points):
        for a, b in result.contacts.intervals(name):
            moved = float(np.ptp(feet[a:b, k], axis=0).max())
            if moved > float(np.ptp(feet_kin[a:b, k], axis=0).max()) + 1e-4:
                return f"the IK re-fit lets stance point {name} slide {moved * 1000:.2f} mm in frames {a}-{b}"
    return ""


def apply_to_clean(result: CleanResult, config: DynamicsConfig | None = None, *,
                   refit: Literal["auto", "kinematic", "ik"] = "auto", com_sigma: float = 0.001) -> CleanResult:
    """The kinematic :class:`CleanResult` with the dynamics stage run on its motion.

    Args:
        result: a converged kinematic result (:func:`trajopt.kinematic.solve_kinematic`).
        config: the stage's settings (default: ``result.config.dynamics_options``).
        refit: ``"auto"`` (default) keeps the stage's IK re-fit where it provably keeps the kinematic guarantees
            (:func:`ik_violation`, checked inside the quality gate, which scales a correction that breaks one down,
            and again on the final motion) and the kinematic result otherwise (its flight made ballistic where that
            keeps them), with a warning saying why. ``"kinematic"`` passes the IK re-fit through the kinematic stage
            again with the stage's CoM as its CoM target (weighted by ``com_sigma``, m), so stance locking, ground
            contact, penetration and joint limits hold exactly as after the kinematic stage; its result must pass
            the quality gate (:func:`keep_quality`) against the kinematic result and lower the residual, or the IK
            re-fit (where it does not penetrate) or the kinematic result is kept. ``"ik"`` keeps the IK re-fit
            unchecked.

    Returns:
        ``result`` with ``motion`` the stage's motion (``metadata["dynamics"]`` holds
        :meth:`DynamicsResult.summary`), ``dynamics`` the :class:`DynamicsResult`, the stage's time added to
        ``stats.seconds``, and a warning where the stage did not converge. ``status`` stays the kinematic solve's:
        the stage always returns a usable motion and says what it achieved in ``dynamics.status``.

    Raises:
        ValueError: an unknown ``refit``.
    """
    if refit not in ("auto", "kinematic", "ik"):
        raise ValueError(f"refit must be 'auto', 'kinematic' or 'ik', got {refit!r}")
    cfg = config if config is not None else result.config.dynamics_options
    check = (lambda m: ik_violation(m, result)) if refit == "auto" else None
    dyn = solve_dynamics(result.motion, result.contacts, result.ground, cfg, check=check)
    if dyn.status == "skipped":
        return dataclasses.replace(result, dynamics=dyn, warnings=tuple(result.warnings) + dyn.warnings)
    if refit == "auto" and dyn.motion is not result.motion:
        dyn = _checked(result, dyn, cfg)
    if refit == "kinematic" and dyn.motion is not result.motion and dyn.status in ("converged", "infeasible"):
        dyn = _kinematic_refit(result, dyn, cfg, com_sigma)
    return _with_dynamics(result, dyn)


def _checked(result: CleanResult, dyn: DynamicsResult, cfg: DynamicsConfig) -> DynamicsResult:
    """``dyn`` where its motion keeps the kinematic guarantees (:func:`ik_violation`); else ``dyn`` rescored on the
    kinematic result (its flight made ballistic where that keeps them too), with a warning saying why."""
    why = ik_violation(dyn.motion, result)
    if not why:
        return dyn
    kept, what = result.motion, "the kinematic result is kept"
    if dyn.ballistic is not None:  # its flight made ballistic still keeps every guarantee (checked anyway)
        moved, _ = ballistic_within_limits(result.motion, dyn.ballistic, result.ground, cfg)
        if moved is not result.motion and not ik_violation(moved, result):
            kept, what = moved, "the kinematic result is kept, its flight made ballistic"
    return dataclasses.replace(rescore(dyn, kept, result.ground, cfg), warnings=dyn.warnings + (f"{why}: {what}",))


def _kinematic_refit(result: CleanResult, dyn: DynamicsResult, cfg: DynamicsConfig,
                     com_sigma: float) -> DynamicsResult:
    """The ``refit="kinematic"`` path of :func:`apply_to_clean`: the kinematic stage again from the IK re-fit (already
    at the CoM: the solve only restores the kinematic constraints, in few steps) with the stage's CoM as target."""
    t0 = time.perf_counter()
    again = solve_kinematic(dyn.motion, result.config.replace(dynamics=False), contacts=result.contacts,
                            ground=result.ground, com_target=np.asarray(dyn.com), com_sigma=com_sigma)
    seconds = time.perf_counter() - t0
    ik_fit = dyn.motion
    if again.status != "converged":
        note = f"the kinematic re-fit to the dynamics CoM ended {again.status}"
    else:
        note = keep_quality(result.motion, again.motion, None, cfg)[2]
        hooked = rescore(dyn, again.motion, result.ground, cfg, seconds)
        if note:
            note = f"kinematic re-fit: {note}"
        elif hooked.mean_residual_share >= dyn.mean_input_residual_share:
            note = "the kinematic re-fit to the dynamics CoM did not lower the residual"
        else:
            return hooked
    keep_ik = penetration(ik_fit, result.ground) <= result.config.inequality_tolerance
    note += "; its own IK re-fit kept" if keep_ik else "; the kinematic result is kept"
    return dataclasses.replace(dyn if keep_ik else rescore(dyn, result.motion, result.ground, cfg, seconds),
                               warnings=dyn.warnings + (note,))


def _with_dynamics(result: CleanResult, dyn: DynamicsResult) -> CleanResult:
    """``result`` with the stage's motion (its summary in ``metadata["dynamics"]``), result, time and warning."""
    meta = dyn.motion.metadata_dict()
    meta["dynamics"] = dyn.summary()
    notes = []
    if dyn.status != "converged":
        notes.append(f"dynamics stage {dyn.status}: residual {dyn.mean_residual_share:.1%} of body weight "
                     f"(input {dyn.mean_input_residual_share:.1%}); " + "; ".join(dyn.warnings[-2:]))
        meta.setdefault("warnings", []).extend(notes)
    motion = dyn.motion.replace(metadata=meta)
    dyn = dataclasses.replace(dyn, motion=motion)
    stats = dataclasses.replace(result.stats, seconds=result.stats.seconds + dyn.seconds)
    return dataclasses.replace(result, motion=motion, dynamics=dyn, stats=stats,
                               warnings=tuple(result.warnings) + tuple(notes))
