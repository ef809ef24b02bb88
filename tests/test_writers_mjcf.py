"""MimicKit ``.pkl`` and Isaac Lab ``humanoid_amp`` ``.npz`` writers, checked by reimplementations of the consumers'
own load paths (MimicKit ``anim/motion.py`` + ``motion_lib.py`` + ``kin_char_model.py``; Isaac Lab
``humanoid_amp/motions/motion_loader.py``) against ``Motion.kinematics``."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import motionfix as mf
from data_formats import safe_pickle

Z_UP = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # our y-up world -> the MJCF model's z-up world

#: The MJCF humanoid's bodies as written in the consumers' model files: name, parent, pos in the parent body
#: (z-up, metres), joint ("ball" = three hinges x, y, z; "hinge" with its axis; "fixed"), our joint.
#: MimicKit's data/assets/humanoid/humanoid.xml holds the arms out sideways (along -y / +y); Isaac Lab's
#: humanoid_amp model hangs them down (along -z).
def model(arms: str):
    def arm(side, sign):
        down = arms == "down"
        seg = (lambda l: (0.0, 0.0, -l)) if down else (lambda l: (0.0, sign * l, 0.0))
        return [(f"{side}_upper_arm", "torso", (-0.02405, sign * 0.18311, 0.24350), "ball", None, f"{side}_shoulder"),
                (f"{side}_lower_arm", f"{side}_upper_arm", seg(0.274788), "hinge", (0, 1, 0) if down else (0, 0, 1),
                 f"{side}_elbow"),
                (f"{side}_hand", f"{side}_lower_arm", seg(0.258947), "fixed", None, f"{side}_wrist")]

    def leg(side, sign):
        return [(f"{side}_thigh", "pelvis", (0.0, sign * 0.084887, 0.0), "ball", None, f"{side}_hip"),
                (f"{side}_shin", f"{side}_thigh", (0.0, 0.0, -0.421546), "hinge", (0, 1, 0), f"{side}_knee"),
                (f"{side}_foot", f"{side}_shin", (0.0, 0.0, -0.409870), "ball", None, f"{side}_ankle")]

    return ([("pelvis", None, (0, 0, 0), "root", None, "root"),
             ("torso", "pelvis", (0, 0, 0.236151), "ball", None, "chest"),
             ("head", "torso", (0, 0, 0.223894), "ball", None, "neck")]
            + arm("right", -1) + arm("left", 1) + leg("right", -1) + leg("left", 1))


def exp_map_to_quat(e):
    return Rotation.from_rotvec(e.reshape(-1, 3)).as_quat().reshape(e.shape[:-1] + (4,))


def axis_angle_to_quat(axis, angle):
    return Rotation.from_rotvec(np.asarray(axis, float)[None] * angle[:, None]).as_quat()


def quat_mul(a, b):
    return (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()


def quat_rotate(q, v):
    return Rotation.from_quat(q).apply(np.tile(np.asarray(v, float), (len(q), 1)))


def model_fk(bodies, root_pos, root_rot, dof):
    """KinCharModel.forward_kinematics after dof_to_rot: body positions (T, B, 3), rotations (T, B, 4) xyzw."""
    names = [b[0] for b in bodies]
    pos, rotq, d = [root_pos], [root_rot], 0
    for name, parent, trans, kind, axis, _ in bodies[1:]:
        if kind == "ball":
            j_rot = exp_map_to_quat(dof[:, d:d + 3])
            d += 3
        elif kind == "hinge":
            j_rot = axis_angle_to_quat(axis, dof[:, d])
            d += 1
        else:
            j_rot = np.tile([0.0, 0, 0, 1], (len(root_pos), 1))
        p = names.index(parent)
        pos.append(pos[p] + quat_rotate(rotq[p], trans))
        rotq.append(quat_mul(rotq[p], j_rot))  # the model's local body rotations are identity
    assert d == dof.shape[1]
    return np.stack(pos, 1), np.stack(rotq, 1)


@pytest.fixture(scope="module")
def clip():
    return mf.load("example:walk").slice(0, 30)


def _ours(motion, bodies):
    return motion.kinematics.positions[:, motion.skeleton.indices([b[5] for b in bodies])] @ Z_UP.T


def test_mimickit_load_path_reproduces_joint_positions(clip, tmp_path):
    out = mf.save(clip, tmp_path / "walk.pkl", format="mimickit")
    data = safe_pickle.load(out)  # our own file read back through the restricted unpickler
    assert set(data) == {"loop_mode", "fps", "frames"}
    assert data["loop_mode"] == 0 and abs(data["fps"] - clip.fps) < 1e-9  # a slice does not loop
    frames = data["frames"]
    bodies = model("tpose")
    assert frames.shape == (30, 6 + 28)
    # motion_lib._extract_frame_data: root pos, exp-map root rotation, dof_to_rot
    root_pos, root_rot, dof = frames[:, 0:3], exp_map_to_quat(frames[:, 3:6]), frames[:, 6:]
    pos, _ = model_fk(bodies, root_pos, root_rot, dof)
    err = np.linalg.norm(pos - _ours(clip, bodies), axis=-1)
    print(f"MimicKit joint position error: max {1e3 * err.max():.2e} mm")
    assert err.max() < 1e-6
    # the hinges bend the way MimicKit's ranges allow (knees 0..160 deg, right elbow 0..160, left elbow -160..0)
    from data_formats.mjcf_humanoid import dof_names

    col = {n: 6 + i for i, n in enumerate(dof_names())}
    for name, sign in [("right_knee", 1), ("left_knee", 1), ("right_elbow", 1), ("left_elbow", -1)]:
        assert np.all(sign * frames[:, col[name]] >= -1e-9), name


def test_isaaclab_motion_loader_reads_it(clip, tmp_path):
    out = mf.save(clip, tmp_path / "walk.npz", format="isaaclab")
    data = np.load(out)  # as MotionLoader: no allow_pickle
    dof_names, body_names = data["dof_names"].tolist(), data["body_names"].tolist()
    n = data["dof_positions"].shape[0]
    dt = 1.0 / data["fps"]
    assert n == 30 and abs(dt - clip.dt) < 1e-9 and len(dof_names) == 28 and len(body_names) == 15
    for key, shape in [("dof_positions", (n, 28)), ("dof_velocities", (n, 28)), ("body_positions", (n, 15, 3)),
                       ("body_rotations", (n, 15, 4)), ("body_linear_velocities", (n, 15, 3)),
                       ("body_angular_velocities", (n, 15, 3))]:
        assert data[key].shape == shape and data[key].dtype == np.float32, key
    # the environment's lookups by name
    for name in ["torso", "right_hand", "left_hand", "right_foot", "left_foot"]:
        assert name in body_names
    bodies = model("down")
    ours = _ours(clip, bodies)
    idx = [body_names.index(b[0]) for b in bodies]
    err = np.linalg.norm(data["body_positions"][:, idx] - ours, axis=-1)
    print(f"Isaac Lab body position error: max {1e3 * err.max():.2e} mm (float32)")
    assert err.max() < 1e-5
    # body rotations are w-first world-from-body; the DOFs reproduce the same bodies through the model's FK
    q = data["body_rotations"][:, idx].astype(float)
    q_xyzw = np.concatenate([q[..., 1:], q[..., :1]], axis=-1)
    dofs = data["dof_positions"][:, [dof_names.index(d) for d in dof_names]].astype(float)
    pos, rq = model_fk(bodies, data["body_positions"][:, 0].astype(float), q_xyzw[:, 0], dofs)
    err_fk = np.linalg.norm(pos - ours, axis=-1)
    print(f"Isaac Lab DOF-driven FK error: max {1e3 * err_fk.max():.2e} mm")
    assert err_fk.max() < 1e-4
    ang = Rotation.from_quat(rq.reshape(-1, 4)).inv() * Rotation.from_quat(q_xyzw.reshape(-1, 4))
    assert np.degrees(ang.magnitude()).max() < 0.01
    # velocities agree with central differences of the positions / rotations in the file
    p = data["body_positions"].astype(float)
    v = data["body_linear_velocities"].astype(float)
    fd = (p[2:] - p[:-2]) / (2 * dt)
    assert np.abs(v[1:-1] - fd).max() < 1e-3
    r = Rotation.from_quat(q_xyzw[:, 0])
    w_fd = (r[2:] * r[:-2].inv()).as_rotvec() / (2 * dt)
    assert np.abs(data["body_angular_velocities"][1:-1, idx[0]] - w_fd).max() < 0.05 * max(1.0, np.abs(w_fd).max())
