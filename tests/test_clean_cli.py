"""``motionfix clean``: files written (motion, resolved config, summary), options and config files, refusal to write
an unconverged solve, and input protection."""
from __future__ import annotations

import json

import numpy as np
import pytest

import motionfix as mf
from motionfix.app.cli import main
from trajopt.config import CleanConfig


@pytest.fixture(scope="module")
def noisy_file(tmp_path_factory, walk):
    from motionfix.noise import corrupt
    from motionfix.resample import resample

    path = tmp_path_factory.mktemp("clean") / "noisy.txt"
    mf.save(corrupt(resample(walk, 30.0), seed=2), path)
    return path


def test_help(capsys):
    with pytest.raises(SystemExit) as e:
        main(["clean", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for flag in ("--output", "--config", "--allow-unconverged", "--accel-sigma", "--no-stance", "--contacts",
                 "--soft-stance-sigma", "--soft-stance-height", "--soft-stance-speed"):
        assert flag in out


def test_clean_writes_motion_config_and_summary(noisy_file, tmp_path, capsys):
    out = tmp_path / "clean.txt"
    assert main(["clean", str(noisy_file), "-o", str(out), "--accel-sigma", "3.0"]) == 0
    printed = capsys.readouterr().out
    assert "converged" in printed
    cleaned = mf.load(out)
    noisy = mf.load(noisy_file)
    assert cleaned.n_frames == noisy.n_frames
    assert cleaned.kinematics.lowest_points.min() > -1e-3
    config = CleanConfig.load(out.with_name(out.name + ".config.toml"))
    assert config.accel_sigma == 3.0 and config.rotation_sigma == CleanConfig().rotation_sigma
    summary = json.loads(out.with_name(out.name + ".clean.json").read_text())
    assert summary["status"] == "converged" and summary["written_unconverged"] is False
    assert summary["frames"] == noisy.n_frames
    assert summary["constraint_violations"]["stance"] <= summary["constraint_tolerance"]
    assert "rotation_fidelity" in summary["objective"]
    # the same clean in-process gives the same motion (the CLI adds nothing of its own)
    import trajopt

    direct = trajopt.clean(noisy, config).motion
    np.testing.assert_allclose(cleaned.to_array(), direct.to_array(), atol=1e-9)


def test_config_file_and_override(noisy_file, tmp_path):
    cfg = tmp_path / "my.toml"
    CleanConfig(accel_sigma=2.0, jerk_sigma=0.0, max_iterations=60).save(cfg)
    out = tmp_path / "o.txt"
    assert main(["clean", str(noisy_file), "-o", str(out), "--config", str(cfg), "--max-iterations", "70",
                 "--quiet"]) == 0
    resolved = CleanConfig.load(out.with_name(out.name + ".config.toml"))
    assert resolved.accel_sigma == 2.0 and resolved.max_iterations == 70


def test_soft_stance_options(noisy_file, tmp_path):
    """``--soft-stance-sigma 0`` switches the soft lock off (no such objective term); the default has it on."""
    runs = {}
    for name, extra in (("off", ["--soft-stance-sigma", "0"]), ("on", [])):
        out = tmp_path / f"{name}.txt"
        assert main(["clean", str(noisy_file), "-o", str(out), "--no-dynamics", "--quiet", *extra]) == 0
        runs[name] = json.loads(out.with_name(out.name + ".clean.json").read_text())
        resolved = CleanConfig.load(out.with_name(out.name + ".config.toml"))
        assert resolved.soft_stance_sigma == (0.0 if name == "off" else CleanConfig().soft_stance_sigma)
    assert "soft_stance" not in runs["off"]["objective"]
    assert runs["on"]["objective"]["soft_stance"] > 0
    with pytest.raises(ValueError, match="soft_stance_speed"):
        CleanConfig(soft_stance_speed=0.0)


def test_unconverged_writes_nothing_unless_allowed(noisy_file, tmp_path, capsys):
    out = tmp_path / "u.txt"
    assert main(["clean", str(noisy_file), "-o", str(out), "--max-iterations", "1"]) == 1
    err = capsys.readouterr().err
    assert "did not converge" in err and "no motion written" in err
    assert not out.exists() and not out.with_name(out.name + ".clean.json").exists()
    assert main(["clean", str(noisy_file), "-o", str(out), "--max-iterations", "1", "--allow-unconverged"]) == 0
    assert "did not converge" in capsys.readouterr().out
    assert out.exists()
    summary = json.loads(out.with_name(out.name + ".clean.json").read_text())
    assert summary["written_unconverged"] is True and summary["status"] != "converged"


def test_refuses_to_overwrite_input_and_reports_bad_files(noisy_file, tmp_path, capsys):
    before = noisy_file.read_bytes()
    assert main(["clean", str(noisy_file), "-o", str(noisy_file)]) == 1
    assert "refusing to overwrite" in capsys.readouterr().err
    assert noisy_file.read_bytes() == before
    assert main(["clean", str(tmp_path / "missing.txt"), "-o", str(tmp_path / "x.txt")]) == 1
    assert "missing.txt" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("acel_sigma = 2.0\n")
    assert main(["clean", str(noisy_file), "-o", str(tmp_path / "y.txt"), "--config", str(bad)]) == 1
    assert "acel_sigma" in capsys.readouterr().err
