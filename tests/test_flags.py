"""Command-line flags generated from documented config fields (:mod:`motionfix.app.flags`), and ``motionfix clean
--help`` built from them: each option once, with its description, unit and default."""
from __future__ import annotations

import argparse
import re
from dataclasses import dataclass, field
from typing import Literal

import pytest

from motionfix.app.flags import add_config_flags, apply_flags, config_flags, undocumented
from motionfix.options import option


@dataclass(frozen=True)
class Inner:
    enabled: bool = option(True, "run the inner stage")
    tolerance: float = option(1e-3, "largest residual accepted", unit="m")
    mode: Literal["fast", "exact"] = option("fast", "how hard to try")

    def __post_init__(self):
        if not self.tolerance > 0:
            raise ValueError(f"Inner.tolerance must be positive, got {self.tolerance}")


@dataclass(frozen=True)
class Outer:
    """A config part-way through its conversion.

    Attributes:
        legacy: a field documented only here,
            over two lines.
    """

    sigma: float = option(0.1, "fidelity scale of joint rotations", unit="rad")
    steps: int = option(400, "iterations per window")
    smooth: bool = option(True, "penalise accelerations")
    height: float | None = option(None, "known floor height (none: estimated)", unit="m")
    path: str | None = option(None, "contact overrides file")
    sizes: tuple[int, ...] = option((256, 256), "hidden layer sizes")
    secret: float = option(2.0, "only in the config file", cli=False)
    legacy: float = 5.0
    inner: Inner = option(default_factory=lambda: Inner(tolerance=2e-3), help="the inner stage's options")


def _parser():
    p = argparse.ArgumentParser(prog="t")
    flags = add_config_flags(p, Outer, aliases={"path": ["--contacts"]})
    return p, flags


def test_flags_from_metadata_and_docstring():
    p, flags = _parser()
    assert [".".join(f.path) for f in flags] == ["sigma", "steps", "smooth", "height", "path", "sizes", "legacy",
                                                 "inner.enabled", "inner.tolerance", "inner.mode"]
    text = p.format_help()
    assert "fidelity scale of joint rotations (rad) [default: 0.1]" in " ".join(text.split())
    assert "a field documented only here, over two lines [default: 5]" in " ".join(text.split())
    assert "--inner-tolerance X" in text and "largest residual accepted (m) [default: 0.002]" in text
    assert "--smooth, --no-smooth" in text and "[default: on]" in text
    assert "--inner, --no-inner" in text and "--inner-enabled" not in text
    assert "--secret" not in text
    assert "known floor height (none: estimated) (m)\n" in text  # no default shown for None
    assert "(default" not in text and "None" not in text
    assert undocumented(Outer) == ["legacy"]


def test_parse_and_apply():
    p, flags = _parser()
    base = Outer()
    assert apply_flags(base, flags, p.parse_args([])) is base  # nothing given: nothing changed
    args = p.parse_args(["--sigma", "0.2", "--no-smooth", "--height", "-0.5", "--contacts", "c.json",
                         "--sizes", "64", "32", "--inner-tolerance", "0.01", "--inner-mode", "exact"])
    cfg = apply_flags(base, flags, args)
    assert (cfg.sigma, cfg.smooth, cfg.height, cfg.path, cfg.sizes) == (0.2, False, -0.5, "c.json", (64, 32))
    assert cfg.inner == Inner(tolerance=0.01, mode="exact") and cfg.steps == 400
    assert apply_flags(base, flags, p.parse_args(["--inner-mode", "exact"])).inner == Inner(True, 2e-3, "exact")
    assert apply_flags(base, flags, p.parse_args(["--no-inner"])).inner == Inner(False, 2e-3)
    assert p.parse_args(["--path", "d.json"]).path == "d.json"  # --contacts and --path: one option
    with pytest.raises(SystemExit):
        p.parse_args(["--inner-mode", "slow"])
    with pytest.raises(SystemExit):
        p.parse_args(["--steps", "1.5"])
    with pytest.raises(ValueError, match="Inner.tolerance must be positive"):
        apply_flags(base, flags, p.parse_args(["--inner-tolerance", "0"]))


def test_unsupported_type_and_unknown_alias_are_errors():
    @dataclass(frozen=True)
    class Bad:
        table: dict = option(default_factory=dict, help="a mapping")

    with pytest.raises(ValueError, match="table.*cli=False"):
        add_config_flags(argparse.ArgumentParser(), Bad)
    with pytest.raises(ValueError, match="aliases for unknown options"):
        add_config_flags(argparse.ArgumentParser(), Inner, aliases={"nope": ["--nope"]})


# ---- motionfix clean --help ----------------------------------------------------------------------------------------
def _clean_help(capsys) -> str:
    from motionfix.app.cli import main

    with pytest.raises(SystemExit) as e:
        main(["clean", "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def _option_lines(text: str) -> dict[str, str]:
    """``--flag -> its help`` of an argparse help text (continuation lines joined)."""
    out: dict[str, str] = {}
    current = None
    for line in text.split("options (trajopt.CleanConfig", 1)[1].splitlines()[1:]:
        m = re.match(r"^  (--[a-z0-9-]+)(.*)$", line)
        if m:
            current = m.group(1)
            rest = re.sub(r"^( [A-Z_]+)?(, --[a-z0-9-]+( [A-Z_]+)?)*", "", m.group(2)).strip()
            out[current] = rest
        elif current and line.startswith(" " * 10):
            out[current] = (out[current] + " " + line.strip()).strip()
    return out


def test_clean_help_each_option_once_with_description(capsys):
    from trajopt.config import CleanConfig

    text = _clean_help(capsys)
    lines = _option_lines(text)
    flat = " ".join(text.split())
    assert "(default" not in flat  # argparse's own default suffix is not used: each default is stated once
    for fl in config_flags(CleanConfig):
        flag = fl.flags[0]
        assert flag in lines, flag
        assert len(re.findall(rf"^  {re.escape(flag)}(?=[ ,]|$)", text, flags=re.M)) == 1, flag  # listed once
        desc = re.sub(r"\s*\[default: [^]]*\]$", "", lines[flag])
        words = fl.path[-1].replace("_", " ")
        assert len(desc.split()) >= 3 and desc.lower() != words, (flag, desc)
        assert lines[flag].count("[default:") == (0 if fl.default is None else 1), (flag, lines[flag])
    # --contacts is another spelling of --contacts-file, not a second option
    assert re.search(r"^  --contacts-file CONTACTS_FILE, --contacts CONTACTS_FILE$", text, flags=re.M)


def test_clean_contacts_spellings_are_one_option():
    from motionfix.app.cli import build_parser
    from motionfix.app.commands.clean import resolve_config

    p = build_parser()
    for spelling in ("--contacts", "--contacts-file"):
        args = p.parse_args(["clean", "in.txt", "-o", "out.txt", spelling, "c.json"])
        assert resolve_config(args).contacts_file == "c.json"
    args = p.parse_args(["clean", "in.txt", "-o", "out.txt", "--no-dynamics", "--ground-height", "0.1"])
    cfg = resolve_config(args)
    assert cfg.dynamics is False and cfg.ground_height == 0.1


def test_clean_unknown_config_key_is_a_clear_error(tmp_path, capsys):
    from motionfix.app.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text("accel_sigma = 3.0\naccel_sigmaa = 2.0\n")
    assert main(["clean", "example:walk", "-o", str(tmp_path / "o.txt"), "--config", str(cfg)]) == 1
    err = capsys.readouterr().err
    assert "accel_sigmaa" in err and str(cfg) in err


def test_every_clean_option_is_declared_with_option():
    """Each CleanConfig field (nested tables included) declares its help and unit with ``motionfix.options.option``
    (not just in the class docstring)."""
    import dataclasses

    from motionfix.options import option_info
    from trajopt.config import CleanConfig

    assert all(option_info(f) for f in dataclasses.fields(CleanConfig))
    assert not undocumented(CleanConfig)


def test_rl_configs_declare_every_field():
    from rl.config import EnvConfig, JointGains, PPOConfig, RunConfig, TrackConfig

    for cls in (EnvConfig, JointGains, PPOConfig, RunConfig, TrackConfig):
        assert not undocumented(cls), cls


def test_track_flags_from_track_config():
    from motionfix.app.cli import build_parser
    from rl.config import EnvConfig, TrackConfig

    p = build_parser()
    args = p.parse_args(["track", "m.txt", "--seconds", "0.5", "--kp-pos", "300", "--no-track-velocity",
                         "--env-friction", "0.5"])
    flags = config_flags(TrackConfig)
    cfg = apply_flags(TrackConfig(), flags, args)
    assert cfg == TrackConfig(seconds=0.5, kp_pos=300.0, track_velocity=False,
                              env=EnvConfig(random_start=False, early_termination=False, friction=0.5))
    assert apply_flags(TrackConfig(), flags, p.parse_args(["track", "m.txt"])) == TrackConfig()
    # the nested simulation settings default to TrackConfig's own (no random start, no early termination)
    assert {f.dest: f.default for f in flags}["env__random_start"] is False
