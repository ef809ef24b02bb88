"""``motionfix batch INPUT -o OUT_DIR``: clean a whole dataset, resumably, on local cores or a Ray cluster."""
from __future__ import annotations

ORDER = 40


def add_parser(sub) -> None:
    p = sub.add_parser(
        "batch", help="clean many clips (a directory or glob) on all cores or a Ray cluster, resumably",
        description="Clean every clip of INPUT (a directory, a glob pattern such as 'clips/**/*.txt', or files) into "
                    "OUT_DIR: <stem>.txt (cleaned motion), <stem>.metrics.json, <stem>.report.html (--report), "
                    "plus manifest.jsonl (one JSON record per clip) and index.html (the dataset page). A rerun "
                    "skips clips whose outputs are complete and up to date; clips that failed before are skipped "
                    "unless --retry-failed. Exits 0 when the batch ran, even if clips failed (see the summary); "
                    "use --strict to exit 1 when any clip failed.")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="input directory, glob pattern or motion file(s)")
    p.add_argument("-o", "--output", required=True, metavar="OUT_DIR", help="output directory (created)")
    p.add_argument("--workers", type=int, default=None, help="clips at once (default: all CPUs)")
    p.add_argument("--engine", choices=["local", "ray", "serial"], default="local",
                   help="local process pool (default), Ray tasks, or serial in this process")
    p.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="Ray cluster to use (e.g. ray://head:10001 or auto); default: start a local one")
    p.add_argument("--config", default=None, metavar="FILE", help="cleaner config (TOML/JSON, trajopt.CleanConfig)")
    p.add_argument("--report", action="store_true", help="write a per-clip HTML report")
    p.add_argument("--retry-failed", action="store_true", help="rerun clips that failed before")
    p.add_argument("--time-limit", type=float, default=900.0, metavar="S",
                   help="seconds per clip before its worker is killed and the clip recorded as failed "
                        "(default 900; 0 for none)")
    p.add_argument("--cleaner", default="trajopt:clean", metavar="MODULE:FUNCTION",
                   help="per-clip cleaner (default trajopt:clean, the optimiser; e.g. motionfix.baselines:savgol "
                        "for a filter baseline)")
    p.add_argument("--manifest", default=None, metavar="FILE", help="manifest path (default OUT_DIR/manifest.jsonl)")
    p.add_argument("--no-index", action="store_true", help="do not write OUT_DIR/index.html")
    p.add_argument("--strict", action="store_true", help="exit with status 1 if any clip failed")
    from ..inputs import add_reader_arguments
    from .convert import add_writer_argument

    add_writer_argument(p)
    add_reader_arguments(p)  # for every clip
    p.set_defaults(func=run)


def run(args) -> int:
    from motionfix.app.batch import clean_many

    from ..inputs import reader_options

    if args.engine != "ray" and args.ray_address:
        raise ValueError("--ray-address needs --engine ray")
    if args.track == "all" or args.keypoints or args.camera:
        raise ValueError("batch reads one motion per clip: --track all, --keypoints and --camera are per-clip "
                         "options of motionfix clean")
    from motionfix.fileio import check_output_dir

    config = args.config
    if config is not None:  # a bad config file is an error before anything is made
        from trajopt import CleanConfig

        config = CleanConfig.load(config)
    check_output_dir(args.output, inputs=args.inputs, create=True)  # before any clip: exists or made, writable
    read = reader_options(args)
    if args.format:
        read["format"] = args.format
    inputs = args.inputs[0] if len(args.inputs) == 1 else args.inputs
    result = clean_many(inputs, args.output, config, engine=args.engine, workers=args.workers, report=args.report,
                        retry_failed=args.retry_failed, time_limit=args.time_limit or None,
                        ray_address=args.ray_address, cleaner=args.cleaner, manifest=args.manifest,
                        index=not args.no_index, reader_options=read, output_format=args.to)
    print(result.summary())
    if result.index is not None:
        print(f"dataset page: {result.index}")
    return 1 if args.strict and result.failed else 0
