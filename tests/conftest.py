"""Shared fixtures: the humanoid, the shipped clips, and a PyBullet humanoid as the FK oracle."""
from __future__ import annotations

import numpy as np
import pytest

import motionfix as mf


@pytest.fixture(scope="session")
def skeleton():
    return mf.Skeleton.humanoid()


@pytest.fixture(scope="session")
def walk():
    return mf.load(mf.example_path("walk"))


@pytest.fixture(scope="session")
def floating_walk(walk):
    """The walk with its whole body raised by 10 cm from 0.2 s to 0.9 s (0.1 s ramps): an estimate whose root
    floats, so that no foot is near the ground for about 0.6 s while the CoM hangs level."""
    t = np.arange(walk.n_frames) / walk.fps
    lift = 0.1 * np.clip(np.minimum((t - 0.2) / 0.1, (0.9 - t) / 0.1), 0.0, 1.0)
    return walk.replace(root_position=walk.root_position + lift[:, None] * np.array([0.0, 1.0, 0.0]))


@pytest.fixture(scope="session")
def all_clips():
    return {name: mf.load(mf.example_path(name)) for name in mf.example_clips()}


class BulletHumanoid:
    """The DeepMimic humanoid in a PyBullet DIRECT client, reset kinematically to motionfix poses."""

    def __init__(self):
        import pybullet as pb

        self.pb = pb
        self.client = pb.connect(pb.DIRECT)
        self.body = pb.loadURDF(str(mf.skeleton.humanoid_urdf_path()), [0, 0, 0], globalScaling=0.25,
                                flags=pb.URDF_MAINTAIN_LINK_ORDER, physicsClientId=self.client)
        self.link_index = {pb.getJointInfo(self.body, i, physicsClientId=self.client)[12].decode(): i
                           for i in range(pb.getNumJoints(self.body, physicsClientId=self.client))}

    def reset(self, motion: mf.Motion, frame: int):
        pb, c = self.pb, self.client
        pb.resetBasePositionAndOrientation(self.body, motion.root_position[frame].tolist(),
                                           motion.root_rotation[frame].tolist(), physicsClientId=c)
        for name, v in motion.joint_rotations.items():
            val = v[frame].tolist() if v.ndim == 2 else [float(v[frame])]
            pb.resetJointStateMultiDof(self.body, self.link_index[name], val, physicsClientId=c)

    def link_frame(self, name: str):
        """(position (3,), quaternion xyzw (4,)) of a link's URDF frame (the root's is the base)."""
        pb, c = self.pb, self.client
        i = self.link_index[name]
        st = pb.getLinkState(self.body, i, computeForwardKinematics=True, physicsClientId=c)
        return np.array(st[4]), np.array(st[5])

    def link_com(self, name: str):
        st = self.pb.getLinkState(self.body, self.link_index[name], computeForwardKinematics=True,
                                  physicsClientId=self.client)
        return np.array(st[0])

    def close(self):
        self.pb.disconnect(self.client)


@pytest.fixture(scope="session")
def bullet():
    b = BulletHumanoid()
    yield b
    b.close()
