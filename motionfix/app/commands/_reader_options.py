"""Reader options shared by the subcommands that read a motion (``info``, ``convert``, ``clean``, ...)."""
from __future__ import annotations


def add_reader_arguments(p) -> None:
    """Add ``--format``, ``--track`` and ``--focal-length`` to a subcommand parser."""
    g = p.add_argument_group("reading the input")
    g.add_argument("--format", default=None, help="input format (default: by extension and content)")
    g.add_argument("--track", default=None, help="VIBE: track id to read (default: the longest track)")
    g.add_argument("--focal-length", type=float, default=None, dest="focal_length",
                   help="VIBE: camera focal length in pixels for the root-depth estimate (default: the reader's "
                        "stated assumption)")


def reader_options(args) -> dict:
    """The reader keyword options the user gave (only those), for :func:`motionfix.load`."""
    out = {}
    if getattr(args, "track", None) is not None:
        t = args.track
        out["track"] = int(t) if str(t).lstrip("-").isdigit() else t
    if getattr(args, "focal_length", None) is not None:
        out["focal_length"] = args.focal_length
    return out
