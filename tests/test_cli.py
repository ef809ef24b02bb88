"""The command line: exit codes, one-line errors, info and convert."""
import json
import subprocess
import sys

import pytest

import motionfix as mf
from motionfix.app.cli import main


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "motionfix", *args], capture_output=True, text=True)


def test_info_prints_the_summary(capsys):
    assert main(["info", "example:walk", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == 39 and s["fps"] == pytest.approx(30.0, rel=1e-3)
    assert len(s["joints"]) == 15
    assert 1.0 < s["root_path_length_m"] < 1.5
    assert -0.01 < s["foot_height_min_m"] < 0.01


def test_convert_writes_a_loadable_file(tmp_path, capsys):
    out = tmp_path / "walk.txt"
    assert main(["convert", "example:walk", str(out)]) == 0
    assert mf.load(out).allclose(mf.load("example:walk"), atol=1e-15)


def test_errors_are_one_line_without_traceback(tmp_path):
    r = run_cli("info", str(tmp_path / "missing.txt"))
    assert r.returncode == 1
    assert r.stderr.strip().count("\n") == 0 and "no such file" in r.stderr and "Traceback" not in r.stderr
    bad = tmp_path / "bad.txt"
    bad.write_text("{not json")
    r = run_cli("convert", str(bad), str(tmp_path / "out.txt"))
    assert r.returncode == 1 and "invalid JSON" in r.stderr
    assert not (tmp_path / "out.txt").exists()
    r = run_cli("--debug", "info", str(tmp_path / "missing.txt"))
    assert "Traceback" in r.stderr


def test_usage_errors_exit_2_and_every_command_has_help():
    assert run_cli().returncode == 2
    assert run_cli("info").returncode == 2
    from motionfix.app.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert {"info", "convert"} <= set(sub.choices)
    for name in sub.choices:
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0, name


def test_convert_refuses_to_overwrite_its_input(tmp_path):
    src = tmp_path / "w.txt"
    src.write_bytes(mf.example_path("walk").read_bytes())
    r = run_cli("convert", str(src), str(src))
    assert r.returncode == 1 and "refusing to overwrite" in r.stderr
    assert src.read_bytes() == mf.example_path("walk").read_bytes()


def test_reader_options_are_checked_against_the_reader(capsys):
    assert main(["info", "example:walk", "--track", "1"]) == 1
    assert "option(s) track do not apply to deepmimic files" in capsys.readouterr().err
    assert main(["info", "example:walk", "--format", "deepmimic", "--json"]) == 0
