"""trajopt.CleanConfig's documented fields and nested tables; Motion.translated with observations; the structured
notes of the ground resolution (issue #25)."""
from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

import motionfix as mf
import trajopt
from motionfix.options import describe, option_info
from trajopt import CleanConfig, SolverOptions
from trajopt.config import DERIVED
from trajopt.dynamics import CLEAN_MAX_ACCEL_CHANGE, CLEAN_MAX_POSE_CHANGE, DynamicsConfig

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("cls", [CleanConfig, DynamicsConfig])
def test_every_field_says_what_it_does(cls):
    for f in dataclasses.fields(cls):
        info = option_info(f)
        assert info is not None, f"{cls.__name__}.{f.name} has no help"
        assert info.help.replace(" ", "_") != f.name and len(info.help) > len(f.name)
        assert describe(f).startswith(info.help)


def test_defaults_inside_clean_are_the_old_config_from_clean():
    c = CleanConfig(friction=0.6, dynamics_time_limit=5.0, inequality_tolerance=2e-3, max_iterations=50)
    assert c.dynamics_options == DynamicsConfig(mu=0.6, time_limit=5.0, keep_depth=2e-3, rigid_feet=True,
                                                max_pose_change=CLEAN_MAX_POSE_CHANGE,
                                                max_accel_change=CLEAN_MAX_ACCEL_CHANGE)
    assert c.solver == SolverOptions(max_iterations=50)
    # the top-level options keep owning their nested fields through replace()
    assert c.replace(friction=0.3).dynamics_options.mu == 0.3
    assert c.replace(max_iterations=7).solver.max_iterations == 7


def _non_default(value):
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return 0.5 if math.isinf(value) else value * 1.5 + 0.25
    if isinstance(value, tuple):
        return (0.5,)
    if value is None:
        return 0.2
    return value


@pytest.mark.parametrize("table", ["dynamics_options", "solver"])
def test_every_nested_field_is_set_by_the_config_file(tmp_path, table):
    defaults = getattr(CleanConfig(), table)
    for f in dataclasses.fields(defaults):
        if f.name in DERIVED[table] or f.name in ("solver", "flight_fall", "max_flight_share"):
            continue
        value = _non_default(getattr(defaults, f.name))
        try:
            dataclasses.replace(defaults, **{f.name: value})
        except ValueError:
            continue  # out of that field's range: its checks are tested elsewhere
        data = tomllib.loads(CleanConfig().to_toml())  # the file written back, with one field changed
        data[table][f.name] = list(value) if isinstance(value, tuple) else value
        path = tmp_path / f"{f.name}.json"
        path.write_text(json.dumps(data))
        loaded = getattr(CleanConfig.load(path), table)
        assert getattr(loaded, f.name) == value, f.name


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_nested_tables_round_trip(tmp_path, suffix):
    c = CleanConfig(friction=0.5, max_iterations=120,
                    dynamics_options=dataclasses.replace(CleanConfig().dynamics_options, refit_root_sigma=0.2,
                                                         max_pose_change=math.inf, tighten=False),
                    solver=SolverOptions(backtrack=(0.5, 0.1), reuse=3))
    path = c.save(tmp_path / f"c{suffix}")
    assert CleanConfig.load(path) == c
    data = tomllib.loads(path.read_text()) if suffix == ".toml" else json.loads(path.read_text())
    assert data["dynamics_options"]["refit_root_sigma"] == 0.2 and data["solver"]["reuse"] == 3
    assert "mu" not in data["dynamics_options"] and data["friction"] == 0.5


def test_old_files_with_top_level_keys_keep_their_meaning(tmp_path):
    path = tmp_path / "old.toml"
    path.write_text("friction = 0.6\ndynamics_time_limit = 12.0\nmax_iterations = 90\n")
    c = CleanConfig.load(path)
    assert (c.friction, c.dynamics_options.mu, c.dynamics_options.time_limit, c.solver.max_iterations) == (
        0.6, 0.6, 12.0, 90)


@pytest.mark.parametrize("data, words", [
    ({"dynamics_options": {"mux": 1.0}}, ["[dynamics_options]", "'mux'"]),
    ({"solver": {"damp": 1.0}}, ["[solver]", "'damp'"]),
    ({"dynamics_options": {"mu": 0.3}}, ["[dynamics_options]", "'mu'", "'friction'"]),
    ({"solver": {"max_iterations": 3}}, ["[solver]", "'max_iterations'"]),
    ({"solver": {"reuse": "many"}}, ["[solver]", "'reuse'"]),
    ({"dynamics_options": 3}, ["[dynamics_options]"]),
    ({"dynamics_options": {"iterations": 0}}, ["[dynamics_options]", "iterations"]),
])
def test_bad_tables_are_clear_errors(data, words):
    with pytest.raises(ValueError) as e:
        CleanConfig.from_dict(data, source="my.toml")
    for w in ["my.toml"] + words:
        assert w in str(e.value)


def test_translated_moves_the_observations():
    from motionfix.motion import Camera, Observations

    walk = mf.load("example:walk").slice(0, 10)
    pts = np.asarray(walk.kinematics.positions)[:, 1]
    cam = Camera(np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), translation=np.array([0.0, -1.0, 4.0]))
    obs = Observations({"chest": pts}, {"chest": np.ones(10)}, {"chest": cam.project(pts)}, {"chest": np.ones(10)},
                       cam)
    offset = np.array([0.3, -0.2, 0.1])
    moved = walk.replace(observations=obs).translated(offset)
    np.testing.assert_allclose(moved.root_position, walk.root_position + offset)
    np.testing.assert_allclose(moved.observations.points3d["chest"], pts + offset)
    # every moved world point projects to the pixel it had before: the 2D keypoints stay valid
    np.testing.assert_allclose(moved.observations.camera.project(pts + offset), cam.project(pts), atol=1e-9)
    np.testing.assert_array_equal(moved.observations.keypoints2d["chest"], obs.keypoints2d["chest"])
    assert walk.translated(offset).observations.empty


def test_ground_notes_are_typed_and_the_floor_shift_is_a_field():
    from motionfix.contacts import estimate_ground
    from motionfix.figures import _moved_onto_floor

    walk = mf.load("example:walk")
    _, notes = estimate_ground(walk)
    assert [n.kind for n in notes] == ["fitted"] and isinstance(notes[0], str)
    floating = walk.translated([0.0, 0.05, 0.0])
    r = trajopt.clean(floating, CleanConfig(dynamics=False))
    assert r.input_moved_m == pytest.approx(r.motion.metadata["clean"]["input_moved_m"])
    assert -0.06 < r.input_moved_m < -0.04 and _moved_onto_floor(r.motion, r)
    assert r.summary()["input_moved_m"] == r.input_moved_m
    r0 = trajopt.clean(floating, CleanConfig(dynamics=False, ground_height=0.0))
    assert r0.input_moved_m == 0.0 and not _moved_onto_floor(r0.motion, r0)
