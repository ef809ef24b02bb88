"""Every figure the report and the clean summary share, computed once from ``(input, output, result)``.

:func:`compute` resolves the ground and the contact schedule the motions are scored with (the cleaner's, else
detected), scores the input, the output and the ground truth (:func:`motionfix.metrics.evaluate`), scores the input
and the output without anybody's contact labels (:func:`motionfix.metrics.label_free`), runs the plausibility checks
of the output against the input (:func:`motionfix.plausibility.check`), records what the dynamics stage measured
itself, and judges (:func:`motionfix.report.verdict.judge`). The HTML report (:func:`motionfix.report.gather`)
shows exactly these numbers, and ``motionfix clean`` writes :meth:`Figures.to_json` into ``OUT.clean.json`` under
``"figures"``, so the summary and the report cannot disagree.

Two residuals are kept apart by name: ``metrics.after.dynamics_residual_bw`` is the metric (inverse centroidal
dynamics with the scoring schedule's contacts and the motion's own resting points, the same function for every
motion), ``dynamics_stage.residual_bw`` is what the cleaner's dynamics stage reported about its own solution (its
own contacts and QP forces). Only the former is compared with the input and judged.

:func:`score_estimate` scores a real estimate (no ground truth) on the label-free figures side by side with the
baseline filters and a cleaned motion, for ``motionfix bench --estimates``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .arrays import jsonable
from .motion import Motion

__all__ = ["Figures", "compute", "clean_summary", "EstimateScores", "score_estimate", "FILTERS", "SAVGOL_WINDOWS",
           "SCHEMA"]

#: ``Figures.to_json()["schema"]``.
SCHEMA = "motionfix.figures/1"

#: The key under the cleaned motion's ``metadata["clean"]`` where trajopt records the vertical shift (m) it applied
#: to put the input onto the floor y = 0 (0.0: not moved; ``trajopt.result.INPUT_MOVED_KEY``).
_MOVED_KEY = "input_moved_m"


def _check_compatible(name: str, a: Motion, ref: Motion) -> None:
    if a.skeleton != ref.skeleton:
        raise ValueError(f"{name} motion is on skeleton {a.skeleton.name!r}, the input on {ref.skeleton.name!r}")
    if a.n_frames != ref.n_frames or abs(a.fps - ref.fps) > 1e-6:
        raise ValueError(f"{name} motion has {a.n_frames} frames at {a.fps:g} fps, the input "
                         f"{ref.n_frames} at {ref.fps:g} fps: resample it to compare")


def _moved_onto_floor(after: Motion, result) -> bool:
    """Whether the cleaner moved the input vertically onto the floor: a result read back from a summary file says so
    (:attr:`SavedClean.input_moved`); an in-memory trajopt result records the shift in the motion's metadata."""
    moved = getattr(result, "input_moved", None)
    if moved is not None:
        return bool(moved)
    clean_meta = after.metadata.get("clean") or {}
    return bool(clean_meta.get(_MOVED_KEY, 0.0))


@dataclass(frozen=True, eq=False)
class Figures:
    """The shared figures of one clean (see the module docstring).

    Attributes:
        after: the output motion judged (``None`` when the clean produced nothing usable).
        metrics: ``{"before": {...}, "after": {...} | None, "ground_truth": {...} | None}`` from
            :func:`motionfix.metrics.evaluate` with :attr:`contacts` and the grounds below.
        label_free: ``{"before": {...}, "after": {...} | None}`` from :func:`motionfix.metrics.label_free`.
        plausibility: the output's checks against the input (the input's own absolute checks when there is no
            output).
        verdict: the :class:`~motionfix.report.verdict.Verdict`.
        status: the cleaner's status (``None`` without a result); failure: why there is no output, or ``None``.
        contacts, ground: the schedule and the output's ground used; before_ground: the input's.
        dynamics_stage: what the dynamics stage reported about its own solution (``residual_bw``,
            ``input_residual_bw``, status), or ``None`` when it did not run.
        notes: ``(origin, kind, text)`` assumptions the scoring made.
    """

    after: Motion | None
    metrics: Mapping
    label_free: Mapping
    plausibility: Any
    verdict: Any
    status: str | None
    failure: str | None
    contacts: Any
    ground: Any
    before_ground: Any
    dynamics_stage: Mapping | None = None
    notes: tuple = field(default=())

    def to_json(self) -> dict:
        """The JSON both ``OUT.clean.json`` (key ``"figures"``) and the report's metrics JSON hold."""
        from .metrics import METRICS

        return jsonable({
            "schema": SCHEMA,
            "metrics": dict(self.metrics),
            "label_free": dict(self.label_free),
            "plausibility": self.plausibility.to_dict() if self.plausibility is not None else None,
            "verdict": self.verdict.to_dict(),
            "status": self.status,
            "failure": self.failure,
            "dynamics_stage": None if self.dynamics_stage is None else dict(self.dynamics_stage),
            "units": {k: v.unit for k, v in METRICS.items()},
        })


def _dynamics_stage(result) -> dict | None:
    dyn = getattr(result, "dynamics", None) if result is not None else None
    if dyn is None:  # a summary read back from OUT.clean.json keeps the stage's own summary
        dyn = getattr(result, "dynamics_summary", None) if result is not None else None
    if dyn is None:
        return None
    if isinstance(dyn, Mapping):
        get = dyn.get
    else:
        def get(k, default=None):
            return getattr(dyn, k, default)
    residual = get("mean_residual_share", None)
    if residual is None:
        residual = get("residual_bw", None)
    before = get("mean_input_residual_share", None)
    if before is None:
        before = get("input_residual_bw", None)
    flights = get("flight", None)
    flights = len(flights) if flights is not None else get("flight_phases", None)
    return {"status": get("status", None), "residual_bw": residual, "input_residual_bw": before,
            "flight_phases": flights,
            "note": "as the dynamics stage measured its own solution (its contacts and QP forces); the "
                    "dynamics_residual_bw metric is computed the same way for every motion"}


def compute(before: Motion, after: Motion | None, result=None, ground_truth: Motion | None = None) -> Figures:
    """The shared figures of ``before`` (the input) -> ``after`` (the output; ``None``: ``result.motion``).

    Args:
        before: the input motion.
        after: the cleaned motion, or ``None``.
        result: the cleaner's :class:`trajopt.CleanResult`, a :class:`motionfix.report.SavedClean` read back from
            ``OUT.clean.json``, or ``None`` (then contacts and ground are detected: on the ground truth if given,
            else on the output, else on the input; one schedule scores every motion).
        ground_truth: a reference motion with the same frames, for the error metrics.

    Raises:
        TypeError: ``before`` is not a Motion. ValueError: motions of different skeletons, lengths or rates.
    """
    from .contacts import detect_contacts, estimate_ground
    from .metrics import METRICS, evaluate, label_free
    from .plausibility import check
    from .report.verdict import judge

    if not isinstance(before, Motion):
        raise TypeError(f"before must be a Motion, got {type(before).__name__}")
    status = getattr(result, "status", None) if result is not None else None
    failure = None
    if after is None and result is not None:
        after = getattr(result, "motion", None)
    if status == "failed":
        # a failed solve's motion is not a result (trajopt returns the input): show the input only, and say why
        failure = "the cleaner's status is 'failed'"
        warnings = tuple(getattr(result, "warnings", ()) or ())
        if warnings:
            failure += " (" + "; ".join(warnings) + ")"
        after = None
    elif after is None:
        failure = "no cleaned motion was given" if result is None else "the cleaner returned no motion"
    elif after is before:
        failure = "the cleaner returned its input unchanged"
        after = None
    if after is not None:
        _check_compatible("the cleaned", after, before)
    if ground_truth is not None:
        _check_compatible("the ground-truth", ground_truth, before)

    notes: list[tuple[str, str, str]] = []
    contacts = getattr(result, "contacts", None) if result is not None else None
    ground = getattr(result, "ground", None) if result is not None else None
    reference, ref_label = next((m, label) for m, label in ((ground_truth, "ground-truth"), (after, "cleaned"),
                                                            (before, "input")) if m is not None)
    if ground is None:
        ground, gnotes = estimate_ground(reference)
        notes += [("report", "assumption", f"{n} (estimated by the report from the {ref_label} motion)")
                  for n in gnotes]
    if contacts is None:
        contacts = detect_contacts(reference, ground)
        notes.append(("report", "assumption", f"contacts detected by the report on the {ref_label} motion; the same "
                                              "schedule scores every motion"))
    notes += [("contacts", "assumption", n) for n in getattr(contacts, "notes", ())]
    before_ground = ground
    if after is not None and _moved_onto_floor(after, result):
        # the cleaner moved the input so that the ground it fitted to it became y = 0: score the input against that
        # same fitted ground in the input's own frame (the fit is deterministic), not against the moved floor
        before_ground, _ = estimate_ground(before)
        scored = "the input and the ground truth (in the input's frame) are" if ground_truth is not None else \
            "the input is"
        notes.append(("report", "assumption", f"{scored} scored against the ground fitted to the input "
                                              f"({before_ground!r}); the cleaned motion against {ground!r}, where "
                                              "the cleaner moved it"))

    metrics = {"before": evaluate(before, ground_truth, contacts=contacts, ground=before_ground),
               "after": None if after is None else evaluate(after, ground_truth, contacts=contacts, ground=ground),
               "ground_truth": None if ground_truth is None else evaluate(ground_truth, contacts=contacts,
                                                                            ground=before_ground)}
    free = {"before": label_free(before, before_ground),
            "after": None if after is None else label_free(after, ground)}
    if after is not None:
        plaus = check(after, before, ground=ground, before_ground=before_ground)
    else:
        plaus = check(before, None, ground=before_ground)
    verdict = judge(metrics["before"], metrics["after"], METRICS, status=status, failure=failure,
                    ground_truth=metrics["ground_truth"], plausibility=plaus)
    return Figures(after, metrics, free, plaus, verdict, status, failure, contacts, ground, before_ground,
                   _dynamics_stage(result), tuple(notes))


def clean_summary(before: Motion, result, figures: Figures | None = None) -> dict:
    """``OUT.clean.json``'s content: ``result.summary()`` (status, solver statistics, objective, contacts, ground,
    config, the dynamics stage's own summary) plus ``"figures"``: :meth:`Figures.to_json` of
    ``compute(before, result.motion, result)`` (or of ``figures``, computed by the caller for the same arguments),
    the numbers the report shows.

    ``motionfix clean`` calls ``figs = compute(motion, result.motion, result)``, passes ``figures=figs`` to
    :func:`motionfix.report.write` and writes ``clean_summary(motion, result, figs)``.
    """
    figs = compute(before, getattr(result, "motion", None), result) if figures is None else figures
    out = dict(result.summary())
    out["figures"] = figs.to_json()
    return out


# ---- real estimates: label-free scores of the input, the filters and a cleaned motion --------------------------------
#: Savitzky-Golay windows tried (frames, odd); the one with the best label-free score is reported.
SAVGOL_WINDOWS: tuple[int, ...] = (9, 15, 21, 31, 45, 61)


def _filter(name: str) -> Callable[[Motion], Motion]:
    """The baseline filter ``name`` at its default settings (Savitzky-Golay is run per window instead)."""
    from . import baselines

    return {"butterworth": baselines.butterworth, "gaussian": baselines.gaussian,
            "one_euro": baselines.one_euro}[name]


#: The baseline filters :func:`score_estimate` runs (Savitzky-Golay over :data:`SAVGOL_WINDOWS`).
FILTERS: tuple[str, ...] = ("butterworth", "savgol", "gaussian", "one_euro")

#: The label-free figures a filter is ranked by (lower is better each): the ratio to the raw input's, averaged.
_RANK = ("foot_skating_label_free_mm_per_frame", "penetration_mean_mm", "dynamics_residual_bw")


@dataclass(frozen=True, eq=False)
class EstimateScores:
    """Label-free scores of one real estimate (:func:`score_estimate`).

    Attributes:
        rows: name (``"input"``, ``"butterworth"``, ``"savgol"``, ``"gaussian"``, ``"one_euro"``, ``"cleaned"``) ->
            :func:`motionfix.metrics.label_free` figures plus ``"plausible"`` (bool) and ``"reasons"`` (the failed
            checks' sentences; each filtered / cleaned motion against the input, the input on its own).
        best_filter: the filter with the lowest mean ratio of :data:`_RANK` figures to the input's, among those
            that pass the plausibility checks (all of them where none does).
        savgol_window: the Savitzky-Golay window reported (the best of :data:`SAVGOL_WINDOWS` by the same rank; a
            window so wide that the pose changes implausibly only where every window does).
        ratios: figure -> best filter's value / cleaned value (``None`` without a cleaned motion; ``inf`` where the
            cleaned value is 0 and the filter's not).
        verdict_level: the cleaned motion's verdict level from :func:`compute` (``None`` without one).
    """

    rows: Mapping[str, Mapping[str, Any]]
    best_filter: str
    savgol_window: int
    ratios: Mapping[str, float] | None
    verdict_level: str | None

    def to_json(self) -> dict:
        return jsonable({"rows": dict(self.rows), "best_filter": self.best_filter,
                          "savgol_window": self.savgol_window, "ratios": self.ratios,
                          "verdict_level": self.verdict_level})


def _rank(row: Mapping[str, Any], base: Mapping[str, Any]) -> tuple[bool, float]:
    """Sort key of a filtered motion: plausible ones first, then by the mean ratio of :data:`_RANK` to the input's."""
    return (not row["plausible"], float(np.mean([row[k] / max(base[k], 1e-9) for k in _RANK])))


def score_estimate(estimate: Motion, cleaned: Motion | None = None, result=None, *,
                   filters: Sequence[str] = FILTERS, ground=None) -> EstimateScores:
    """Score a real estimate (no ground truth) label-free: the raw input, each baseline filter of it and, where
    given, a cleaned motion (``cleaned``, or ``result.motion``), side by side.

    Every motion is scored with :func:`motionfix.metrics.label_free` and :func:`motionfix.plausibility.check`
    against the input. The input and the filters are scored against ``ground`` (default: the ground fitted to the
    input, :func:`motionfix.contacts.estimate_ground`; the filters keep the input's frame); the cleaned motion against
    ``result.ground`` where a result is given (the cleaner may have moved the input onto ``y = 0``), else the same
    ground (and then with the contacts detected on the cleaned motion, for the verdict). Savitzky-Golay is run with each window of :data:`SAVGOL_WINDOWS` and reported with its best one.

    ``motionfix bench --estimates FILE ...`` calls this per file, e.g.
    ``score_estimate(m, result=trajopt.clean(m)).to_json()``.
    """
    from . import baselines
    from .contacts import estimate_ground
    from .metrics import label_free
    from .plausibility import check

    if not isinstance(estimate, Motion):
        raise TypeError(f"estimate must be a Motion, got {type(estimate).__name__}")
    unknown = [f for f in filters if f not in FILTERS]
    if unknown:
        raise ValueError(f"unknown filter(s) {unknown}; choose from {', '.join(FILTERS)}")
    g = ground if ground is not None else estimate_ground(estimate)[0]

    def row(m: Motion, g_m, against: Motion | None) -> dict:
        out: dict[str, Any] = dict(label_free(m, g_m))
        p = check(m, against, ground=g_m, before_ground=g)
        out["plausible"] = p.passed
        out["reasons"] = list(p.reasons)
        return out

    rows: dict[str, dict] = {"input": row(estimate, g, None)}
    base = rows["input"]
    window = 0
    for name in filters:
        if name == "savgol":
            best = None
            for w in SAVGOL_WINDOWS:
                if w > estimate.n_frames:
                    continue
                r = row(baselines.savgol(estimate, window=w), g, estimate)
                if best is None or _rank(r, base) < _rank(best[1], base):
                    best = (w, r)
            if best is None:
                continue
            window, rows["savgol"] = best
        else:
            rows[name] = row(_filter(name)(estimate), g, estimate)
    names = [n for n in filters if n in rows]
    best_filter = min(names, key=lambda n: _rank(rows[n], base)) if names else "input"
    if cleaned is None and result is not None:
        cleaned = getattr(result, "motion", None)
    ratios, level = None, None
    if cleaned is not None:
        if result is None:  # no cleaner's ground: score the cleaned motion against the input's ground too
            from types import SimpleNamespace

            result = SimpleNamespace(status=None, contacts=None, ground=g, motion=cleaned)
        figs = compute(estimate, cleaned, result)
        level = figs.verdict.level
        rows["cleaned"] = dict(figs.label_free["after"])
        rows["cleaned"]["plausible"] = figs.plausibility.passed
        rows["cleaned"]["reasons"] = list(figs.plausibility.reasons)
        bf = rows[best_filter]
        ratios = {k: (bf[k] / rows["cleaned"][k] if rows["cleaned"][k] > 0 else
                      (float("inf") if bf[k] > 0 else 1.0)) for k in _RANK}
    return EstimateScores(rows, best_filter, window, ratios, level)
