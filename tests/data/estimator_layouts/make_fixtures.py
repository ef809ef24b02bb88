"""Write the estimator layout fixtures of this folder from a real world-frame SMPL estimate.

Source: ``../asap_tram_smpl/video_walk_level1_filter_amass.npz`` (a walk estimated from video with TRAM by the ASAP
authors, AMASS layout, z up, 30 fps; MIT, see ``../asap_tram_smpl/LICENSE``), first 90 frames. Its SMPL parameters
are written, unchanged up to the frame conversions below, in the layouts of

* WHAM ``wham_output.pkl`` (joblib, zlib): world frame y up, camera frame; zero vertices; a second 12-frame track;
* GVHMR ``hmr4d_results.pt`` (torch.save zip, float32 tensors): global and in-camera groups, ``K_fullimg``;
* TRAM ``hps/hps_track_0.npy`` (np.save'd dict of torch tensors) and ``camera.npy`` (numpy arrays);
* 4D-Humans / PHALP ``demo_walk.pkl`` (joblib, zlib): per-frame dicts, the walker as track 7 (not detected in frames
  40-41) and a second person as track 3 for 15 frames;
* HybrIK ``res.pk`` (plain pickle): (N, 216) rotation matrices, ``transl``/``transl_camsys``.

The camera is level, 1.2 m above the floor, 4 m in front of the walk's mean position, looking along -z of the
y-up world (camera axes x right, y down, z forward). Run from the repository root (needs torch and joblib)::

    python tests/data/estimator_layouts/make_fixtures.py
"""
from __future__ import annotations

import pickle
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

N = 90


def main() -> None:
    import joblib
    import torch

    from data_formats import smpl, smpl_family as sf
    from motionfix.retarget import axis_conversion

    with np.load(HERE.parent / "asap_tram_smpl" / "video_walk_level1_filter_amass.npz") as z:
        poses, trans, betas = z["poses"][:N].astype(float), z["trans"][:N].astype(float), z["betas"]
    betas = np.broadcast_to(np.asarray(betas, float).ravel()[:10], (N, 10)).copy()
    pw, tw = sf.to_frame(poses, trans, axis_conversion("z-up"), np.zeros(3))  # y-up world
    pelvis = tw + smpl.REST_POSITIONS[0]
    centre = np.array([pelvis[:, 0].mean(), 1.2, pelvis[:, 2].mean() + 4.0])
    w = axis_conversion("camera")  # y-up world <-> camera axes (its own inverse)
    pc, tc = sf.to_frame(pw, tw, w, -w @ centre)
    local_c = smpl.pose_matrices(pc)
    f32 = np.float32

    # WHAM
    track = dict(pose=pc.astype(f32), trans=tc.astype(f32), pose_world=pw.astype(f32), trans_world=tw.astype(f32),
                 betas=betas.astype(f32), verts=np.zeros((N, 6890, 3), f32), frame_ids=np.arange(N))
    short = {k: v[20:32] for k, v in track.items()}
    joblib.dump({0: track, 1: short}, HERE / "wham_output.pkl", compress=3)

    # GVHMR
    def group(p, t):
        return {"body_pose": torch.tensor(p[:, 3:66], dtype=torch.float32),
                "global_orient": torch.tensor(p[:, :3], dtype=torch.float32),
                "transl": torch.tensor(t, dtype=torch.float32), "betas": torch.tensor(betas, dtype=torch.float32)}

    k = np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]])
    torch.save({"smpl_params_global": group(pw, tw), "smpl_params_incam": group(pc, tc),
                "K_fullimg": torch.tensor(np.repeat(k[None], N, 0), dtype=torch.float32)},
               HERE / "hmr4d_results.pt")

    # TRAM
    (HERE / "tram" / "hps").mkdir(parents=True, exist_ok=True)
    np.save(HERE / "tram" / "hps" / "hps_track_0.npy",
            {"pred_rotmat": torch.tensor(local_c, dtype=torch.float32),
             "pred_shape": torch.tensor(betas, dtype=torch.float32),
             "pred_trans": torch.tensor(tc[:, None, :], dtype=torch.float32), "frame": torch.arange(N)},
            allow_pickle=True)
    np.save(HERE / "tram" / "camera.npy", {"world_cam_R": np.repeat(w[None], N, 0).astype(f32),
                                           "world_cam_T": np.repeat(centre[None], N, 0).astype(f32),
                                           "img_focal": np.array(1000.0, f32), "img_center": np.array([640.0, 360.0])},
            allow_pickle=True)

    # 4D-Humans / PHALP
    frames = {}
    for t in range(N):
        tid, det, sm, cam = [], [], [], []
        entries = [(7, t not in (40, 41), local_c[t], tc[t])]
        if 10 <= t < 25:  # a second person 1.5 m to the walker's side
            entries.append((3, True, local_c[t], tc[t] + np.array([1.5, 0.0, 0.5])))
        for i, d, lm, tr in entries:
            tid.append(i)
            if d:
                det.append(i)
            sm.append({"global_orient": lm[:1].astype(f32), "body_pose": lm[1:24].astype(f32),
                       "betas": betas[t].astype(f32)})
            cam.append(tr.astype(f32))
        frames[f"{t + 1:06d}.jpg"] = {"time": t, "shot": 0, "frame_path": f"{t + 1:06d}.jpg", "tid": tid,
                                      "tracked_ids": det, "smpl": sm, "camera": cam, "conf": [0.9] * len(tid),
                                      "bbox": [np.array([500.0, 100.0, 200.0, 500.0])] * len(tid),
                                      "3d_joints": [np.zeros((45, 3), f32)] * len(tid),
                                      "2d_joints": [np.zeros(90, f32)] * len(tid), "class_name": [0] * len(tid)}
    joblib.dump(frames, HERE / "demo_walk.pkl", compress=3)

    # HybrIK
    res = {"pred_thetas": local_c.reshape(N, 216).astype(f32), "pred_betas": betas.astype(f32),
           "transl": tc.astype(f32), "transl_camsys": tc.astype(f32), "pred_scores": np.ones((N, 29, 1), f32),
           "pred_xyz_17": np.zeros((N, 17, 3), f32), "bbox": np.tile([500.0, 100.0, 200.0, 500.0], (N, 1)),
           "height": np.full(N, 720), "width": np.full(N, 1280),
           "img_path": np.array([f"{t:06d}.jpg" for t in range(N)])}
    with open(HERE / "res.pk", "wb") as f:
        pickle.dump(res, f)


if __name__ == "__main__":
    main()
