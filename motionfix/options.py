"""Documented options: one place where a config field's help text and unit live.

Config dataclasses (:class:`trajopt.CleanConfig`, the dynamics stage's config, the solver options, the RL configs)
declare their fields with :func:`option`; the command line's flags and the TOML config file are generated from
these declarations, so an option's description is written once, beside its default::

    @dataclass(frozen=True)
    class Config:
        accel_sigma: float = option(25.0, "acceleration scale of body points (smaller is smoother)", unit="m/s^2")

:func:`describe` gives the help line of a field (``"acceleration scale ... (m/s^2)"``); :func:`documented_fields`
lists a dataclass's fields with their :class:`OptionInfo`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

__all__ = ["option", "OptionInfo", "option_info", "documented_fields", "describe", "HELP_KEY", "UNIT_KEY"]

#: keys of a field's ``metadata`` mapping
HELP_KEY = "help"
UNIT_KEY = "unit"
CLI_KEY = "cli"


@dataclass(frozen=True)
class OptionInfo:
    """What a config field means.

    Attributes:
        name: the field's name (``accel_sigma``); the command line spells it ``--accel-sigma``.
        help: one sentence saying what it does (never just its own name).
        unit: its unit (``"m"``, ``"rad"``, ``"s"``, ``"m/s^2"``, ``"Hz"``, ...), or ``None`` for counts, flags,
            names and ratios.
        cli: whether the command line offers it as a flag (every field is settable from the config file).
    """

    name: str
    help: str
    unit: str | None = None
    cli: bool = True


def option(default: Any = dataclasses.MISSING, help: str = "", *, unit: str | None = None, cli: bool = True,
           default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field with its help text and unit in ``metadata`` (see the module docstring).

    Raises:
        ValueError: ``help`` is empty (every option says what it does).
    """
    if not help.strip():
        raise ValueError("option(): every option needs a help text")
    metadata = {HELP_KEY: help.strip(), UNIT_KEY: unit, CLI_KEY: cli}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def option_info(f: dataclasses.Field) -> OptionInfo | None:
    """The :class:`OptionInfo` of a dataclass field declared with :func:`option` (``None`` for other fields)."""
    if HELP_KEY not in f.metadata:
        return None
    return OptionInfo(f.name, f.metadata[HELP_KEY], f.metadata.get(UNIT_KEY), f.metadata.get(CLI_KEY, True))


def documented_fields(cls) -> list[tuple[dataclasses.Field, OptionInfo | None]]:
    """``(field, info)`` for each field of the dataclass ``cls`` (``info`` is ``None`` where it has no help)."""
    return [(f, option_info(f)) for f in dataclasses.fields(cls)]


def describe(f: dataclasses.Field) -> str:
    """The field's help line with its unit appended (``"... (m)"``); raises ``ValueError`` if it has none."""
    info = option_info(f)
    if info is None:
        raise ValueError(f"field {f.name!r} has no help text (declare it with motionfix.options.option)")
    return f"{info.help} ({info.unit})" if info.unit else info.help
