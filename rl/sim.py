"""The DeepMimic humanoid in PyBullet: loading, state reset, stable-PD control, batched state read-back.

One :class:`HumanoidSim` owns one PyBullet DIRECT client: y-up world (gravity along -y, the plane rotated to y-up
as PyBullet's ``deep_mimic`` env does), the humanoid from ``pybullet_data`` at DeepMimic's 0.25 scale. Joints are
addressed by name; the link indices are looked up once from the URDF's link names. Control uses PyBullet's
``STABLE_PD_CONTROL`` motor mode (Tan et al. 2011) through one ``setJointMotorControlMultiDofArray`` call per
simulation step (PyBullet clears the stable-PD command after every step); state is read with one call each of
``getBasePositionAndOrientation``, ``getBaseVelocity``, ``getJointStatesMultiDof`` and ``getLinkStates``.
"""
from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass

import numpy as np

from motionfix import Skeleton
from motionfix.conventions import GRAVITY, HUMANOID_URDF_SCALE
from motionfix.skeleton import humanoid_urdf_path

from .config import EnvConfig
from .reward import PoseState

__all__ = ["HumanoidSim", "SimState"]


@contextlib.contextmanager
def _quiet_stdout():
    """Silence PyBullet's C-level messages (URDF warnings, its build time), written straight to file descriptors 1
    and 2, for the duration of the block."""
    import sys

    saved = []
    try:
        for fd in (1, 2):
            try:
                saved.append((fd, os.dup(fd)))
            except OSError:  # no such descriptor
                pass
        sys.stdout.flush()
        sys.stderr.flush()
        with open(os.devnull, "w") as null:
            for fd, _ in saved:
                os.dup2(null.fileno(), fd)
            yield
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


with _quiet_stdout():  # pybullet prints its build time on import
    import pybullet as pb
    import pybullet_data


@dataclass(frozen=True, eq=False)
class SimState:
    """The simulated humanoid at one instant (world frame, y up; L = number of skeleton links).

    Attributes:
        pose: the :class:`~rl.reward.PoseState` the reward compares.
        root_position: (3,) base position, m; root_linear_velocity: (3,) m/s.
        link_positions: (L, 3) link frame origins (skeleton order), m.
        link_rotations: (L, 4) link frame orientations, quaternion (x, y, z, w).
        link_linear_velocities: (L, 3) m/s; link_angular_velocities: (L, 3) rad/s (link centres of mass).
    """

    pose: PoseState
    root_position: np.ndarray
    root_linear_velocity: np.ndarray
    link_positions: np.ndarray
    link_rotations: np.ndarray
    link_linear_velocities: np.ndarray
    link_angular_velocities: np.ndarray


class HumanoidSim:
    """The humanoid and the ground plane in their own PyBullet client.

    Args:
        config: rates, gains, collisions and friction (:class:`~rl.config.EnvConfig`).
        skeleton: the skeleton whose joint names address the URDF's links (the DeepMimic humanoid).
    """

    def __init__(self, config: EnvConfig = EnvConfig(), skeleton: Skeleton | None = None):
        self.config = config
        self.skeleton = sk = skeleton or Skeleton.humanoid()
        self.client = c = pb.connect(pb.DIRECT)
        pb.setGravity(*GRAVITY.tolist(), physicsClientId=c)
        pb.setTimeStep(1.0 / config.sim_hz, physicsClientId=c)
        pb.setPhysicsEngineParameter(numSolverIterations=config.solver_iterations, numSubSteps=1,
                                     physicsClientId=c)
        z_to_y = pb.getQuaternionFromEuler([-math.pi / 2, 0.0, 0.0])
        with _quiet_stdout():
            self.plane = pb.loadURDF(os.path.join(pybullet_data.getDataPath(), "plane_implicit.urdf"), [0, 0, 0],
                                     z_to_y, useMaximalCoordinates=True, physicsClientId=c)
            flags = pb.URDF_MAINTAIN_LINK_ORDER
            if config.self_collision:
                flags |= pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS
            self.body = pb.loadURDF(str(humanoid_urdf_path()), [0, 1, 0], globalScaling=HUMANOID_URDF_SCALE,
                                    flags=flags, physicsClientId=c)
        pb.changeDynamics(self.plane, -1, lateralFriction=config.friction, physicsClientId=c)
        n_links = pb.getNumJoints(self.body, physicsClientId=c)
        by_name = {pb.getJointInfo(self.body, i, physicsClientId=c)[12].decode(): i for i in range(n_links)}
        missing = [n for n in sk.names if n not in by_name]
        if missing:
            raise ValueError(f"skeleton {sk.name!r} does not match the URDF: links {missing} not found")
        for i in [-1, *range(n_links)]:
            pb.changeDynamics(self.body, i, lateralFriction=config.friction, linearDamping=0.0, angularDamping=0.0,
                              physicsClientId=c)
        #: PyBullet link index of every skeleton joint (skeleton order).
        self.links = np.array([by_name[n] for n in sk.names], dtype=int)
        self._link_list = self.links.tolist()
        self.movable = tuple(j.name for j in sk.movable)
        self._movable_links = [by_name[n] for n in self.movable]
        kinds = [sk.joint(n).kind for n in self.movable]
        # positions of spherical / revolute joints within the movable list
        self._sph = [i for i, k in enumerate(kinds) if k == "spherical"]
        self._rev = [i for i, k in enumerate(kinds) if k == "revolute"]
        self._masses = sk.masses / sk.masses.sum()
        self._ee = sk.indices(sk.end_effectors)
        self._allowed_contacts = {by_name[sk.feet[s]] for s in sorted(sk.feet)}
        gains = [config.joint_gains(n) for n in self.movable]
        self._kp = [g.kp for g in gains]
        self._kd = [g.kd for g in gains]
        self._forces = [[g.max_force] * (3 if k == "spherical" else 1) for g, k in zip(gains, kinds)]
        self._zero_vel = [[0.0, 0.0, 0.0] if k == "spherical" else [0.0] for k in kinds]
        self._targets: list[list[float]] = [[0.0, 0.0, 0.0, 1.0] if k == "spherical" else [0.0] for k in kinds]
        self._target_vel = self._zero_vel
        # switch off the default velocity motors, which would otherwise brake every joint
        for link, k in zip(self._movable_links, kinds):
            if k == "spherical":
                pb.setJointMotorControlMultiDof(self.body, link, pb.POSITION_CONTROL, targetPosition=[0, 0, 0, 1],
                                                targetVelocity=[0, 0, 0], positionGain=0, velocityGain=1,
                                                force=[0, 0, 0], physicsClientId=c)
            else:
                pb.setJointMotorControl2(self.body, link, pb.POSITION_CONTROL, targetPosition=0, positionGain=0,
                                         targetVelocity=0, force=0, physicsClientId=c)

    # ---- state ---------------------------------------------------------------------------------------------------
    def reset_state(self, root_position, root_rotation, root_linear_velocity, root_angular_velocity,
                    spherical, spherical_velocity, revolute, revolute_velocity) -> None:
        """Teleport the humanoid (no physics): root (3,), (4,) xyzw, (3,), (3,) world; spherical joints (S, 4)
        local quaternions and (S, 3) child-frame angular velocities; revolute (R,) angles and (R,) rates."""
        c = self.client
        pb.resetBasePositionAndOrientation(self.body, list(root_position), list(root_rotation), physicsClientId=c)
        pb.resetBaseVelocity(self.body, list(root_linear_velocity), list(root_angular_velocity), physicsClientId=c)
        pos: list = [None] * len(self.movable)
        vel: list = [None] * len(self.movable)
        for i, q, w in zip(self._sph, np.asarray(spherical).tolist(), np.asarray(spherical_velocity).tolist()):
            pos[i], vel[i] = q, w
        for i, a, w in zip(self._rev, np.asarray(revolute).tolist(), np.asarray(revolute_velocity).tolist()):
            pos[i], vel[i] = [a], [w]
        pb.resetJointStatesMultiDof(self.body, self._movable_links, pos, vel, physicsClientId=c)
        self._targets = [list(p) for p in pos]

    def read(self) -> SimState:
        """The current state, from four batched PyBullet queries."""
        c, body = self.client, self.body
        root_pos, root_rot = pb.getBasePositionAndOrientation(body, physicsClientId=c)
        lin, ang = pb.getBaseVelocity(body, physicsClientId=c)
        js = pb.getJointStatesMultiDof(body, self._movable_links, physicsClientId=c)
        ls = pb.getLinkStates(body, self._link_list, computeLinkVelocity=1, computeForwardKinematics=1,
                              physicsClientId=c)
        # one array per query: (L, 16) = com position, frame position, frame orientation, linear, angular velocity
        links = np.array([s[0] + s[4] + s[5] + s[6] + s[7] for s in ls])
        sph = np.array([js[i][0] + js[i][1] for i in self._sph])  # (S, 7) quaternion, angular velocity
        rev = np.array([(js[i][0][0], js[i][1][0]) for i in self._rev])  # (R, 2) angle, rate
        link_pos = links[:, 3:6]
        pose = PoseState(root_rotation=np.array(root_rot), root_angular_velocity=np.array(ang), spherical=sph[:, :4],
                         spherical_velocity=sph[:, 4:], revolute=rev[:, 0], revolute_velocity=rev[:, 1],
                         end_effectors=link_pos[self._ee], com=self._masses @ links[:, 0:3])
        return SimState(pose=pose, root_position=np.array(root_pos), root_linear_velocity=np.array(lin),
                        link_positions=link_pos, link_rotations=links[:, 6:10],
                        link_linear_velocities=links[:, 10:13], link_angular_velocities=links[:, 13:16])

    # ---- control -------------------------------------------------------------------------------------------------
    def set_targets(self, spherical: np.ndarray, revolute: np.ndarray, spherical_velocity: np.ndarray | None = None,
                    revolute_velocity: np.ndarray | None = None) -> None:
        """PD targets: (S, 4) local quaternions (x, y, z, w) and (R,) hinge angles, rad (skeleton order); optional
        target velocities (S, 3) rad/s in the child frame and (R,) rad/s (default 0, DeepMimic's choice)."""
        t: list = [None] * len(self.movable)
        for i, q in zip(self._sph, np.asarray(spherical).tolist()):
            t[i] = q
        for i, a in zip(self._rev, np.asarray(revolute).tolist()):
            t[i] = [a]
        self._targets = t
        if spherical_velocity is None and revolute_velocity is None:
            self._target_vel = self._zero_vel
            return
        v: list = [None] * len(self.movable)
        for i, w in zip(self._sph, np.asarray(spherical_velocity).tolist()):
            v[i] = w
        for i, w in zip(self._rev, np.asarray(revolute_velocity).tolist()):
            v[i] = [w]
        self._target_vel = v

    def step(self, n: int, before_step=None) -> None:
        """Advance ``n`` simulation steps under stable PD toward the current targets. ``before_step(sim, i)``, if
        given, runs before each step (external forces are cleared by PyBullet after every step)."""
        c, body = self.client, self.body
        links, targets, vel, forces, kp, kd = (self._movable_links, self._targets, self._target_vel, self._forces,
                                               self._kp, self._kd)
        for i in range(n):
            pb.setJointMotorControlMultiDofArray(body, links, pb.STABLE_PD_CONTROL, targetPositions=targets,
                                                 targetVelocities=vel, forces=forces, positionGains=kp,
                                                 velocityGains=kd, physicsClientId=c)
            if before_step is not None:
                before_step(self, i)
            pb.stepSimulation(physicsClientId=c)

    def root_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Base position (3,), orientation (4,) xyzw, linear (3,) and angular (3,) velocity, world frame."""
        c = self.client
        p, q = pb.getBasePositionAndOrientation(self.body, physicsClientId=c)
        v, w = pb.getBaseVelocity(self.body, physicsClientId=c)
        return np.array(p), np.array(q), np.array(v), np.array(w)

    def apply_root_wrench(self, force: np.ndarray, torque: np.ndarray) -> None:
        """Apply a world-frame force (3,) N at the base origin and a world-frame torque (3,) N m for the next step."""
        c = self.client
        p, _ = pb.getBasePositionAndOrientation(self.body, physicsClientId=c)
        pb.applyExternalForce(self.body, -1, list(force), p, pb.WORLD_FRAME, physicsClientId=c)
        pb.applyExternalTorque(self.body, -1, list(torque), pb.WORLD_FRAME, physicsClientId=c)

    def fallen(self) -> bool:
        """True if a link other than the feet touches the ground."""
        pts = pb.getContactPoints(bodyA=self.body, bodyB=self.plane, physicsClientId=self.client)
        allowed = self._allowed_contacts
        return any(p[3] not in allowed for p in pts)

    def render(self, width: int = 320, height: int = 240, target=None) -> np.ndarray:
        """(height, width, 3) uint8 image from a camera beside the character (TinyRenderer, no display)."""
        c = self.client
        if target is None:
            target = pb.getBasePositionAndOrientation(self.body, physicsClientId=c)[0]
        view = pb.computeViewMatrixFromYawPitchRoll(list(target), 3.0, 0.0, -10.0, 0.0, 1, physicsClientId=c)
        proj = pb.computeProjectionMatrixFOV(60, width / height, 0.1, 50, physicsClientId=c)
        img = pb.getCameraImage(width, height, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=c)
        return np.asarray(img[2], dtype=np.uint8).reshape(height, width, 4)[..., :3]

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
