"""Command-line flags generated from a config dataclass's documented fields (:mod:`motionfix.options`).

One flag per field: ``--field-name``; a nested config dataclass (a field whose type is a dataclass, such as a
``[dynamics]`` table of the config file) contributes its own fields as ``--table-field-name``, its boolean
``enabled`` as ``--table/--no-table``. The help line is the
field's :func:`~motionfix.options.describe` text (help and unit) with its default stated once, ``[default: 25]``
(nothing for a ``None`` default: the help says what ``None`` means). Booleans are ``--x/--no-x``; ``T | None`` fields
take a ``T``; ``Literal`` fields their choices; ``tuple[T, ...]`` fields one or more ``T``. Fields declared with
``option(..., cli=False)`` are left to the config file.

A field declared without :func:`~motionfix.options.option` takes its help from its entry (``name: text``) in the
class docstring, so that a config part-way through its conversion still documents its flags (:func:`undocumented`
lists such fields; a field with neither says so in its help). Every flag defaults to ``None`` (not given), so that
:func:`apply_flags` changes only what the user typed, over the defaults and the ``--config`` file.
"""
from __future__ import annotations

import argparse
import dataclasses
import re
import types
import typing
from dataclasses import dataclass
from typing import Any, Literal, Mapping, Sequence

from motionfix.options import describe, option_info

__all__ = ["Flag", "add_config_flags", "apply_flags", "config_flags", "docstring_help", "undocumented"]

#: separates a nested table's name from its field's in an ``argparse`` destination (``dynamics__friction``)
_NEST = "__"


@dataclass(frozen=True)
class Flag:
    """One generated flag: ``path`` is the field's place in the config (``("dynamics", "friction")``)."""

    path: tuple[str, ...]
    flags: tuple[str, ...]
    dest: str
    help: str
    default: Any
    kind: Any  # the field's type with ``None`` removed


def docstring_help(cls) -> dict[str, str]:
    """``name -> text`` of the ``name: text`` entries of a class docstring (continuation lines joined)."""
    out: dict[str, str] = {}
    doc = cls.__doc__ or ""
    current = None
    indent = 0
    for line in doc.splitlines():
        m = re.match(r"^(\s*)([A-Za-z_][A-Za-z0-9_]*)(?:,\s*[A-Za-z_][A-Za-z0-9_]*)*:\s+(\S.*)$", line)
        if m and (current is None or len(m.group(1)) <= indent):
            names = [n.strip() for n in line.split(":", 1)[0].split(",")]
            current, indent = names, len(m.group(1))
            for n in names:
                out[n] = m.group(3).strip()
        elif current is not None and line.strip() and len(line) - len(line.lstrip()) > indent:
            for n in current:
                out[n] += " " + line.strip()
        else:
            current = None
    return out


def _strip_none(tp) -> tuple[Any, bool]:
    """(``T``, optional) of ``T | None`` (``(tp, False)`` for other types)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(args) < len(typing.get_args(tp)):
            return args[0], True
    return tp, False


def _show(value) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (tuple, list)):
        return " ".join(_show(v) for v in value)
    return str(value)


def _help_of(f: dataclasses.Field, cls, doc: Mapping[str, str]) -> str:
    if option_info(f) is not None:
        return describe(f)
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", doc.get(f.name, "")).replace("``", "").rstrip(".").strip()
    if not text or text.replace("_", " ").lower() == f.name.replace("_", " ").lower():
        return f"(undocumented: declare {cls.__qualname__}.{f.name} with motionfix.options.option)"
    return text


def undocumented(cls) -> list[str]:
    """The dotted paths of the command-line fields of ``cls`` (nested ones included) declared without
    :func:`~motionfix.options.option` (their help comes from the class docstring, or is missing)."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp, _ = _strip_none(hints[f.name])
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            out.extend(f"{f.name}.{p}" for p in undocumented(tp))
        elif option_info(f) is None:
            out.append(f.name)
    return out


def config_flags(cls, *, prefix: tuple[str, ...] = (), defaults=None) -> list[Flag]:
    """The :class:`Flag` of every command-line field of the config dataclass ``cls`` (nested ones included, with the
    defaults of the enclosing config's own default instance)."""
    hints = typing.get_type_hints(cls)
    doc = docstring_help(cls)
    defaults = cls() if defaults is None else defaults
    out = []
    for f in dataclasses.fields(cls):
        info = option_info(f)
        if info is not None and not info.cli:
            continue
        tp, _ = _strip_none(hints[f.name])
        path = (*prefix, f.name)
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            out.extend(config_flags(tp, prefix=path, defaults=getattr(defaults, f.name)))
            continue
        # a nested table's on/off switch ``enabled`` is spelled after the table: --dynamics / --no-dynamics
        spelled = path[:-1] if prefix and f.name == "enabled" and tp is bool else path
        name = "-".join(p.replace("_", "-") for p in spelled)
        out.append(Flag(path, (f"--{name}",), _NEST.join(path), _help_of(f, cls, doc), getattr(defaults, f.name), tp))
    return out


def add_config_flags(parser, cls, *, aliases: Mapping[str, Sequence[str]] | None = None) -> list[Flag]:
    """Add the flags of the config dataclass ``cls`` to ``parser`` (a parser or an argument group).

    Args:
        aliases: more spellings of a flag, by its dotted field path (``{"contacts_file": ["--contacts"]}``).

    Returns:
        The flags added, for :func:`apply_flags`.

    Raises:
        ValueError: a field has a type no flag can take, or an alias names no field.
    """
    aliases = dict(aliases or {})
    flags = config_flags(cls)
    for fl in flags:
        names = (*fl.flags, *aliases.pop(".".join(fl.path), ()))
        default = "" if fl.default is None else f" [default: {_show(fl.default)}]"
        kw: dict[str, Any] = {"dest": fl.dest, "default": None, "help": (fl.help + default).replace("%", "%%")}
        tp, origin = fl.kind, typing.get_origin(fl.kind)
        if tp is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif tp in (int, float, str):
            kw.update(type=tp, metavar={int: "N", float: "X"}.get(tp))
        elif origin is Literal:
            choices = typing.get_args(tp)
            kw.update(type=type(choices[0]), choices=choices)
        elif origin is tuple and len(typing.get_args(tp)) == 2 and typing.get_args(tp)[1] is Ellipsis:
            item = typing.get_args(tp)[0]
            if item not in (int, float, str):
                raise ValueError(f"{cls.__qualname__}: no flag for {'.'.join(fl.path)} of type {tp}")
            kw.update(type=item, nargs="+", metavar={int: "N", float: "X"}.get(item))
        else:
            raise ValueError(f"{cls.__qualname__}: no flag for {'.'.join(fl.path)} of type {tp}; declare it with "
                             "option(..., cli=False) to leave it to the config file")
        parser.add_argument(*names, **kw)
    if aliases:
        raise ValueError(f"{cls.__qualname__}: aliases for unknown options {sorted(aliases)}")
    return flags


def apply_flags(config, flags: Sequence[Flag], args: argparse.Namespace):
    """``config`` with the flags the user gave (those not ``None`` in ``args``) applied, nested tables included.

    The config's own validation (``__post_init__``) runs on the result, so an out-of-range value raises its
    ``ValueError`` naming the option.
    """
    changes: dict[tuple[str, ...], Any] = {}
    for fl in flags:
        value = getattr(args, fl.dest, None)
        if value is not None:
            changes[fl.path] = tuple(value) if isinstance(value, list) else value
    return _replace(config, changes, ())


def _replace(config, changes: Mapping[tuple[str, ...], Any], prefix: tuple[str, ...]):
    mine: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        path = (*prefix, f.name)
        if path in changes:
            mine[f.name] = changes[path]
        elif any(p[:len(path)] == path for p in changes):
            mine[f.name] = _replace(getattr(config, f.name), changes, path)
    return dataclasses.replace(config, **mine) if mine else config
