"""Readers and retargeting benchmark (issue 3): accuracy of every reader against the shipped humanoid clips, and read
speed side by side with the DeepMimic reader, plus the figures of the real third-party files.

Run from the repository root::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_readers.py

For each of PyBullet's 15 humanoid clips it writes the file a perfect estimator would produce (AMASS ``.npz`` in
z-up, VIBE pickle through a camera 5 m away, VideoPose3D ``.npy``, BVH in cm), reads it back with ``motionfix.load``
and reports the largest joint-angle error (degrees), root path error (cm) and, for VideoPose3D's inverse kinematics,
the mean joint position error relative to the root (mm). The VIBE row with the default focal length shows what a
wrong focal-length assumption does to the root path (depth scales with it). The estimator readers of issue 27 get the
same treatment (WHAM, GVHMR, TRAM, 4D-Humans/PHALP and HybrIK files through their ``synthesize`` helpers, a TRC of
the clip's joint positions), and the real samples of ``tests/data`` are read with their root trust, floor and speed.
Writes ``benchmarks/bench_readers.md`` and ``benchmarks/bench_readers.json``.
"""
from __future__ import annotations

import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DATA = ROOT / "tests" / "data"
CAMERA_CENTRE = np.array([0.5, 1.2, 5.0])
FOCAL, SIZE = 1100.0, (1280.0, 720.0)


def angle_errors(a, b) -> float:
    """Largest rotation difference over root and joints, degrees."""
    from motionfix import rotations as rot

    errs = [rot.geodesic_angle(a.root_rotation, b.root_rotation)]
    for k, v in a.joint_rotations.items():
        w = b.joint_rotations[k]
        errs.append(rot.geodesic_angle(v, w) if v.ndim == 2 else np.abs(v - w))
    return float(np.degrees(np.max(np.concatenate(errs))))


def timed(fn, repeat=3):
    best = np.inf
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return out, best


def main() -> int:
    sys.path.insert(0, str(ROOT))
    import joblib

    import motionfix as mf
    from data_formats import bvh, smpl, vibe, videopose3d

    from data_formats import gvhmr, hybrik, phalp, tram, trc, wham

    try:
        import torch
    except ImportError:  # GVHMR files cannot be written without torch (reading needs none)
        torch = None
    new = ("wham", "gvhmr", "tram", "phalp", "hybrik", "trc")
    rows, timing = [], {k: [] for k in ("deepmimic", "amass", "vibe", "videopose3d", "bvh") + new}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name in mf.example_clips():
            src = mf.example_path(name)
            gt, t_dm = timed(lambda: mf.load(src))
            n = gt.n_frames
            timing["deepmimic"].append(t_dm / n)
            row = {"clip": name, "frames": n}
            # AMASS
            poses, trans = smpl.from_humanoid(gt, world="z-up")
            p = tmp / f"{name}.npz"
            np.savez(p, poses=poses, trans=trans, mocap_framerate=np.array(gt.fps))
            m, t = timed(lambda: mf.load(p))
            timing["amass"].append(t / n)
            row["amass_deg"] = angle_errors(gt, m)
            row["amass_root_cm"] = 100 * float(np.abs(m.root_position - gt.root_position).max())
            # VIBE through a camera, with the focal length given and with the default assumption
            p = tmp / f"{name}_vibe.pkl"
            joblib.dump({1: vibe.synthesize(gt, CAMERA_CENTRE, focal_length=FOCAL, image_size=SIZE)}, p)
            for label, kw in (("given", {"focal_length": FOCAL}), ("default", {})):
                m, t = timed(lambda: mf.load(p, **kw))
                if label == "given":
                    timing["vibe"].append(t / n)
                cam = m.observations.camera
                centre = -cam.rotation.T @ cam.translation
                err = np.linalg.norm((m.root_position - centre) - (gt.root_position - CAMERA_CENTRE), axis=1)
                row[f"vibe_{label}_deg"] = angle_errors(gt, m)
                row[f"vibe_{label}_root_cm"] = 100 * float(err.max())
            # VideoPose3D by inverse kinematics
            p = tmp / f"{name}_3d.npy"
            np.save(p, videopose3d.export_from_motion(gt))
            m, t = timed(lambda: mf.load(p, fps=gt.fps))
            timing["videopose3d"].append(t / n)
            rel0 = gt.kinematics.positions - gt.kinematics.positions[:, :1]
            rel1 = m.kinematics.positions - m.kinematics.positions[:, :1]
            row["vp3d_mpjpe_mm"] = 1000 * float(np.linalg.norm(rel1 - rel0, axis=-1).mean())
            hinges = gt.skeleton.revolute
            row["vp3d_hinge_deg"] = float(np.degrees(max(np.abs(m.joint_rotations[h] - gt.joint_rotations[h]).max()
                                                         for h in hinges)))
            # BVH in cm
            p = bvh.save(gt, tmp / f"{name}.bvh", units="cm")
            m, t = timed(lambda: mf.load(p))
            timing["bvh"].append(t / n)
            row["bvh_exact"] = bool(m.allclose(gt, atol=1e-9))
            # estimator layouts (issue 27): pose and root path (up to the rigid shift the floor choice makes)
            files = {"wham": tmp / f"{name}_wham.pkl", "tram": tmp / name / "hps_track_0.npy",
                     "phalp": tmp / f"{name}_phalp.pkl", "hybrik": tmp / f"{name}_res.pk",
                     "gvhmr": tmp / f"{name}_hmr4d_results.pt", "trc": tmp / f"{name}.trc"}
            joblib.dump({0: wham.synthesize(gt)}, files["wham"], compress=3)
            hps, cam = tram.synthesize(gt)
            (tmp / name).mkdir()
            np.save(files["tram"], hps, allow_pickle=True)
            np.save(tmp / name / "camera.npy", cam, allow_pickle=True)
            joblib.dump(phalp.synthesize(gt), files["phalp"], compress=3)
            joblib.dump(hybrik.synthesize(gt), files["hybrik"])
            if torch is not None:
                g = gvhmr.synthesize(gt)
                torch.save({k: ({kk: torch.tensor(vv) for kk, vv in v.items()} if isinstance(v, dict)
                                else torch.tensor(v)) for k, v in g.items()}, files["gvhmr"])
            else:
                del files["gvhmr"]
            fk = gt.kinematics
            foot = {fp.name: i for i, fp in enumerate(gt.skeleton.foot_points)}
            markers = {"Neck": fk.position("neck")}
            for side, s_ in (("right", "R"), ("left", "L")):
                for j in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist"):
                    markers[f"{s_}{j.capitalize()}"] = fk.position(f"{side}_{j}")
                markers[f"{s_}Heel"] = fk.foot_points[:, foot[f"{side}_heel"]]
                markers[f"{s_}BigToe"] = fk.foot_points[:, foot[f"{side}_toe"]]
            trc.save_markers(files["trc"], markers, gt.fps, units="mm")
            for fmt, p in files.items():
                m, t = timed(lambda: mf.load(p, fps=gt.fps))
                timing[fmt].append(t / n)
                d = m.root_position - gt.root_position
                row[f"{fmt}_deg"] = angle_errors(gt, m) if fmt != "trc" else float(np.degrees(max(
                    np.abs(m.joint_rotations[h] - gt.joint_rotations[h]).max() for h in gt.skeleton.revolute)))
                row[f"{fmt}_root_cm"] = 100 * float(np.abs(d - d.mean(axis=0)).max())
            rows.append(row)
            print(name, {k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)

    real = {}
    s = mf.load(DATA / "smpl_sample" / "sample.pkl")
    real["smpl_sample"] = {k: float(s.metadata["fidelity"][k]) for k in ("mean_deg", "max_deg",
                                                                         "mean_direction_error_deg")}
    real["smpl_sample"]["clamped_frames"] = dict(s.metadata["fidelity"]["clamped_frames"])
    c = mf.load(DATA / "cmu_walk" / "02_01_first180.bvh")
    fk = c.kinematics
    horiz = c.root_position[:, [0, 2]]
    real["cmu_walk"] = {k: float(c.metadata["fidelity"][k]) for k in ("mean_deg", "max_deg",
                                                                      "mean_direction_error_deg")}
    real["cmu_walk"].update(speed_m_per_s=float(np.linalg.norm(horiz[-1] - horiz[0]) / c.duration),
                            median_lowest_foot_cm=100 * float(np.median(fk.foot_points[..., 1].min(axis=1))),
                            median_root_height_m=float(np.median(c.root_position[:, 1])))

    for label, path in (("motionbert_cycling", DATA / "motionbert_cycling" / "X3D_unsmoothed.npy"),
                        ("mhformer_turnbody", DATA / "mhformer_turnbody" / "output_keypoints_3d.npz"),
                        ("opencap_walk", DATA / "opencap_walk" / "walk_first120.trc"),
                        ("pose2sim_balancing", DATA / "pose2sim_balancing" / "S00_P00_T01_BalancingTrial_0-100.trc"),
                        ("estimator_layouts/wham", DATA / "estimator_layouts" / "wham_output.pkl"),
                        ("estimator_layouts/gvhmr", DATA / "estimator_layouts" / "hmr4d_results.pt"),
                        ("estimator_layouts/tram", DATA / "estimator_layouts" / "tram" / "hps" / "hps_track_0.npy"),
                        ("estimator_layouts/phalp", DATA / "estimator_layouts" / "demo_walk.pkl"),
                        ("estimator_layouts/hybrik", DATA / "estimator_layouts" / "res.pk")):
        m, t = timed(lambda: mf.load(path))
        fk = m.kinematics
        horiz = m.root_position[:, [0, 2]]
        real[label] = {"format": m.metadata["format"], "root": m.metadata["root"], "frames": m.n_frames,
                       "read_ms": round(1000 * t, 2),
                       "median_lowest_foot_cm": round(100 * float(np.median(fk.foot_points[..., 1].min(axis=1))), 2),
                       "median_root_height_m": round(float(np.median(m.root_position[:, 1])), 3),
                       "speed_m_per_s": round(float(np.linalg.norm(horiz[-1] - horiz[0]) / m.duration), 3),
                       "clamped_frames": dict(m.metadata["fidelity"]["clamped_frames"])}
    from data_formats import alphapose

    k, t = timed(lambda: alphapose.load(DATA / "alphapose_halpe" / "alphapose-results.json"))
    real["alphapose_halpe"] = {"model": k.model, "frames": k.n_frames, "read_ms": round(1000 * t, 2),
                               "frames_with_person": int((k.confidence.sum(axis=1) > 0).sum()),
                               "tracks": k.metadata["tracks"]}

    ratios = {k: float(np.mean(v) / np.mean(timing["deepmimic"])) for k, v in timing.items()}
    per_frame_us = {k: 1e6 * float(np.mean(v)) for k, v in timing.items()}
    out = {"machine": platform.platform(), "python": platform.python_version(), "rows": rows, "real_files": real,
           "read_time_per_frame_us": per_frame_us, "read_time_ratio_to_deepmimic": ratios}
    (HERE / "bench_readers.json").write_text(json.dumps(out, indent=2))

    cols = ["clip", "frames", "amass_deg", "amass_root_cm", "vibe_given_deg", "vibe_given_root_cm",
            "vibe_default_root_cm", "vp3d_mpjpe_mm", "vp3d_hinge_deg", "bvh_exact"]
    lines = ["# Readers and retargeting benchmark", "",
             "Perfect-estimator files written from each shipped humanoid clip and read back with `motionfix.load`.",
             "Angles: largest error over all joints and frames (degrees). Root: largest root path error (cm); VIBE's",
             "relative to the camera. `vibe_default`: focal length not given (image diagonal assumed, the true one is",
             f"{FOCAL:g} px), so depth and the root path scale with the wrong assumption. VideoPose3D: mean per-joint",
             "position error relative to the root (mm) and largest hinge angle error (degrees) after IK.", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
    cols2 = ["clip"] + [f"{f}_{q}" for f in new for q in ("deg", "root_cm") if f"{f}_{q}" in rows[0]]
    lines += ["", "Estimator layouts (issue 27), perfect files from the same clips: largest angle error (degrees; TRC:",
              "largest hinge error after IK) and largest root path error after removing the mean offset (cm; the",
              "readers put the floor under the lowest foot point and camera-frame readers place the body relative",
              "to the camera). The degrees on dance_b, getup_facedown, spin and spinkick are those clips' own hinge",
              "angles beyond the humanoid's limits, clamped by every reader (the AMASS column above shows the same).",
              "", "| " + " | ".join(cols2) + " |", "|" + "---|" * len(cols2)]
    for r in rows:
        lines.append("| " + " | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols2)
                     + " |")
    lines += ["", "Read time per frame, measured side by side in this run (best of 3 per file), and as a ratio to the",
              "DeepMimic `.txt` reader:", "", "| reader | us per frame | ratio to deepmimic |", "|---|---:|---:|"]
    lines += [f"| {k} | {per_frame_us[k]:.0f} | {ratios[k]:.2f} |" for k in timing]
    lines += ["", "Real third-party files (`tests/data`):", "", "```", json.dumps(real, indent=2), "```", "",
              f"Machine: {platform.platform()}, Python {platform.python_version()}."]
    (HERE / "bench_readers.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
