"""The quality gate: how far a dynamics result moved the pose from its input (:func:`pose_change`) and the gate that
keeps it, scales its CoM correction down, or keeps the input (:func:`keep_quality`)."""
from __future__ import annotations

from motionfix.motion import Motion

from .config import DynamicsConfig

__all__ = ["pose_change", "keep_quality"]


def pose_change(candidate: Motion, reference: Motion) -> tuple[float, float]:
    """How far ``candidate`` moved from ``reference`` (same skeleton and frames) in the metrics' own terms:
    ``(pose m, acceleration m/s^2)``, the root-aligned MPJPE and acceleration error of ``candidate`` scored against
    ``reference`` (:func:`motionfix.metrics.mpjpe`, :func:`motionfix.metrics.acceleration_error`). By the triangle
    inequality (per joint and frame) neither metric of ``candidate`` against any ground truth exceeds that of
    ``reference`` by more than these values."""
    from motionfix.metrics import acceleration_error, mpjpe

    return (mpjpe(candidate, reference).mean_mm / 1000.0,
            acceleration_error(candidate, reference, candidate.fps).m_per_s2)


def keep_quality(reference: Motion, candidate: Motion, refit_scaled, config: DynamicsConfig = DynamicsConfig(),
                 check=None):
    """The quality gate: keep ``candidate``, a scaled-down re-fit of it, or ``reference``.

    Args:
        reference: the stage's input motion.
        candidate: the re-fitted motion (same skeleton and frames).
        refit_scaled: ``scale -> Motion``, the re-fit with the CoM correction scaled by ``scale`` < 1 (both changes
            are close to linear in it, and so are a stance point's slide or a link's depth the re-fit causes), or
            ``None`` (no scaled tries).
        config: its ``max_pose_change`` and ``max_accel_change`` bound :func:`pose_change` (m, m/s^2), and
            ``quality_tries`` the scaled tries.
        check: optional ``motion -> str``, why a motion within the limits is still not acceptable (``""`` if it is;
            inside ``trajopt.clean`` :func:`trajopt.pipeline.ik_violation`).

    Returns:
        ``(motion, scale, note)``: ``candidate`` with scale 1 and note ``""`` where it is within both limits and
        ``check`` accepts it; else the first of up to ``quality_tries`` shrinking scales (by the excess over the
        limits, at least halved while ``check`` objects) whose re-fit passes, with that scale; else ``reference``
        with scale 0. The note says what was done, for the warnings.
    """
    def excess(m):
        dp, da = pose_change(m, reference)
        over = max(dp / config.max_pose_change, da / config.max_accel_change)
        return over, dp, da, (check(m) if check is not None and over <= 1.0 else "")

    over, dp0, da0, why = excess(candidate)
    if over <= 1.0 and not why:
        return candidate, 1.0, ""
    first = (f"the full CoM correction moves the pose {dp0 * 1000:.1f} mm and its acceleration {da0:.2f} m/s^2 from "
             f"the kinematic result (limits {config.max_pose_change * 1000:.1f} mm, {config.max_accel_change:.2f} "
             "m/s^2)") if over > 1.0 else f"the full CoM correction fails a check ({why})"
    scale = 1.0
    for _ in range(int(config.quality_tries) if refit_scaled is not None else 0):
        scale *= 0.5 if why else 0.95 / over  # (check runs only within the limits)
        m = refit_scaled(scale)
        over, dp, da, why = excess(m)
        if over <= 1.0 and not why:
            return m, scale, f"{first}: scaled to {scale:.0%} ({dp * 1000:.1f} mm, {da:.2f} m/s^2)"
    last = f" (the last one: {why})" if why else ""
    return reference, 0.0, f"{first}: no scaled correction within the limits{last}; kinematic result kept"
