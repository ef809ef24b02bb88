"""``motionfix convert IN OUT``: read any supported format, write another."""
from __future__ import annotations

from ._reader_options import add_reader_arguments, reader_options

ORDER = 20


def add_parser(sub) -> None:
    p = sub.add_parser("convert", help="convert a motion between formats (by extension)",
                       description="Read IN with the reader its extension/content selects, write OUT by its extension "
                                   "(DeepMimic .txt, BVH). The input is never overwritten.")
    p.add_argument("input", help="input motion file")
    p.add_argument("output", help="output motion file")
    p.add_argument("--fps", type=float, default=None, help="resample to this frame rate first")
    add_reader_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from motionfix import load, save
    from motionfix.fileio import check_output_path

    check_output_path(args.output, inputs=[args.input])
    motion = load(args.input, format=args.format, **reader_options(args))
    if args.fps is not None:
        from motionfix.resample import resample

        motion = resample(motion, args.fps)
    out = save(motion, args.output)
    print(f"wrote {out} ({motion.n_frames} frames at {motion.fps:.4g} fps)")
    return 0
