"""``motionfix report BEFORE AFTER -o report.html``: the HTML quality report comparing two motion files."""
from __future__ import annotations

ORDER = 50


def add_parser(sub) -> None:
    p = sub.add_parser(
        "report", help="write a self-contained HTML quality report comparing a motion before and after cleaning",
        description="Compare BEFORE (the input) with AFTER (the cleaned motion): metrics with units, a verdict in "
                    "words, foot heights and contacts, per-joint jitter and angular velocity histograms, every "
                    "assumption and warning, and a 3D player of both skeletons. The page opens offline.")
    p.add_argument("before", help="the input motion file (any supported format, or example:NAME)")
    p.add_argument("after", help="the cleaned motion file (same frames and skeleton)")
    p.add_argument("-o", "--output", required=True, help="report file to write (.html)")
    p.add_argument("--ground-truth", metavar="GT", help="a reference motion with the same frames, for error metrics")
    p.add_argument("--json", metavar="METRICS_JSON", help="also write the metrics as JSON here")
    p.add_argument("--video", metavar="OUT_WEBM",
                   help="also render a side-by-side before/after video (.webm plays in browsers; .mp4 is mp4v)")
    p.add_argument("--source-video", metavar="VIDEO",
                   help="with --video: the source video, to draw the 2D keypoints and reprojected joints on")
    p.add_argument("--clean-summary", metavar="JSON",
                   help="the summary `motionfix clean` wrote (default: AFTER.clean.json when it exists): solver "
                        "status, iterations, objective, warnings, and the contacts and ground to score with")
    p.add_argument("--no-clean-summary", action="store_true", help="ignore AFTER.clean.json even if it exists")
    p.add_argument("--title", help="page title")
    p.add_argument("--imitation", metavar="RUN",
                   help="a motionfix imitate run folder: show its learning curves and reward terms")
    from ..inputs import add_reader_arguments

    add_reader_arguments(p)  # they read BEFORE, the estimate; AFTER and GT are read by their own format
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from motionfix import load
    from motionfix.progress import Progress
    from motionfix.report import load_clean_summary, summary_path_for, write

    from ..inputs import read_input

    out = Path(args.output)
    if out.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"{out}: the report is HTML; give an output path ending in .html")
    if args.source_video and not args.video:
        raise ValueError("--source-video needs --video OUT_WEBM")
    names = [("before", args.before), ("after", args.after)] + (
        [("ground truth", args.ground_truth)] if args.ground_truth else [])
    motions = {}
    video = None
    with Progress(len(names) + 1 + bool(args.video), "report") as bar:
        for label, path in names:
            bar.update(info=f"reading {label}")
            motions[label] = read_input(path, args, "report") if label == "before" else load(path)
            bar.advance(1)
        if args.video:
            from motionfix.video import write_video

            bar.update(info="rendering the video")
            video = write_video(motions["before"], motions["after"], args.video, source_video=args.source_video,
                                show_progress=False)
            bar.advance(1)
        summary = None
        if args.clean_summary and args.no_clean_summary:
            raise ValueError("--clean-summary and --no-clean-summary contradict each other")
        summary_file = args.clean_summary or (None if args.no_clean_summary else summary_path_for(args.after))
        if summary_file is not None and (args.clean_summary or Path(summary_file).is_file()):
            summary = load_clean_summary(summary_file, motions["after"].n_frames)
        bar.update(info="metrics and page")
        write(motions["before"], motions["after"], out, result=summary, ground_truth=motions.get("ground truth"),
              json_path=args.json, video=video, title=args.title, imitation=args.imitation)
        bar.advance(1)
    print(f"wrote {out}" + (f", {args.json}" if args.json else "") + (f", {video}" if video else ""))
    return 0
