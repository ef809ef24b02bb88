"""The HTML quality report: one self-contained page comparing a motion before and after cleaning.

>>> from motionfix import report
>>> report.write(before, after, "report.html", result=clean_result, ground_truth=None)   # doctest: +SKIP

The page (no network, no CDN; opens offline) holds a verdict in words, the metrics table (units from
:data:`motionfix.metrics.METRICS`), foot heights with contact intervals and the ground, centre of mass and vertical
ground reaction force when the cleaner's dynamics stage ran, per-joint jitter, per-joint angular velocity histograms,
the solver's status / iterations / time / objective terms, every assumption and warning, and a 3D player of the
before / after (/ ground truth) skeletons overlaid, written in plain JavaScript on a ``<canvas>``.

A failed clean (``after=None``, or a result whose status is ``"failed"`` / ``"infeasible"``) still renders: the page
shows the input, says that and why the clean failed, and judges the input against the thresholds.

Every number the page and its JSON show comes from one call, :func:`motionfix.figures.compute` (the metrics, the
label-free figures, the plausibility checks of the output against the input, the verdict); ``motionfix clean``
writes the same :meth:`~motionfix.figures.Figures.to_json` into ``OUT.clean.json``. A failed plausibility check
(flight or an apex the input does not support, feet hovering in stance, implausible root speed or height, a large
pose change) makes the verdict CHECK with its reason in words, whatever the metrics say.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from ..motion import Motion
from .page import ReportContent, gather, player_data, render_html
from .summary import SavedClean, load_clean_summary, summary_path_for
from .verdict import THRESHOLDS, Verdict, judge

__all__ = ["write", "render", "gather", "ReportContent", "Verdict", "judge", "THRESHOLDS", "player_data",
           "SavedClean", "load_clean_summary", "summary_path_for"]


def render(before: Motion, after: Motion | None, result=None, ground_truth: Motion | None = None, *,
           title: str | None = None, video: str | Path | None = None,
           imitation: str | Path | None = None, figures=None) -> tuple[str, ReportContent]:
    """The report page as an HTML string, and the :class:`ReportContent` it shows (``figures``: see :func:`write`)."""
    content = gather(before, after, result=result, ground_truth=ground_truth, figures=figures)
    return render_html(content, title=title, video=video, imitation=imitation), content


def write(before: Motion, after: Motion | None, path: str | Path, result=None, ground_truth: Motion | None = None,
          *, json_path: str | Path | None = None, video: str | Path | None = None, title: str | None = None,
          imitation: str | Path | None = None, figures=None) -> Path:
    """Write the report for ``before`` -> ``after`` to ``path`` (atomically) and return ``path``.

    Args:
        before: the input motion.
        after: the cleaned motion, or ``None`` (then ``result.motion`` if a result is given; a failed result is
            reported as a failure).
        path: the ``.html`` file to write. The motions' source files are never overwritten.
        result: the cleaner's :class:`trajopt.CleanResult` (status, stats, objective, contacts, ground, dynamics,
            warnings), or ``None``.
        ground_truth: a reference motion with the same frames, for error metrics.
        json_path: also write the metrics JSON (before / after / ground truth, units, verdict, solver stats) here.
        video: a video file beside the report to embed with ``<video>`` (see :mod:`motionfix.video`).
        title: page title (default from the input's source file).
        imitation: a ``motionfix imitate`` run folder (of the cleaned motion): its learning curves and tracking
            reward terms are shown (read from its ``log.json``).
        figures: the :class:`motionfix.figures.Figures` of exactly these arguments, when the caller computed them
            already (``motionfix clean`` computes them once for its summary and its report); ``None`` computes them.
    """
    from ..fileio import atomic_write, check_output_path

    for role, m in (("before", before), ("after", after), ("ground_truth", ground_truth)):
        if m is not None and not isinstance(m, Motion):
            raise TypeError(f"{role} must be a Motion (load files with motionfix.load), got {type(m).__name__}")
    if before is None:
        raise TypeError("before must be a Motion, got None")
    path = Path(path)
    inputs = [m.metadata.get("source") for m in (before, after, ground_truth) if m is not None]
    check_output_path(path, inputs)  # fail before computing anything
    if video is not None:  # the page links the video relative to itself
        video = Path(os.path.relpath(Path(video).resolve(), path.resolve().parent))
    html, content = render(before, after, result=result, ground_truth=ground_truth, title=title, video=video,
                           imitation=imitation, figures=figures)
    atomic_write(path, html, inputs=inputs)
    if json_path is not None:
        atomic_write(json_path, json.dumps(content.to_json(), indent=2, allow_nan=False) + "\n",
                     inputs=inputs + [path])
    return path
