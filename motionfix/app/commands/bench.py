"""``motionfix bench``: score cleaners on corrupted ground-truth clips, or on real estimates without ground truth."""
from __future__ import annotations

ORDER = 60


def add_parser(sub) -> None:
    p = sub.add_parser(
        "bench", help="benchmark cleaners: corrupt clean clips, clean, score (or score real estimates)",
        description="Ground-truth mode (default): resample each clip to 30 fps, corrupt it with the calibrated "
                    "monocular noise model for each seed, clean it with each cleaner and score it against the clean "
                    "clip. With --estimates FILE..., clean real estimates and score the no-ground-truth metrics. "
                    "Prints a markdown table (one row per cleaner: every metric, frames/s, peak memory).")
    p.add_argument("--cleaners", nargs="+", metavar="NAME", default=None,
                   help="cleaners to run (default: all baselines); known: identity, savgol, gaussian, "
                        "one_euro_vibe, one_euro_smoothnet, butterworth, trajopt")
    p.add_argument("--clips", nargs="+", metavar="CLIP", default=None,
                   help="shipped clip names (walk, run, ...) or clean motion files (default: all 15 shipped clips)")
    p.add_argument("--seeds", type=int, default=1, help="noise seeds per clip (default 1)")
    p.add_argument("--level", type=float, default=1.0, help="noise level (1 = calibrated to VIBE on 3DPW)")
    p.add_argument("--noise", choices=("calibrated", "independent"), default="calibrated",
                   help="noise model: 'calibrated' (calibrated to VIBE's errors) or 'independent' (another structure: "
                        "correlated swing and twist noise, root drift, unmarked outlier frames, a sunk root)")
    p.add_argument("--estimates", nargs="+", metavar="FILE", default=None,
                   help="instead: clean these estimate files (any readable format) and score the raw input, every "
                        "baseline filter and the cleaned motion on label-free figures, with plausibility checks")
    p.add_argument("--json", metavar="OUT.json", default=None, help="also write every run and aggregate as JSON")
    p.add_argument("--markdown", metavar="OUT.md", default=None, help="also write the table to a file")
    from ..inputs import add_reader_arguments

    add_reader_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import json

    from motionfix.app import bench

    from ..inputs import reader_options
    from motionfix.fileio import atomic_write, check_output_path

    for out in (args.json, args.markdown):
        if out is not None:
            check_output_path(out, inputs=(args.estimates or []) + (args.clips or []))
    if args.estimates:
        if args.clips:
            raise ValueError("--clips and --estimates are exclusive: ground-truth clips or estimates, not both")
        if args.cleaners:
            raise ValueError("--cleaners does not apply to --estimates (every baseline filter and trajopt are scored)")
        from motionfix.app.estimates import estimates_markdown, score_estimates

        scores = score_estimates(args.estimates, reader_options=reader_options(args))
        text, doc = estimates_markdown(scores), scores
    else:
        result = bench.bench(args.cleaners, args.clips, seeds=args.seeds, level=args.level, noise=args.noise,
                             show_progress=True)
        text, doc = result.to_markdown(), result.to_dict()
    print(text, end="")
    if args.markdown:
        atomic_write(args.markdown, text)
    if args.json:
        atomic_write(args.json, json.dumps(doc, indent=1))
    return 0
