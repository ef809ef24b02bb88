"""The ``motionfix`` command line. Each subcommand lives in its own module of :mod:`motionfix.app.commands`, found
automatically: the module defines ``ORDER`` (an int, its place in ``--help``) and ``add_parser(subparsers)``, which
registers the subcommand with ``set_defaults(func=run)``; ``run(args)`` returns an exit code. Options that set a
config dataclass's fields are generated from its documented fields (:mod:`motionfix.app.flags`). Modules import heavy
dependencies inside ``run`` (only the config dataclasses at parser time) so that ``--help`` stays fast.

Exit codes: 0 success, 1 failure (one line on stderr; ``--debug`` shows the traceback), 2 usage error.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

__all__ = ["main", "build_parser", "command_modules"]


def command_modules() -> list:
    """The subcommand modules of :mod:`motionfix.app.commands`, in ``ORDER``."""
    import pkgutil

    from . import commands

    mods = [importlib.import_module(f"{commands.__name__}.{m.name}")
            for m in pkgutil.iter_modules(commands.__path__) if not m.name.startswith("_")]
    return sorted((m for m in mods if hasattr(m, "add_parser")), key=lambda m: (getattr(m, "ORDER", 100), m.__name__))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="motionfix",
        description="Clean estimated human motion into physically consistent DeepMimic reference motion.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    from motionfix import __version__

    parser.add_argument("--version", action="version", version=f"motionfix {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in command_modules():
        module.add_parser(sub)
    for command in sub.choices.values():  # --debug also after the subcommand (SUPPRESS: it does not reset the top's)
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                             help="show tracebacks on errors")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from motionfix.allocator import keep_freed_memory

    keep_freed_memory()  # a long numerical run: keep freed arrays' memory for reuse (motionfix.allocator)
    try:
        from .inputs import applied_limits

        with applied_limits(args):
            code = args.func(args)
        return 0 if code is None else int(code)
    except KeyboardInterrupt:
        print("motionfix: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # one line, no traceback, unless --debug
        if args.debug:
            raise
        msg = str(e) or type(e).__name__
        if isinstance(e, KeyError) and e.args:
            msg = str(e.args[0])
        print(f"motionfix {args.command}: error: {msg}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
