"""The reference a character imitates: a :class:`motionfix.Motion` sampled at the policy rate, with everything the
reward and the state initialisation need precomputed (link frames, end effectors, centre of mass, velocities).

Looping clips (``loop="wrap"``) are repeated cycle after cycle with the root carried forward by the clip's horizontal
displacement, as DeepMimic does, so episodes may be longer than the clip. Velocities come from
:mod:`motionfix.derivatives` (never from ad hoc differences).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

import motionfix.derivatives as deriv
from motionfix import Motion
from motionfix.resample import interpolate_frames, tile
from motionfix.arrays import read_only as _ro

__all__ = ["Reference", "build_reference", "check_reference_motion"]


@dataclass(frozen=True, eq=False)
class Reference:
    """A reference trajectory at the policy rate (all arrays read-only; ``K`` samples, ``dt = 1 / policy_hz``).

    Attributes:
        motion: the source motion (before resampling).
        dt: sample spacing, s.
        loop: whether the source loops; ``cycle_steps`` is the clip length in samples (one phase cycle).
        root_position: (K, 3) m; root_rotation: (K, 4) quaternion (x, y, z, w).
        root_linear_velocity: (K, 3) m/s, world frame; root_angular_velocity: (K, 3) rad/s, world frame.
        joint_rotations: movable joint name -> (K, 4) local quaternion or (K,) angle, rad.
        joint_velocities: movable joint name -> (K, 3) local angular velocity in the child frame (as PyBullet's
            spherical joint velocities) or (K,) rad/s.
        end_effectors: (K, E, 3) world positions of :attr:`Skeleton.end_effectors` (hands, feet), m.
        com: (K, 3) whole-body centre of mass, m.
    """

    motion: Motion
    dt: float
    loop: bool
    cycle_steps: int
    root_position: np.ndarray
    root_rotation: np.ndarray
    root_linear_velocity: np.ndarray
    root_angular_velocity: np.ndarray
    joint_rotations: Mapping[str, np.ndarray]
    joint_velocities: Mapping[str, np.ndarray]
    end_effectors: np.ndarray
    com: np.ndarray

    @property
    def n_steps(self) -> int:
        """Number of samples ``K``."""
        return self.root_position.shape[0]

    @property
    def skeleton(self):
        return self.motion.skeleton

    def phase(self, k: int) -> float:
        """Phase in [0, 1) of sample ``k`` (position in the clip's cycle)."""
        return (k % self.cycle_steps) / self.cycle_steps

    def joint_target_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(K, S, 4) spherical joint quaternions and (K, R) revolute angles, in skeleton order of
        :attr:`Skeleton.spherical` and :attr:`Skeleton.revolute`."""
        sk = self.skeleton
        q = np.stack([self.joint_rotations[n] for n in sk.spherical], axis=1)
        a = np.stack([self.joint_rotations[n] for n in sk.revolute], axis=1)
        return q, a


def check_reference_motion(motion: Motion, policy_hz: float, ground_tolerance: float) -> None:
    """Raise ``ValueError`` for a motion that cannot be imitated: shorter than one policy step, or with its first
    frame reaching more than ``ground_tolerance`` metres below the ground plane ``y = 0``."""
    src = motion.metadata.get("source") or "motion"
    if motion.n_frames < 2 or motion.duration < 1.0 / policy_hz - 1e-9:
        raise ValueError(f"{src}: the motion lasts {motion.duration:.4f} s ({motion.n_frames} frames), shorter than "
                         f"one policy step (1/{policy_hz:g} s); it needs at least two frames spanning one step")
    low = motion.kinematics.lowest_points[0]
    j = int(np.argmin(low))
    if low[j] < -ground_tolerance:
        raise ValueError(f"{src}: frame 0 is below the ground: link {motion.skeleton.joints[j].name!r} reaches "
                         f"y = {low[j]:.3f} m (tolerance {ground_tolerance:g} m); move the motion up or clean it "
                         f"first (motionfix clean)")


def _tile_cycles(motion: Motion, cycles: int) -> Motion:
    """A looping motion repeated ``cycles`` times; each repeat shifted by the clip's horizontal root displacement."""
    return tile(motion, cycles * (motion.n_frames - 1))


def build_reference(motion: Motion, policy_hz: float = 30.0, horizon_seconds: float = 10.0,
                    ground_tolerance: float = 0.05) -> Reference:
    """Sample ``motion`` at ``policy_hz`` for imitation.

    Args:
        motion: the reference motion (on the humanoid).
        policy_hz: control rate, Hz.
        horizon_seconds: for looping clips, how far past any start phase the reference must reach (the episode
            length); non-looping clips end where they end.
        ground_tolerance: see :func:`check_reference_motion`.

    Raises:
        ValueError: the motion is shorter than one policy step or starts below the ground.
    """
    check_reference_motion(motion, policy_hz, ground_tolerance)
    dt = 1.0 / policy_hz
    loop = motion.loop == "wrap"
    cycle_steps = max(1, int(round(motion.duration * policy_hz)))
    if loop:
        cycles = int(np.ceil(horizon_seconds / motion.duration)) + 2
        src = _tile_cycles(motion, cycles)
        n = cycle_steps * (cycles - 1) + 1
    else:
        src = motion
        n = int(np.floor(motion.duration * policy_hz + 1e-9)) + 1
    times = np.arange(n) * dt
    if loop:  # resample each cycle onto an integer number of steps, so that phase k maps to the same pose
        times = times * (motion.duration / (cycle_steps * dt))
    m = interpolate_frames(src, src.times, times, policy_hz)
    sk = motion.skeleton
    fk = m.kinematics
    joint_velocities = {}
    for j in sk.movable:
        v = m.joint_rotations[j.name]
        joint_velocities[j.name] = _ro(deriv.angular_velocity(v, dt, frame="body") if v.ndim == 2
                                       else deriv.velocity(v, dt))
    ee = fk.positions[:, sk.indices(sk.end_effectors)]
    return Reference(
        motion=motion, dt=dt, loop=loop, cycle_steps=cycle_steps if loop else max(1, n - 1),
        root_position=_ro(m.root_position), root_rotation=_ro(m.root_rotation),
        root_linear_velocity=_ro(deriv.velocity(m.root_position, dt)),
        root_angular_velocity=_ro(deriv.angular_velocity(m.root_rotation, dt, frame="world")),
        joint_rotations={k: _ro(v) for k, v in m.joint_rotations.items()},
        joint_velocities=joint_velocities, end_effectors=_ro(ee), com=_ro(fk.com))
