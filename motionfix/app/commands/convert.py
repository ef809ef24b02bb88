"""``motionfix convert IN OUT``: read any supported format, write another."""
from __future__ import annotations

from ..inputs import add_reader_arguments, output_for_track, read_inputs

ORDER = 20


def add_writer_argument(p) -> None:
    """``--to FORMAT``: the output format when its extension does not decide it (``.npz``: AMASS unless
    ``--to isaaclab``; ``.pkl``: MimicKit)."""
    from data_formats import writable_formats

    formats = writable_formats()
    p.add_argument("--to", default=None, choices=sorted(formats), metavar="FORMAT",
                   help="output format [default: by extension: " + ", ".join(f"{n} {e}" for n, e in formats.items())
                        + "]; fbx needs Blender on PATH")


def add_parser(sub) -> None:
    p = sub.add_parser("convert", help="convert a motion between formats (by extension or --to)",
                       description="Read IN with the reader its extension/content selects, write OUT by its extension "
                                   "or --to (DeepMimic .txt, BVH, AMASS .npz, MimicKit .pkl, Isaac Lab .npz, glTF "
                                   ".glb, FBX). The input is never overwritten.")
    p.add_argument("input", help="input motion file (or example:NAME)")
    p.add_argument("output", help="output motion file")
    p.add_argument("--resample-fps", type=float, default=None, dest="resample_fps", metavar="HZ",
                   help="resample to this frame rate before writing")
    add_writer_argument(p)
    add_reader_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    import motionfix as mf
    from motionfix import save
    from motionfix.fileio import check_output_path

    check_output_path(args.output, inputs=[mf.io.resolve(args.input)])
    for item in read_inputs(args.input, args):
        motion = item.motion
        if args.resample_fps is not None:
            from motionfix.resample import resample

            motion = resample(motion, args.resample_fps)
        out = output_for_track(Path(args.output), item.track)
        out = save(motion, out, format=args.to)
        print(f"wrote {out} ({motion.n_frames} frames at {motion.fps:.4g} fps)")
    return 0
