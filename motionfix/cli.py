"""The ``motionfix`` command line. Each subcommand lives in a module of :mod:`motionfix.commands` that defines
``add_parser(subparsers)``; the module's ``run(args)`` returns an exit code.

Exit codes: 0 success, 1 failure (one line on stderr; ``--debug`` shows the traceback), 2 usage error.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

__all__ = ["main", "build_parser", "COMMANDS"]

#: Subcommand modules in the order ``--help`` lists them.
COMMANDS: tuple[str, ...] = (
    "motionfix.commands.info",
    "motionfix.commands.convert",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="motionfix",
        description="Clean estimated human motion into physically consistent DeepMimic reference motion.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"motionfix {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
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
