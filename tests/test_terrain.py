"""trajopt.terrain: mesh grounds from trimesh (analytic stairs and slopes, file round trips, bad meshes)."""
from __future__ import annotations

import numpy as np
import pytest

import motionfix as mf
from motionfix.contacts import detect_contacts
from motionfix.errors import FormatError
from motionfix.ground import PlaneGround
from trajopt.terrain import MeshGround, load_terrain, slope, stairs


def test_stairs_heights_and_normals_are_analytic():
    g = MeshGround(stairs(steps=3, rise=0.15, run=0.3, start=0.5))
    x = np.array([0.0, 0.2, 0.65, 0.95, 1.25, 1.8])
    z = np.linspace(-0.8, 0.8, len(x))
    np.testing.assert_allclose(g.height(np.stack([x, z], axis=1)), [0.0, 0.0, 0.15, 0.30, 0.45, 0.45], atol=1e-9)
    np.testing.assert_allclose(g.normal(np.stack([x, z], axis=1)), np.tile([0.0, 1.0, 0.0], (len(x), 1)), atol=1e-9)
    pts = np.array([[0.65, 0.10, 0.0], [0.95, 0.35, 0.0]])
    np.testing.assert_allclose(g.signed_distance(pts), [-0.05, 0.05], atol=1e-9)  # penetration is negative
    assert g.watertight


def test_stairs_along_z():
    g = MeshGround(stairs(steps=2, rise=0.2, run=0.4, start=0.5, direction=2))
    np.testing.assert_allclose(g.height(np.array([[0.0, 0.2], [0.0, 0.7], [0.3, 1.1]])), [0.0, 0.2, 0.4], atol=1e-9)


@pytest.mark.parametrize("axis", [0, 2])
def test_slope_equals_the_tilted_plane(axis):
    angle = np.deg2rad(12.0)
    g = MeshGround(slope(angle, size=4.0, axis=axis, height=0.1))
    n = np.zeros(3)
    n[axis] = -np.sin(angle)
    n[1] = np.cos(angle)
    plane = PlaneGround((0.0, 0.1, 0.0), n)
    xz = np.random.default_rng(0).uniform(-1.9, 1.9, size=(50, 2))
    np.testing.assert_allclose(g.height(xz), plane.height(xz), atol=1e-9)
    np.testing.assert_allclose(g.normal(xz), plane.normal(xz), atol=1e-9)
    assert g.height(xz[:7].reshape(7, 1, 2)).shape == (7, 1)
    assert not g.watertight and any("watertight" in s for s in g.notes)


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".glb", ".off"])
def test_file_round_trip(tmp_path, suffix):
    mesh = stairs(steps=2, rise=0.1, run=0.25)
    path = tmp_path / f"stairs{suffix}"
    mesh.export(path)
    g = load_terrain(path)
    xz = np.array([[0.0, 0.0], [0.6, 0.3], [0.9, -0.3], [1.5, 0.0]])
    np.testing.assert_allclose(g.height(xz), MeshGround(mesh).height(xz), atol=1e-6)
    assert g.describe()["kind"] == "mesh" and g.describe()["faces"] > 0


def test_z_up_file_and_scale(tmp_path):
    import trimesh

    mesh = slope(np.deg2rad(10.0), size=4.0)
    z_up = mesh.copy()
    z_up.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1.0, 0.0, 0.0]))  # y-up -> z-up
    z_up.apply_scale(1000.0)  # millimetres
    path = tmp_path / "slope_mm.stl"
    z_up.export(path)
    g = MeshGround.load(path, z_up=True, scale=0.001)
    xz = np.array([[0.5, 0.2], [-1.0, 1.0]])
    np.testing.assert_allclose(g.height(xz), np.tan(np.deg2rad(10.0)) * xz[:, 0], atol=1e-6)


def test_points_off_the_mesh():
    g = MeshGround(slope(0.0, size=1.0), source="small.obj")
    with pytest.raises(ValueError, match=r"small.obj: no terrain face under 1 of 2 points.*\(3.000, 0.000\)"):
        g.height(np.array([[0.0, 0.0], [3.0, 0.0]]))
    with pytest.raises(ValueError, match="no terrain face"):
        g.normal(np.array([[3.0, 0.0]]))
    lenient = MeshGround(slope(0.0, size=1.0), on_miss="nan")
    h = lenient.height(np.array([[0.0, 0.0], [3.0, 0.0]]))
    assert h[0] == pytest.approx(0.0) and np.isnan(h[1])
    np.testing.assert_array_equal(g.covers(np.array([[0.0, 0.0], [3.0, 0.0]])), [True, False])
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        g.height(np.zeros(3))


def test_bad_meshes(tmp_path):
    import trimesh

    with pytest.raises(FileNotFoundError):
        MeshGround.load(tmp_path / "missing.obj")
    empty = tmp_path / "empty.obj"
    empty.write_text("")
    with pytest.raises(FormatError, match="empty"):
        MeshGround.load(empty)
    garbage = tmp_path / "garbage.glb"
    garbage.write_bytes(b"not a gltf file at all")
    with pytest.raises(FormatError, match="garbage.glb"):
        MeshGround.load(garbage)
    points = tmp_path / "points.obj"
    points.write_text("v 0 0 0\nv 1 0 0\nv 0 0 1\n")
    with pytest.raises(FormatError):
        MeshGround.load(points)
    wrong = tmp_path / "terrain.txt"
    wrong.write_text("v 0 0 0\n")
    with pytest.raises(FormatError, match="unsupported"):
        MeshGround.load(wrong)
    wall = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], faces=[[0, 1, 2], [0, 2, 3]])
    with pytest.raises(FormatError, match="nothing to stand on"):
        MeshGround(wall)
    with pytest.raises(FormatError, match="no faces"):
        MeshGround(trimesh.Trimesh(vertices=np.zeros((3, 3)), faces=np.zeros((0, 3), int)))
    with pytest.raises(ValueError, match="on_miss"):
        MeshGround(slope(), on_miss="ignore")


def test_contacts_and_penetration_against_a_flat_mesh_match_the_plane(walk):
    from motionfix.metrics import evaluate

    flat = MeshGround(slope(0.0, size=20.0, height=0.0084))
    plane = PlaneGround.flat(0.0084)
    a = detect_contacts(walk, flat)
    b = detect_contacts(walk, plane)
    np.testing.assert_array_equal(a.mask, b.mask)
    ea = evaluate(walk, contacts=a, ground=flat)
    eb = evaluate(walk, contacts=b, ground=plane)
    for key in ("penetration_mean_mm", "foot_skating_mm_per_frame", "dynamics_residual_bw"):
        if key in eb:
            assert ea[key] == pytest.approx(eb[key], abs=1e-6), key


def test_stair_penetration_is_measured_against_the_steps():
    # a point standing on the first step is level with it; the same point over the floor floats 0.15 m above it
    g = MeshGround(stairs(steps=1, rise=0.15, run=0.3, start=0.5))
    pts = np.array([[0.65, 0.15, 0.0], [0.2, 0.15, 0.0], [0.65, 0.05, 0.0]])
    np.testing.assert_allclose(g.signed_distance(pts), [0.0, 0.15, -0.10], atol=1e-9)
    assert mf.UP_AXIS == 1


def test_clean_cli_with_terrain(tmp_path, capsys):
    import json

    from motionfix.app.cli import main

    flat = tmp_path / "floor.obj"
    slope(0.0, size=30.0).export(flat)
    out = tmp_path / "walk.txt"
    assert main(["clean", "example:walk", "-o", str(out), "--terrain", str(flat), "--friction", "0.6",
                 "--quiet"]) == 0
    summary = json.loads((tmp_path / "walk.txt.clean.json").read_text())
    assert summary["ground"]["kind"] == "mesh" and summary["config"]["friction"] == 0.6
    assert summary["dynamics"]["status"] in ("converged", "infeasible")
    assert summary["dynamics"]["residual_bw"] <= summary["dynamics"]["input_residual_bw"]
    # --no-dynamics skips the stage; a terrain with no faces under the feet is a one-line error (exit 1)
    assert main(["clean", "example:walk", "-o", str(tmp_path / "k.txt"), "--no-dynamics", "--quiet"]) == 0
    assert json.loads((tmp_path / "k.txt.clean.json").read_text())["dynamics"] is None
    far = tmp_path / "far.obj"
    slope(0.0, size=1.0).apply_translation([50.0, 0.0, 0.0]).export(far)
    capsys.readouterr()
    assert main(["clean", "example:walk", "-o", str(tmp_path / "x.txt"), "--terrain", str(far)]) == 1
    assert "no terrain face under" in capsys.readouterr().err
    assert not (tmp_path / "x.txt").exists()
