"""The imitation reward of DeepMimic (Peng et al. 2018, eqs. 6-10), exactly as the paper states it:

    r = 0.65 r_p + 0.1 r_v + 0.15 r_e + 0.1 r_c
    r_p = exp(-2   sum_j ||q_ref_j (-) q_j||^2)      joint rotations (root orientation and every movable joint), rad
    r_v = exp(-0.1 sum_j ||qdot_ref_j - qdot_j||^2)  joint angular velocities (root: world, joints: local), rad/s
    r_e = exp(-40  sum_e ||p_ref_e - p_e||^2)        end-effector world positions (hands and feet), m
    r_c = exp(-10  ||c_ref - c||^2)                  whole-body centre of mass, m

``(-)`` is the rotation angle between two quaternions (the angle difference for a hinge). Unlike PyBullet's port, the
centre-of-mass term is computed (from the simulated links' mass-weighted centres), not a constant.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PoseState", "RewardTerms", "imitation_reward", "WEIGHTS", "SCALES", "TERMS"]

#: Term names, in the order of :data:`WEIGHTS` and :data:`SCALES`.
TERMS: tuple[str, ...] = ("pose", "velocity", "end_effector", "com")
#: Weights of the terms in the total (sum to 1).
WEIGHTS: tuple[float, ...] = (0.65, 0.1, 0.15, 0.1)
#: Error scales inside each term's exponential.
SCALES: tuple[float, ...] = (2.0, 0.1, 40.0, 10.0)


@dataclass(frozen=True, eq=False)
class PoseState:
    """What the reward compares, for the simulated character or the reference at one instant.

    Attributes:
        root_rotation: (4,) world orientation of the root, quaternion (x, y, z, w).
        root_angular_velocity: (3,) world angular velocity of the root, rad/s.
        spherical: (S, 4) local quaternions of the spherical joints (skeleton order).
        spherical_velocity: (S, 3) their local angular velocities (child frame), rad/s.
        revolute: (R,) hinge angles, rad; revolute_velocity: (R,) rad/s.
        end_effectors: (E, 3) world positions of hands and feet, m.
        com: (3,) world centre of mass, m.
    """

    root_rotation: np.ndarray
    root_angular_velocity: np.ndarray
    spherical: np.ndarray
    spherical_velocity: np.ndarray
    revolute: np.ndarray
    revolute_velocity: np.ndarray
    end_effectors: np.ndarray
    com: np.ndarray


@dataclass(frozen=True)
class RewardTerms:
    """The reward and its parts. ``*_error`` are the sums inside the exponentials (rad^2, (rad/s)^2, m^2, m^2)."""

    total: float
    pose: float
    velocity: float
    end_effector: float
    com: float
    pose_error: float
    velocity_error: float
    end_effector_error: float
    com_error: float

    def as_info(self) -> dict[str, float]:
        """The terms as flat ``info`` entries: ``reward``, ``reward_pose``, ..., ``error_pose``, ..."""
        out = {"reward": self.total}
        for t in TERMS:
            out[f"reward_{t}"] = getattr(self, t)
            out[f"error_{t}"] = getattr(self, f"{t}_error")
        return out


def _quat_angle_sq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared rotation angle between unit quaternions (..., 4): (...) rad^2."""
    d = np.abs((a * b).sum(axis=-1))
    return (2.0 * np.arccos(np.minimum(d, 1.0))) ** 2


def _sq(a: np.ndarray, b: np.ndarray) -> float:
    d = (a - b).ravel()
    return float(d @ d)


def imitation_reward(sim: PoseState, ref: PoseState) -> RewardTerms:
    """DeepMimic's reward of the simulated state ``sim`` against the reference ``ref`` (module docstring)."""
    pose_err = float(_quat_angle_sq(sim.root_rotation, ref.root_rotation)
                     + _quat_angle_sq(sim.spherical, ref.spherical).sum()) + _sq(sim.revolute, ref.revolute)
    vel_err = (_sq(sim.root_angular_velocity, ref.root_angular_velocity)
               + _sq(sim.spherical_velocity, ref.spherical_velocity) + _sq(sim.revolute_velocity, ref.revolute_velocity))
    ee_err = _sq(sim.end_effectors, ref.end_effectors)
    com_err = _sq(sim.com, ref.com)
    errors = (pose_err, vel_err, ee_err, com_err)
    terms = [math.exp(-s * e) for s, e in zip(SCALES, errors)]
    total = sum(w * t for w, t in zip(WEIGHTS, terms))
    return RewardTerms(total, *terms, *errors)
