"""``ImitationEnv``: a Gymnasium environment in which the DeepMimic humanoid imitates a :class:`motionfix.Motion`.

* Simulation at ``EnvConfig.sim_hz`` (240 Hz), control at ``policy_hz`` (30 Hz), stable-PD joints (:mod:`rl.sim`).
* Reset: reference state initialisation (pose and velocities of the reference at a random phase, or frame 0).
* Observation (197 floats, DeepMimic's state): phase in [0, 1); root height (m); for every link (skeleton order)
  its position relative to the root (m), orientation (quaternion x, y, z, w with w >= 0), linear (m/s) and angular
  (rad/s) velocity, all in the root's heading frame (rotated about y so that the root faces +x).
* Action (28 floats in [-1, 1]): per movable joint in skeleton order, a rotation vector (spherical) or an angle
  (revolute), times ``action_scale`` rad; with ``residual_actions`` it rotates the reference pose of the next
  control step, else it is the PD target itself (times pi).
* Reward: :func:`rl.reward.imitation_reward`; every term is in ``info`` (``reward_pose``, ``error_pose``, ...).
* Episode ends: ``terminated`` when a link other than the feet touches the ground (a fall, ``info["fell"]``) or when
  a non-looping reference ends (the task is done, a success: ``info["clip_end"]``; nothing follows it, so PPO must
  not bootstrap a value there); ``truncated`` only at the time limit ``episode_seconds`` (the reference goes on, PPO
  bootstraps there). A looping reference never ends before the time limit (it is tiled past it).
  ``info["fell"]`` tells a fall from a completed clip, since both are ``terminated``.
"""
from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from motionfix import Motion, Skeleton
from motionfix.conventions import UP_AXIS

from .config import EnvConfig
from .reference import Reference, build_reference
from .reward import PoseState, imitation_reward
from .sim import HumanoidSim, SimState

__all__ = ["ImitationEnv", "observation_size", "action_layout"]


def observation_size(skeleton: Skeleton) -> int:
    """Length of the observation vector: 2 + 16 per link (197 for the humanoid)."""
    return 2 + len(skeleton.joints) * (3 + 4 + 3 + 3)


def action_layout(skeleton: Skeleton) -> dict[str, slice]:
    """Action slices by movable joint name (3 for a spherical joint's rotation vector, 1 for a hinge angle)."""
    out, c = {}, 0
    for j in skeleton.movable:
        n = 3 if j.kind == "spherical" else 1
        out[j.name] = slice(c, c + n)
        c += n
    return out


def _heading_frame(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The heading frame of a root orientation ``q`` (4,): the rotation about y that turns the root's facing direction
    (its x axis, projected on the ground) onto +x, as a (3, 3) matrix and as the (4, 4) matrix ``L`` with
    ``quat_multiply(q_heading, p) = L @ p`` for quaternions ``p`` (x, y, z, w)."""
    x, y, z, w = q
    # the root's x axis in the world: first column of its rotation matrix
    fx, fz = 1 - 2 * (y * y + z * z), 2 * (x * z - w * y)
    heading = np.arctan2(-fz, fx)
    c, s = np.cos(heading), np.sin(heading)
    m = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # rotation by -heading about y
    hs, hw = np.sin(-heading / 2), np.cos(-heading / 2)  # q_heading = (0, hs, 0, hw)
    left = np.array([[hw, 0.0, hs, 0.0], [0.0, hw, 0.0, hs], [-hs, 0.0, hw, 0.0], [0.0, -hs, 0.0, hw]])
    return m, left


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of (N, 4) quaternions (x, y, z, w), row by row (a lean :func:`motionfix.rotations.multiply`
    for the per-step hot path)."""
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    out = np.empty_like(a)
    out[:, 0] = aw * bx + ax * bw + ay * bz - az * by
    out[:, 1] = aw * by - ax * bz + ay * bw + az * bx
    out[:, 2] = aw * bz + ax * by - ay * bx + az * bw
    out[:, 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


def _rotvec_to_quat(r: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions of (N, 3) rotation vectors (hot-path version of :func:`motionfix.rotations.from_rotvec`)."""
    angle = np.sqrt(np.einsum("ij,ij->i", r, r))
    k = np.where(angle > 1e-8, np.sin(0.5 * angle) / np.maximum(angle, 1e-8), 0.5)
    return np.concatenate([r * k[:, None], np.cos(0.5 * angle)[:, None]], axis=1)


class ImitationEnv(gym.Env):
    """Imitate a reference motion (see the module docstring).

    Args:
        motion: the reference, a :class:`motionfix.Motion` on the DeepMimic humanoid, or a path / ``example:NAME``.
        config: :class:`~rl.config.EnvConfig`.
        render_mode: ``"rgb_array"`` to make :meth:`render` return frames.

    Raises:
        ValueError: the motion is shorter than one policy step, starts below the ground, or is on another skeleton.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, motion: Motion | str | Path, config: EnvConfig = EnvConfig(), render_mode: str | None = None):
        if not isinstance(motion, Motion):
            import motionfix as mf

            motion = mf.load(motion)
        humanoid = Skeleton.humanoid()
        if motion.skeleton != humanoid:
            raise ValueError(f"the imitation environment simulates {humanoid.name!r}; the motion is on "
                             f"{motion.skeleton.name!r} (retarget it first)")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = config
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": config.policy_hz}
        self.reference: Reference = build_reference(motion, config.policy_hz, config.episode_seconds,
                                                    config.ground_tolerance)
        self.skeleton = sk = motion.skeleton
        self.sim = HumanoidSim(config, sk)
        ref = self.reference
        self._ref_sph, self._ref_rev = ref.joint_target_arrays()
        self._ref_sph_vel = np.stack([ref.joint_velocities[n] for n in sk.spherical], axis=1)
        self._ref_rev_vel = np.stack([ref.joint_velocities[n] for n in sk.revolute], axis=1)
        layout = action_layout(sk)
        self._act_sph = np.stack([np.arange(layout[n].start, layout[n].stop) for n in sk.spherical])  # (S, 3)
        self._act_rev = np.array([layout[n].start for n in sk.revolute])  # (R,)
        self.max_steps = int(round(config.episode_seconds * config.policy_hz))
        n_obs = observation_size(sk)
        n_act = sum(s.stop - s.start for s in layout.values())
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n_obs,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (n_act,), np.float32)
        self._k = 0  # reference sample index
        self._t = 0  # control steps since reset
        self._start = 0

    # ---- reference ---------------------------------------------------------------------------------------------
    def reference_pose(self, k: int) -> PoseState:
        """The :class:`PoseState` of reference sample ``k``."""
        ref = self.reference
        return PoseState(root_rotation=ref.root_rotation[k], root_angular_velocity=ref.root_angular_velocity[k],
                         spherical=self._ref_sph[k], spherical_velocity=self._ref_sph_vel[k],
                         revolute=self._ref_rev[k], revolute_velocity=self._ref_rev_vel[k],
                         end_effectors=ref.end_effectors[k], com=ref.com[k])

    def reset_to_reference(self, k: int) -> None:
        """Teleport the simulated character onto reference sample ``k`` (pose and velocities)."""
        ref = self.reference
        self.sim.reset_state(ref.root_position[k], ref.root_rotation[k], ref.root_linear_velocity[k],
                             ref.root_angular_velocity[k], self._ref_sph[k], self._ref_sph_vel[k],
                             self._ref_rev[k], self._ref_rev_vel[k])

    @property
    def reference_step(self) -> int:
        """Index of the reference sample the character is at now."""
        return self._k

    # ---- observation -------------------------------------------------------------------------------------------
    def observe(self, state: SimState, k: int) -> np.ndarray:
        """DeepMimic's state vector (module docstring) of ``state`` at reference sample ``k``: (197,) float32."""
        h, left = _heading_frame(state.pose.root_rotation)
        rel = (state.link_positions - state.root_position) @ h.T
        orn = state.link_rotations @ left.T
        orn *= np.where(orn[:, 3:4] < 0, -1.0, 1.0)
        lin = state.link_linear_velocities @ h.T
        ang = state.link_angular_velocities @ h.T
        return np.concatenate([[self.reference.phase(k), state.root_position[UP_AXIS]], rel.ravel(), orn.ravel(),
                               lin.ravel(), ang.ravel()]).astype(np.float32)

    # ---- Gymnasium API -----------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode. ``options={"start": k}`` picks the reference sample; else a random phase
        (``random_start``) or sample 0."""
        super().reset(seed=seed)
        ref = self.reference
        last_start = (ref.cycle_steps - 1) if ref.loop else max(0, ref.n_steps - 2)
        if options and "start" in options:
            k = int(options["start"])
            if not 0 <= k <= last_start:
                raise ValueError(f"reset option start={k} is outside the reference's 0..{last_start}")
        elif self.config.random_start:
            k = int(self.np_random.integers(0, last_start + 1))
        else:
            k = 0
        self._start = self._k = k
        self._t = 0
        self.reset_to_reference(k)
        state = self.sim.read()
        return self.observe(state, k), {"start_step": k, "phase": ref.phase(k)}

    def pd_targets(self, action: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(S, 4) spherical quaternion and (R,) hinge targets for ``action`` (clipped to [-1, 1]) at sample ``k``."""
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if self.config.residual_actions:
            a = a * self.config.action_scale
            q = _quat_mul(self._ref_sph[k], _rotvec_to_quat(a[self._act_sph]))
            return q, self._ref_rev[k] + a[self._act_rev]
        a = a * np.pi
        return _rotvec_to_quat(a[self._act_sph]), a[self._act_rev]

    def step(self, action):
        k = self._k + 1
        q, r = self.pd_targets(action, k)
        if self.config.velocity_targets:
            self.sim.set_targets(q, r, self._ref_sph_vel[k], self._ref_rev_vel[k])
        else:
            self.sim.set_targets(q, r)
        self.sim.step(self.config.substeps)
        self._k = k
        self._t += 1
        state = self.sim.read()
        terms = imitation_reward(state.pose, self.reference_pose(k))
        fell = bool(self.config.early_termination and self.sim.fallen())
        # the end of a non-looping clip ends the task (a success, no value after it); a looping reference is tiled
        # past the time limit, so its last sample is never reached before it
        clip_end = (not fell) and k >= self.reference.n_steps - 1
        terminated = fell or clip_end
        truncated = (not terminated) and self._t >= self.max_steps
        info = terms.as_info()
        info.update(fell=fell, clip_end=clip_end, time=self._t / self.config.policy_hz, reference_step=k)
        return self.observe(state, k), terms.total, terminated, bool(truncated), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self.sim.render()

    def close(self):
        self.sim.close()
