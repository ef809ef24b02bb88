"""``motionfix clean IN -o OUT``: the trajectory optimizer on any motion a reader accepts.

Writes ``OUT`` (format by extension), the resolved configuration beside it (``OUT.config.toml``) and a summary
(``OUT.clean.json``: status, solver statistics, objective terms, constraint violations, contacts, ground, warnings).
A solve that did not converge writes nothing (exit 1) unless ``--allow-unconverged`` is given; then the summary and
the motion's metadata say so.
"""
from __future__ import annotations

import json
from pathlib import Path

from motionfix.app.flags import add_config_flags, apply_flags, config_flags
from motionfix.arrays import json_default

ORDER = 30

#: more spellings of generated options, by field
ALIASES = {"contacts_file": ["--contacts"]}


def add_parser(sub) -> None:
    from trajopt.config import CleanConfig

    p = sub.add_parser(
        "clean", help="clean a motion: smooth, foot-locked, on the ground, within joint limits",
        description="Run the trajectory optimizer on IN and write OUT (format by extension), the resolved config "
                    "(OUT.config.toml) and a summary (OUT.clean.json). Options override --config, which overrides "
                    "the defaults.")
    p.add_argument("input", help="input motion file (or example:NAME)")
    p.add_argument("-o", "--output", required=True, help="output motion file")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="clean configuration file (TOML or JSON; the keys are the options below, without --)")
    p.add_argument("--allow-unconverged", action="store_true",
                   help="write the result even if the solve did not converge (marked in its metadata)")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.add_argument("--report", default=None, metavar="REPORT_HTML",
                   help="also write the HTML quality report, and its metrics JSON beside it (REPORT.metrics.json); "
                        "written for an unconverged or failed solve too, saying why")
    group = p.add_argument_group("optimizer options (trajopt.CleanConfig; a nested table's options are "
                                 "--TABLE-OPTION)")
    add_config_flags(group, CleanConfig, aliases=ALIASES)
    from ..inputs import add_reader_arguments
    from .convert import add_writer_argument

    add_writer_argument(p)
    add_reader_arguments(p)
    p.set_defaults(func=run)


def resolve_config(args):
    """The :class:`~trajopt.config.CleanConfig` of the parsed arguments: defaults, then ``--config``, then options."""
    from trajopt.config import CleanConfig

    config = CleanConfig.load(args.config) if args.config else CleanConfig()
    return apply_flags(config, config_flags(CleanConfig), args)


def sidecar_paths(output: str | Path) -> tuple[Path, Path]:
    """(config path, summary path) written beside ``output``."""
    out = Path(output)
    return out.with_name(out.name + ".config.toml"), out.with_name(out.name + ".clean.json")


def run(args) -> int:
    import motionfix as mf
    from motionfix.fileio import check_output_path

    from ..inputs import output_for_track, read_inputs

    source = mf.io.resolve(args.input)
    out = check_output_path(args.output, inputs=[source])
    report = None if args.report is None else check_output_path(args.report, inputs=[source, out])
    config = resolve_config(args)
    inputs = read_inputs(args.input, args)
    failures = []
    for item in inputs:
        try:
            _clean_one(args, item.motion, config, output_for_track(out, item.track),
                       None if report is None else output_for_track(report, item.track))
        except Exception as e:  # noqa: BLE001 - with --track all, one track's failure does not stop the others
            if len(inputs) == 1:
                raise
            failures.append(f"track {item.track}: {e}")
    if failures:
        raise RuntimeError(f"{len(failures)} of {len(inputs)} tracks failed: " + "; ".join(failures))
    return 0


def clean_to_files(motion, config, out: Path, report: Path | None = None, *, input_name: str = "",
                   allow_unconverged: bool = False, output_format: str | None = None, unconverged_hint: str = ""):
    """Clean ``motion`` with ``config`` and write what ``motionfix clean`` writes: ``out`` (``output_format``, default
    by extension), its configuration and summary beside it (:func:`sidecar_paths`) and, with ``report``, the quality
    report and its metrics JSON (``report`` with the suffix ``.metrics.json``), the figures computed once for both.

    Returns ``(result, summary)``: the :class:`trajopt.CleanResult` and the summary written.

    Raises:
        motionfix.errors.SolveError: the solve did not converge and not ``allow_unconverged`` (nothing but the
            report, which says why, is written; ``unconverged_hint`` ends the message).
    """
    import motionfix as mf
    import trajopt
    from motionfix.errors import SolveError
    from motionfix.fileio import atomic_write
    from motionfix.figures import clean_summary, compute

    config_path, summary_path = sidecar_paths(out)
    result = trajopt.clean(motion, config)
    figures = compute(motion, result.motion, result)  # one computation for the report and OUT.clean.json
    if report is not None:  # before the convergence check: the report of a failed or unconverged solve says why
        from motionfix.report import write as write_report

        write_report(motion, result.motion, report, result=result, json_path=report.with_suffix(".metrics.json"),
                     figures=figures)
    if result.status != "converged" and not allow_unconverged:
        written = "no motion written" + (f" (the report {report} says why)" if report is not None else "")
        raise SolveError(f"the solve did not converge ({status_line(result)}); {written}{unconverged_hint}",
                         status=result.status, result=result)
    summary = clean_summary(motion, result, figures)
    summary.update({"input": input_name, "output": str(out), "frames": motion.n_frames, "fps": motion.fps,
                    "written_unconverged": result.status != "converged"})
    mf.save(result.motion, out, format=output_format)
    config.save(config_path)
    atomic_write(summary_path, json.dumps(summary, indent=2, default=json_default) + "\n")
    return result, summary


def status_line(result) -> str:
    """One line on a clean's solve: status, iterations, windows, time and the largest constraint violations."""
    s = result.stats
    return (f"{result.status}: {s.iterations} iterations, {s.windows} window(s), {s.seconds:.2f} s; "
            + ", ".join(f"{k} {v:.2g}" for k, v in s.violations.items()))


def _clean_one(args, motion, config, out: Path, report: Path | None) -> None:
    """Clean one motion and write ``out``, its sidecars and (optionally) the report."""
    config_path, summary_path = sidecar_paths(out)
    result, _ = clean_to_files(motion, config, out, report, input_name=str(args.input),
                               allow_unconverged=args.allow_unconverged, output_format=getattr(args, "to", None),
                               unconverged_hint="; use --allow-unconverged to write it anyway")
    line = status_line(result)
    if not args.quiet:
        print(f"{args.input} -> {out}: {line}")
        for w in result.warnings:
            print(f"warning: {w}")
        for w in motion.metadata.get("warnings", ()) or ():
            print(f"warning (input): {w}")
        if result.status != "converged":
            print(f"warning: written although the solve did not converge (status {result.status}); "
                  f"see {summary_path}")
        print(f"config: {config_path}; summary: {summary_path}" + (f"; report: {report}" if report else ""))
