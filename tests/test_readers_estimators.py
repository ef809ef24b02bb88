"""SMPL-based estimator readers (WHAM, GVHMR, TRAM, 4D-Humans/PHALP, HybrIK): layout fixtures built from a real
TRAM estimate (tests/data/estimator_layouts, see make_fixtures.py), exact round trips from shipped clips, content
sniffing, root trust, and bad input (missing keys, wrong shapes, empty tracks, pickled code)."""
from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import motionfix as mf
from data_formats import find_format, gvhmr, hybrik, phalp, tram, wham
from motionfix.errors import FormatError, UnsafePickleError

DATA = Path(__file__).parent / "data"
E = DATA / "estimator_layouts"
FIXTURES = {
    "wham": (E / "wham_output.pkl", "world"),
    "gvhmr": (E / "hmr4d_results.pt", "world"),
    "tram": (E / "tram" / "hps" / "hps_track_0.npy", "world"),
    "phalp": (E / "demo_walk.pkl", "camera"),
    "hybrik": (E / "res.pk", "camera"),
}


class Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


def head_position(m: mf.Motion) -> np.ndarray:
    """A head-top point 20 cm above the neck joint in the neck link's frame."""
    return m.kinematics.transform_points("neck", np.array([[0.0, 0.2, 0.0]]))[:, 0]


def assert_upright_on_ground(m: mf.Motion, *, max_speed: float = 3.0, median_foot: float = 0.1):
    fk = m.kinematics
    pelvis = fk.position("root")
    assert (head_position(m)[:, 1] > pelvis[:, 1] + 0.3).mean() > 0.95, "head above the pelvis"
    low = fk.foot_points[..., 1].min(axis=1)
    assert abs(np.percentile(low, 5)) < 0.02 and np.median(low) < median_foot, "feet near y = 0"
    assert 0.5 < np.median(pelvis[:, 1]) < 1.2, "pelvis at standing height"
    speed = np.linalg.norm(np.diff(m.root_position[:, [0, 2]], axis=0), axis=1) * m.fps
    assert np.median(speed) < max_speed, "plausible horizontal speed"


@pytest.mark.parametrize("fmt", sorted(FIXTURES))
def test_fixture_is_sniffed_read_upright_and_trusted_as_stated(fmt):
    path, root = FIXTURES[fmt]
    assert find_format(path) == fmt
    m = mf.load(path)
    assert m.metadata["format"] == fmt and m.metadata["root"] == root and m.n_frames == 90 and m.fps == 30
    assert len(m.metadata["betas"]) == 10 and any("betas" in a for a in m.metadata["assumptions"])
    assert_upright_on_ground(m)


def test_all_layouts_give_the_same_motion():
    """The fixtures hold one estimate in five layouts and two frames: the readers agree on the pose and, up to a
    rigid horizontal shift, on the root path."""
    ref = mf.load(FIXTURES["wham"][0])
    for fmt, (path, _) in FIXTURES.items():
        for kw in ({}, {"frame": "camera"}) if fmt in ("wham", "gvhmr") else ({},):
            m = mf.load(path, **kw)
            ok = m.confidence > 0
            for k in ref.skeleton.revolute:
                np.testing.assert_allclose(m.joint_rotations[k][ok], ref.joint_rotations[k][ok], atol=1e-4)
            d = m.root_position - ref.root_position
            np.testing.assert_allclose(d[ok] - d[ok].mean(axis=0), 0.0, atol=2e-4)
            assert abs(d[:, 1].mean()) < 1e-3


def test_phalp_gaps_and_track_choice():
    m = mf.load(FIXTURES["phalp"][0])
    assert m.metadata["track"] == "7" and list(np.flatnonzero(m.confidence == 0)) == [40, 41]
    other = mf.load(FIXTURES["phalp"][0], track=3)
    assert other.n_frames == 15 and other.metadata["track"] == "3"
    with pytest.raises(FormatError, match="no track 5"):
        mf.load(FIXTURES["phalp"][0], track=5)


def test_wham_tracks_frames_and_vertices_not_loaded():
    tracks = wham.read_tracks(FIXTURES["wham"][0])
    assert tracks[0]["verts"] is None and tracks[0]["pose"].shape == (90, 72)
    m = mf.load(FIXTURES["wham"][0], track="1")
    assert m.n_frames == 12 and m.metadata["track"] == "1"
    cam = mf.load(FIXTURES["wham"][0], frame="camera")
    assert cam.metadata["root"] == "camera" and cam.metadata["frame"] == "camera"
    with pytest.raises(ValueError, match="frame"):
        mf.load(FIXTURES["wham"][0], frame="sky")


def test_tram_without_camera_file_reads_the_camera_frame(tmp_path):
    p = tmp_path / "hps_track_0.npy"
    p.write_bytes(FIXTURES["tram"][0].read_bytes())
    m = mf.load(p)
    assert m.metadata["root"] == "camera" and any("camera.npy" in w for w in m.metadata["warnings"])
    assert_upright_on_ground(m)
    w = mf.load(p, camera=E / "tram" / "camera.npy")
    assert w.metadata["root"] == "world"


@pytest.mark.parametrize("clip", ["walk", "jump"])
def test_round_trips_from_shipped_clips(tmp_path, clip):
    import joblib

    m = mf.load(f"example:{clip}")
    joblib.dump({0: wham.synthesize(m)}, tmp_path / "w.pkl", compress=3)
    h, c = tram.synthesize(m)
    (tmp_path / "t").mkdir()
    np.save(tmp_path / "t" / "hps_track_0.npy", h, allow_pickle=True)
    np.save(tmp_path / "t" / "camera.npy", c, allow_pickle=True)
    joblib.dump(phalp.synthesize(m), tmp_path / "p.pkl")
    with open(tmp_path / "res.pk", "wb") as f:
        pickle.dump(hybrik.synthesize(m, quaternions=clip == "jump"), f)
    for p, kw in ((tmp_path / "w.pkl", {}), (tmp_path / "w.pkl", {"frame": "camera"}),
                  (tmp_path / "t" / "hps_track_0.npy", {}), (tmp_path / "p.pkl", {}), (tmp_path / "res.pk", {})):
        out = mf.load(p, fps=m.fps, **kw)
        for k in m.skeleton.revolute:
            np.testing.assert_allclose(out.joint_rotations[k], m.joint_rotations[k], atol=1e-5)
        d = out.root_position - m.root_position
        np.testing.assert_allclose(d - d.mean(axis=0), 0.0, atol=1e-4)


def test_gvhmr_round_trip_and_no_torch_import(tmp_path):
    torch = pytest.importorskip("torch")
    m = mf.load("example:run")
    g = gvhmr.synthesize(m)
    t = {k: ({kk: torch.tensor(vv) for kk, vv in v.items()} if isinstance(v, dict) else torch.tensor(v))
         for k, v in g.items()}
    torch.save(t, tmp_path / "hmr4d_results.pt")
    out = mf.load(tmp_path / "hmr4d_results.pt", fps=m.fps)
    assert out.metadata["focal_length_px"] == 1000.0
    for k in m.skeleton.revolute:
        np.testing.assert_allclose(out.joint_rotations[k], m.joint_rotations[k], atol=1e-5)
    code = ("import sys, motionfix as mf; "
            f"mf.load({str(FIXTURES['gvhmr'][0])!r}); mf.load({str(FIXTURES['tram'][0])!r}); "
            "assert 'torch' not in sys.modules, 'torch imported'")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1]))
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=120)


# ---- bad input -----------------------------------------------------------------------------------------------------

def _wham_track(n=10):
    return dict(pose=np.zeros((n, 72)), trans=np.zeros((n, 3)), pose_world=np.zeros((n, 72)),
                trans_world=np.zeros((n, 3)), betas=np.zeros((n, 10)), frame_ids=np.arange(n))


@pytest.mark.parametrize("tracks, message, field", [
    ({}, "no tracks", None),
    ({0: {**_wham_track(), "pose_world": np.zeros((10, 69))}}, "wrong shape", "0.pose_world"),
    ({0: {k: v for k, v in _wham_track().items() if k != "trans_world"}}, "missing field", "0.trans_world"),
    ({0: {**_wham_track(), "frame_ids": np.array([0, 1, 2, 2, 4, 5, 6, 7, 8, 9])}}, "increasing", "0.frame_ids"),
    ({0: {**_wham_track(0)}}, "no frames", "0.pose_world"),
    ({0: {**_wham_track(), "trans_world": np.full((10, 3), np.nan)}}, "non-finite", "0.trans_world"),
])
def test_bad_wham_files(tmp_path, tracks, message, field):
    import joblib

    p = tmp_path / "wham_output.pkl"
    joblib.dump(tracks, p)
    with pytest.raises(FormatError, match=message) as e:
        wham.load(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)
    if field:
        assert e.value.field == field


def test_pickled_code_is_refused_in_every_estimator_file(tmp_path):
    import joblib

    joblib.dump({0: {**_wham_track(), "pose_world": Evil()}}, tmp_path / "wham_output.pkl", compress=3)
    frames = phalp.synthesize(mf.load("example:walk"))
    next(iter(frames.values()))["smpl"][0]["betas"] = Evil()
    joblib.dump(frames, tmp_path / "demo.pkl")
    with open(tmp_path / "res.pk", "wb") as f:
        pickle.dump({"pred_thetas": Evil()}, f)
    np.save(tmp_path / "hps_track_0.npy", {"pred_rotmat": Evil()}, allow_pickle=True)
    for name, module in (("wham_output.pkl", wham), ("demo.pkl", phalp), ("res.pk", hybrik),
                         ("hps_track_0.npy", tram)):
        with pytest.raises(UnsafePickleError, match="system"):
            module.load(tmp_path / name)
    torch = pytest.importorskip("torch")
    torch.save({"smpl_params_global": {"body_pose": Evil()}}, tmp_path / "hmr4d_results.pt")
    with pytest.raises(UnsafePickleError, match="system"):
        mf.load(tmp_path / "hmr4d_results.pt")


def test_bad_gvhmr_tram_phalp_hybrik_files(tmp_path):
    import joblib
    import zipfile

    # GVHMR: not an archive, missing group, wrong shape
    (tmp_path / "a.pt").write_bytes(b"not a zip at all")
    with pytest.raises(FormatError, match="not a torch.save zip"):
        mf.load(tmp_path / "a.pt")
    with zipfile.ZipFile(FIXTURES["gvhmr"][0]) as z, zipfile.ZipFile(tmp_path / "b.pt", "w") as out:
        for n in z.namelist():
            if not n.endswith("data.pkl"):
                out.writestr(n, z.read(n))
    with pytest.raises(FormatError, match="data.pkl"):
        mf.load(tmp_path / "b.pt", format="gvhmr")
    with pytest.raises(FormatError, match="missing group") as e:
        _gvhmr_without(tmp_path)
    assert e.value.field == "smpl_params_global"
    # TRAM: wrong rotations, frames outside the camera's
    h, c = tram.synthesize(mf.load("example:walk"))
    np.save(tmp_path / "hps_track_1.npy", {**h, "pred_rotmat": h["pred_rotmat"][:, :20]}, allow_pickle=True)
    with pytest.raises(FormatError, match="wrong shape") as e:
        tram.load(tmp_path / "hps_track_1.npy")
    assert e.value.field == "pred_rotmat"
    np.save(tmp_path / "hps_track_2.npy", {**h, "pred_rotmat": 2 * h["pred_rotmat"]}, allow_pickle=True)
    with pytest.raises(FormatError, match="not a rotation"):
        tram.load(tmp_path / "hps_track_2.npy")
    np.save(tmp_path / "camera.npy", {k: v[:5] if np.ndim(v) else v for k, v in c.items()}, allow_pickle=True)
    np.save(tmp_path / "hps_track_3.npy", h, allow_pickle=True)
    with pytest.raises(FormatError, match="outside the camera"):
        tram.load(tmp_path / "hps_track_3.npy")
    # PHALP: nobody tracked, entries missing
    joblib.dump({"000001.jpg": {"time": 0, "tid": [], "tracked_ids": [], "smpl": [], "camera": []}},
                tmp_path / "empty.pkl")
    with pytest.raises(FormatError, match="nobody tracked"):
        mf.load(tmp_path / "empty.pkl")
    frames = phalp.synthesize(mf.load("example:walk"))
    del next(iter(frames.values()))["camera"]
    joblib.dump(frames, tmp_path / "nocam.pkl")
    with pytest.raises(FormatError, match="entry per track") as e:
        phalp.load(tmp_path / "nocam.pkl")
    assert e.value.field == "0.camera"
    # HybrIK: wrong width, missing transl
    for d, message in (({"pred_thetas": np.zeros((5, 100)), "transl": np.zeros((5, 3))}, "wrong shape"),
                       ({"pred_thetas": np.tile(np.eye(3).ravel(), (5, 24))}, "missing field")):
        with open(tmp_path / "res.pk", "wb") as f:
            pickle.dump(d, f)
        with pytest.raises(FormatError, match=message):
            mf.load(tmp_path / "res.pk")


def _gvhmr_without(tmp_path):
    torch = pytest.importorskip("torch")
    torch.save({"smpl_params_incam": {"body_pose": torch.zeros(3, 63)}}, tmp_path / "c.pt")
    return mf.load(tmp_path / "c.pt")


@pytest.mark.parametrize("dynamics", [False, True])
def test_clean_converges_on_the_estimate(dynamics):
    import trajopt

    m = mf.load(FIXTURES["tram"][0])
    r = trajopt.clean(m, trajopt.CleanConfig(dynamics=dynamics))
    assert r.status == "converged"
    assert_upright_on_ground(r.motion)


@pytest.mark.parametrize("compress", [0, 3, ("gzip", 3), ("lzma", 3), ("xz", 3), ("bz2", 3)])
def test_wham_long_tracks_are_sniffed_in_every_joblib_container(tmp_path, compress):
    """``pose_world`` follows the camera-frame arrays: beyond the first 64 KB of a long track."""
    import joblib

    m = mf.load("example:cartwheel")  # 164 frames: pose and trans alone fill 97 KB
    p = tmp_path / "wham_output.pkl"
    joblib.dump({0: wham.synthesize(m)}, p, compress=compress)
    assert find_format(p) == "wham"
    assert mf.load(p, fps=m.fps).n_frames == m.n_frames


def test_tram_is_sniffed_past_tensors_stored_before_pred_rotmat(tmp_path):
    """TRAM's VIMO writes pred_cam and pred_pose before pred_rotmat: the key lies far beyond the first bytes."""
    h, c = tram.synthesize(mf.load("example:walk"))
    big = {"pred_cam": np.zeros((4000, 3)), "pred_pose": np.zeros((4000, 24, 3, 3)), **h}
    (tmp_path / "hps").mkdir()
    np.save(tmp_path / "hps" / "hps_track_0.npy", big, allow_pickle=True)
    np.save(tmp_path / "camera.npy", c, allow_pickle=True)
    assert find_format(tmp_path / "hps" / "hps_track_0.npy") == "tram"
    assert mf.load(tmp_path / "hps" / "hps_track_0.npy").metadata["root"] == "world"


def _body_model(path: Path) -> Path:
    """A toy SMPL body model whose 'vertices' are the joints: beta 0 grows the body about the pelvis by 10 %."""
    from data_formats import smpl

    rest = np.array(smpl.REST_POSITIONS)
    shapedirs = np.zeros((24, 3, 10))
    shapedirs[..., 0] = 0.1 * (rest - rest[0])
    np.savez(path, v_template=rest, shapedirs=shapedirs, J_regressor=np.eye(24))
    return path


def test_betas_change_the_rest_skeleton_with_a_body_model(tmp_path):
    import joblib

    from data_formats import smpl

    walk = mf.load("example:walk")
    model = _body_model(tmp_path / "SMPL_NEUTRAL.npz")
    t = wham.synthesize(walk)
    j0 = smpl.REST_POSITIONS[0]
    big = dict(t, betas=np.tile(np.eye(10)[0], (walk.n_frames, 1)),  # a body 10 % larger in every bone
               trans_world=1.1 * (t["trans_world"] + j0) - j0, trans=1.1 * (t["trans"] + j0) - j0)
    joblib.dump({0: big}, tmp_path / "wham_output.pkl")
    shaped = mf.load(tmp_path / "wham_output.pkl", body_model=model)
    neutral = mf.load(tmp_path / "wham_output.pkl")
    assert any("SMPL_NEUTRAL.npz" in a for a in shaped.metadata["assumptions"])
    for m in (shaped, neutral):
        for k in walk.skeleton.revolute:
            np.testing.assert_allclose(m.joint_rotations[k], walk.joint_rotations[k], atol=1e-9)
    path = walk.root_position[:, [0, 2]] - walk.root_position[0, [0, 2]]
    np.testing.assert_allclose(shaped.root_position[:, [0, 2]] - shaped.root_position[0, [0, 2]], path, atol=1e-9)
    # without the body model the larger person's stride is read 10 % too long (up to the hips' offset from the
    # pelvis, which the neutral skeleton does not scale)
    np.testing.assert_allclose(neutral.root_position[:, [0, 2]] - neutral.root_position[0, [0, 2]], 1.1 * path,
                               atol=0.005)
    assert np.abs(neutral.root_position[-1, [0, 2]] - neutral.root_position[0, [0, 2]]).max() > 1.09 * np.abs(
        path[-1]).max()
    # zero betas with the body model: the neutral reading
    joblib.dump({0: t}, tmp_path / "zero.pkl")
    assert mf.load(tmp_path / "zero.pkl", format="wham", body_model=model).allclose(
        mf.load(tmp_path / "zero.pkl", format="wham"), atol=1e-9)
    np.savez(tmp_path / "bad.npz", v_template=np.zeros((5, 3)), shapedirs=np.zeros((5, 3, 10)))
    with pytest.raises(FormatError, match="missing body-model") as e:
        mf.load(tmp_path / "zero.pkl", format="wham", body_model=tmp_path / "bad.npz")
    assert e.value.field == "J_regressor"


def test_real_jump_estimate_in_the_tram_layout_cleans_with_dynamics(tmp_path):
    """ASAP's unfiltered TRAM estimate of a jump (AMASS layout, z up) rewritten as TRAM's own files (camera frame +
    camera.npy): read upright on the ground, and the full clean converges through its flight phase."""
    import trajopt

    from data_formats import smpl, smpl_family as sf
    from motionfix.retarget import axis_conversion

    with np.load(DATA / "asap_tram_smpl" / "video_Kobe_level1_amass.npz") as z:
        poses, trans = z["poses"].astype(float), z["trans"].astype(float)
    n = len(poses)
    pw, tw = sf.to_frame(poses, trans, axis_conversion("z-up"), np.zeros(3))
    centre = np.array([0.0, 1.3, 5.0])
    w = axis_conversion("camera")
    pc, tc = sf.to_frame(pw, tw, w, -w @ centre)
    (tmp_path / "hps").mkdir()
    np.save(tmp_path / "hps" / "hps_track_0.npy", {"pred_rotmat": smpl.pose_matrices(pc), "pred_shape": np.zeros(
        (n, 10)), "pred_trans": tc[:, None], "frame": np.arange(n)}, allow_pickle=True)
    np.save(tmp_path / "camera.npy", {"world_cam_R": np.repeat(w[None], n, 0),
                                      "world_cam_T": np.repeat(centre[None], n, 0)}, allow_pickle=True)
    m = mf.load(tmp_path / "hps" / "hps_track_0.npy")
    assert m.metadata["root"] == "world" and m.n_frames == n
    low = m.kinematics.foot_points[..., 1].min(axis=1)
    assert abs(np.percentile(low, 5)) < 0.02 and low.max() > 0.2  # on the ground, then airborne
    assert (head_position(m)[:, 1] > m.kinematics.position("root")[:, 1] + 0.3).all()
    r = trajopt.clean(m)
    assert r.status == "converged"
