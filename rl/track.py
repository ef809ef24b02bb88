"""``motionfix track``: how much outside help a simulated character needs to follow a motion (no learning).

The humanoid starts on the reference's first frame, its joints follow the reference under stable PD, and a root
"helper" wrench, a PD controller on the root's position and orientation toward the reference
(:class:`~rl.config.TrackConfig`), is applied with ``applyExternalForce``/``applyExternalTorque`` at every simulation
step. A physically consistent motion is carried by its own contacts and needs little help; a floating, sliding or
jittery one needs more. The mean helper force as a share of body weight is the physical-plausibility score the bench
and the report use (lower is better).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from motionfix import Motion, Skeleton
from motionfix import rotations as rot
from motionfix.conventions import G

from .config import TrackConfig
from .reference import build_reference
from .reward import TERMS, PoseState, imitation_reward
from .sim import HumanoidSim

__all__ = ["track", "TrackResult"]


@dataclass(frozen=True, eq=False)
class TrackResult:
    """The outcome of :func:`track` (per simulation step arrays, ``n`` steps at ``sim_hz``).

    Attributes:
        force: (n, 3) helper force on the root, N, world frame.
        torque: (n, 3) helper torque on the root, N m, world frame.
        body_weight: m g of the character, N.
        mean_force_bw: mean |force| / body weight (the plausibility score; dimensionless, lower is better).
        mean_torque_bw_m: mean |torque| / (body weight x 1 m), i.e. in metres of body-weight lever arm.
        max_force_bw: largest |force| / body weight.
        root_position_error_m: mean distance of the simulated root from the reference, m.
        reward: mean imitation reward terms per control step (``total``, ``pose``, ... as in :mod:`rl.reward`).
        non_foot_contacts: control steps on which a link other than the feet touched the ground.
        seconds: simulated time, s; wall_seconds: time it took.
    """

    force: np.ndarray
    torque: np.ndarray
    body_weight: float
    mean_force_bw: float
    mean_torque_bw_m: float
    max_force_bw: float
    root_position_error_m: float
    reward: dict
    non_foot_contacts: int
    seconds: float
    wall_seconds: float

    def as_dict(self) -> dict:
        """The scalar results (for JSON and the bench)."""
        return {"mean_force_bw": self.mean_force_bw, "mean_torque_bw_m": self.mean_torque_bw_m,
                "max_force_bw": self.max_force_bw, "root_position_error_m": self.root_position_error_m,
                "non_foot_contacts": self.non_foot_contacts, "seconds": self.seconds,
                "wall_seconds": self.wall_seconds, "body_weight_n": self.body_weight,
                **{f"reward_{k}": v for k, v in self.reward.items()}}


def track(motion: Motion, config: TrackConfig = TrackConfig()) -> TrackResult:
    """PD-track ``motion`` with a root helper wrench and measure the help (module docstring).

    Raises:
        ValueError: the motion is shorter than one policy step, starts below the ground or is not on the humanoid.
    """
    t_wall = time.perf_counter()
    if motion.skeleton != Skeleton.humanoid():
        raise ValueError(f"track simulates the DeepMimic humanoid; the motion is on {motion.skeleton.name!r}")
    env = config.env
    seconds = config.seconds if config.seconds is not None else (
        max(motion.duration, 2.0) if motion.loop == "wrap" else motion.duration)
    ref = build_reference(motion, env.policy_hz, seconds, env.ground_tolerance)
    n_ctrl = min(int(round(seconds * env.policy_hz)), ref.n_steps - 1)
    sub = env.substeps
    sk = motion.skeleton
    sph, rev = ref.joint_target_arrays()
    sph_vel = np.stack([ref.joint_velocities[n] for n in sk.spherical], axis=1)
    rev_vel = np.stack([ref.joint_velocities[n] for n in sk.revolute], axis=1)
    mass = sk.total_mass
    weight = mass * G
    forces = np.zeros((n_ctrl * sub, 3))
    torques = np.zeros((n_ctrl * sub, 3))
    sums = {k: 0.0 for k in ("total",) + TERMS}
    root_err = 0.0
    contacts = 0
    sim = HumanoidSim(env, sk)
    try:
        sim.reset_state(ref.root_position[0], ref.root_rotation[0], ref.root_linear_velocity[0],
                        ref.root_angular_velocity[0], sph[0], sph_vel[0], rev[0], rev_vel[0])
        for k in range(n_ctrl):
            a, b = k, k + 1

            def helper(s: HumanoidSim, i: int, a=a, b=b, k=k) -> None:
                u = (i + 1) / sub  # the reference at the end of this simulation step
                p_ref = (1 - u) * ref.root_position[a] + u * ref.root_position[b]
                v_ref = (1 - u) * ref.root_linear_velocity[a] + u * ref.root_linear_velocity[b]
                w_ref = (1 - u) * ref.root_angular_velocity[a] + u * ref.root_angular_velocity[b]
                q_ref = rot.slerp(ref.root_rotation[a], ref.root_rotation[b], u)
                p, q, v, w = s.root_state()
                f = mass * (config.kp_pos * (p_ref - p) + config.kd_pos * (v_ref - v))
                tau = mass * (config.kp_rot * rot.to_rotvec(rot.multiply(q_ref, rot.conjugate(q)))
                              + config.kd_rot * (w_ref - w))
                s.apply_root_wrench(f, tau)
                forces[k * sub + i] = f
                torques[k * sub + i] = tau

            sim.set_targets(sph[b], rev[b], *((sph_vel[b], rev_vel[b]) if config.track_velocity else ()))
            sim.step(sub, helper)
            state = sim.read()
            terms = imitation_reward(state.pose, PoseState(
                ref.root_rotation[b], ref.root_angular_velocity[b], sph[b], sph_vel[b], rev[b], rev_vel[b],
                ref.end_effectors[b], ref.com[b]))
            sums["total"] += terms.total
            for t in TERMS:
                sums[t] += getattr(terms, t)
            root_err += float(np.linalg.norm(state.root_position - ref.root_position[b]))
            contacts += int(sim.fallen())
    finally:
        sim.close()
    fn = np.linalg.norm(forces, axis=1) / weight
    tn = np.linalg.norm(torques, axis=1) / weight
    forces.setflags(write=False)
    torques.setflags(write=False)
    return TrackResult(force=forces, torque=torques, body_weight=weight, mean_force_bw=float(fn.mean()),
                       mean_torque_bw_m=float(tn.mean()), max_force_bw=float(fn.max()),
                       root_position_error_m=root_err / n_ctrl, reward={k: v / n_ctrl for k, v in sums.items()},
                       non_foot_contacts=contacts, seconds=n_ctrl / env.policy_hz,
                       wall_seconds=time.perf_counter() - t_wall)
