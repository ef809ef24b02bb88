"""The report's summary in words: what changed and what is still wrong, judged against stated thresholds.

:data:`THRESHOLDS` says, per metric name of :data:`motionfix.metrics.METRICS`, the value at or beyond which a clean
motion is still considered wrong (in the metric's own unit). Where peers publish a number the threshold is set near
it (SimPoE on H36M: accel error 6.7 mm/frame^2, foot sliding 3.4 mm, penetration 1.6 mm); the rest follow from what a
physics-based imitation tolerates (DeepMimic needs feet on, not under, the ground, and no unexplained external force).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

__all__ = ["THRESHOLDS", "GT_FACTOR", "GT_SLACK", "PRIMARY", "RELATIVE_CHANGE", "ABSOLUTE_CHANGE", "Finding",
           "Verdict", "judge", "change"]

#: metric name -> the value a cleaned motion should stay below (units of the metric). Metrics not listed are only
#: judged by their change.
THRESHOLDS: dict[str, float] = {
    "accel_error_mm_per_frame2": 7.0,
    "foot_skating_mm_per_frame": 3.5,
    "penetration_mean_mm": 2.0,
    "penetration_max_mm": 20.0,
    "dynamics_residual_bw": 0.10,
    "joint_limit_violation_rad": 0.02,
}

#: Reference-free metrics that, with a ground truth given, should come within this factor of the ground truth's own
#: value (plus :data:`GT_SLACK`, in the metric's unit, for values near zero).
GT_FACTOR: float = 1.5
GT_SLACK: dict[str, float] = {"jitter_m_per_s3": 5.0, "angular_velocity_p95_rad_per_s": 0.5}

#: The metrics the summary names one by one; changes of the others are counted ("and 5 more").
PRIMARY: tuple[str, ...] = ("mpjpe_mm", "accel_error_mm_per_frame2", "jitter_m_per_s3", "foot_skating_mm_per_frame",
                            "penetration_mean_mm", "dynamics_residual_bw", "joint_limit_violation_rad")

#: A relative change smaller than this counts as "unchanged".
RELATIVE_CHANGE: float = 0.03

#: Per unit, an absolute change smaller than this counts as "unchanged" too (whatever its relative size: 0 -> 1e-9 mm
#: is no change), as does a change that the shown three significant digits do not show.
ABSOLUTE_CHANGE: dict[str, float] = {"mm": 0.05, "mm/frame": 0.05, "mm/frame^2": 0.05, "m/s^2": 0.005,
                                     "m/s^3": 0.05, "share": 0.002, "rad": 1e-4, "rad/s": 0.01,
                                     "body weight": 0.002, "N": 0.5, "N m": 0.1}


@dataclass(frozen=True)
class Finding:
    """One sentence of the verdict. ``kind``: ``"good"`` (improved / within threshold), ``"bad"`` (worse, or still
    beyond the threshold), ``"warn"`` (a caveat), ``"info"``."""

    kind: str
    text: str


@dataclass(frozen=True)
class Verdict:
    """The summary: a headline (``ok``: usable result; ``warn``: usable with problems; ``bad``: failed) and findings."""

    level: str
    headline: str
    findings: tuple[Finding, ...]

    def to_dict(self) -> dict:
        return {"level": self.level, "headline": self.headline,
                "findings": [{"kind": f.kind, "text": f.text} for f in self.findings]}


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return str(v)
    a = abs(v)
    if a < 1e-9:
        return "0"
    return f"{v:.3g}" if a < 1000 else f"{v:,.0f}"


def change(name: str, before: float, after: float, infos: Mapping) -> str | None:
    """``"better"``, ``"worse"`` or ``None`` (unchanged: below :data:`RELATIVE_CHANGE` relatively, below the unit's
    :data:`ABSOLUTE_CHANGE`, or equal at the three significant digits shown, or not finite) for metric ``name``."""
    b, a = float(before), float(after)
    if not (math.isfinite(a) and math.isfinite(b)):
        return None
    scale = max(abs(b), abs(a), 1e-12)
    if abs(a - b) / scale < RELATIVE_CHANGE or abs(a - b) < ABSOLUTE_CHANGE.get(_unit(infos, name), 0.0):
        return None
    if _fmt(a) == _fmt(b):
        return None
    lower = bool(getattr(infos.get(name), "lower_is_better", True))
    return "better" if (a < b) == lower else "worse"


def judge(before: Mapping[str, float], after: Mapping[str, float] | None, infos: Mapping, *, status: str | None,
          failure: str | None = None, thresholds: Mapping[str, float] = THRESHOLDS,
          ground_truth: Mapping[str, float] | None = None, plausibility=None) -> Verdict:
    """Compare metric dicts (``before``, ``after`` from :func:`motionfix.metrics.evaluate`) and say what it means.

    Args:
        before, after: metric name -> value; ``after`` is ``None`` when the clean produced nothing usable.
        infos: :data:`motionfix.metrics.METRICS` (label, unit, lower_is_better per name).
        status: the cleaner's status (``"converged"``, ...) or ``None`` when the "after" motion was given directly.
        failure: why the clean failed, when it did.
        ground_truth: the ground truth's own metric values: reference-free metrics in :data:`GT_SLACK` (jitter,
            angular speed) should come within :data:`GT_FACTOR` of them.
        plausibility: a :class:`motionfix.plausibility.Plausibility` of the cleaned motion against its input (or of
            the input alone when nothing was cleaned): each failed check is a finding with its reason in words, and
            any one of them makes the verdict CHECK (``"warn"``) at best, whatever the metrics say.
    """
    findings: list[Finding] = []
    implausible = [] if plausibility is None else list(plausibility.failed)
    if after is None or failure is not None:
        reason = failure or f"the cleaner's status is {status!r}"
        findings.append(Finding("bad", f"No cleaned motion to judge: {reason}."))
        for name, v in before.items():
            t = thresholds.get(name)
            if t is not None and math.isfinite(v) and v > t:
                unit = _unit(infos, name)
                findings.append(Finding("bad", f"The input's {_label(infos, name)} is {_fmt(v)} {unit}, above the "
                                               f"{_fmt(t)} {unit} threshold.".replace("  ", " ")))
        findings += [Finding("bad", "Input: " + c.text) for c in implausible]
        return Verdict("bad", "Cleaning failed", tuple(findings))

    improved, worse, still = [], [], []
    for name in after:
        if name not in before or name not in infos:
            continue
        b, a = float(before[name]), float(after[name])
        if not (math.isfinite(a) and math.isfinite(b)):
            continue
        lower = bool(getattr(infos[name], "lower_is_better", True))
        label, unit = _label(infos, name), _unit(infos, name)
        moved = f"{_fmt(b)} \u2192 {_fmt(a)} {unit}".rstrip()
        kind = change(name, b, a, infos)
        if kind is not None:
            pct = abs(a - b) / max(abs(b), 1e-12) * 100
            pct_s = f" ({'-' if a < b else '+'}{pct:.0f}%)" if abs(b) > 1e-12 else ""
            (improved if kind == "better" else worse).append((name, f"{label} {moved}{pct_s}"))
        t = thresholds.get(name)
        if t is not None and lower and a > t:
            still.append(f"{label} is {_fmt(a)} {unit}, above the {_fmt(t)} {unit} threshold".replace("  ", " "))
        g = None if ground_truth is None else ground_truth.get(name)
        if g is not None and name in GT_SLACK and math.isfinite(g) and a > GT_FACTOR * g + GT_SLACK[name]:
            still.append(f"{label} is {_fmt(a)} {unit}, {a / max(g, 1e-12):.1f}x the ground truth's {_fmt(g)}"
                         .replace("  ", " "))
    if status == "infeasible":
        findings.append(Finding("bad", "The solver could not satisfy the constraints (status 'infeasible'): "
                                       "do not use this motion as it is."))
    elif status is not None and status != "converged":
        findings.append(Finding("warn", f"The solver stopped with status {status!r}: the result is not an optimum."))
    if improved:
        findings.append(Finding("good", "Improved: " + _listing(improved) + "."))
    if worse:
        findings.append(Finding("bad", "Worse: " + _listing(worse) + "."))
    if not improved and not worse:
        findings.append(Finding("info", "No metric changed by more than "
                                        f"{RELATIVE_CHANGE * 100:.0f}%: the motion is essentially unchanged."))
    for c in implausible:
        findings.append(Finding("bad", c.text))
    if still:
        findings.append(Finding("bad", "Still wrong: " + "; ".join(still) + "."))
    else:
        judged = [n for n in after if n in thresholds]
        if judged:
            findings.append(Finding("good", "Every thresholded metric is within its threshold ("
                                    + ", ".join(_label(infos, n) for n in judged) + ")."))
    if status == "infeasible":
        level, head = "bad", "Clean infeasible: the result violates its constraints"
    elif status is not None and status != "converged":
        level, head = "warn", f"Cleaned, but the solver did not converge ({status})"
    elif implausible:
        level, head = "warn", ("Cleaned, but implausible: " + ", ".join(_CHECK_WORDS.get(c.name, c.name)
                                                                         for c in implausible))
    elif still or worse:
        level, head = "warn", "Cleaned, with remaining problems"
    else:
        level, head = "ok", "Cleaned: the motion is within every threshold"
    return Verdict(level, head, tuple(findings))


#: Headline words of the failed plausibility checks (:mod:`motionfix.plausibility`).
_CHECK_WORDS = {"flight": "flight the input does not support", "apex": "flight apex above the input's",
                "hovering": "feet hovering in stance", "root_speed": "root speed", "root_height": "root height",
                "pose_change": "large pose change from the input"}


def _listing(items: list[tuple[str, str]]) -> str:
    """The primary metrics' clauses in full, the rest counted; all of them in full when there are few."""
    if len(items) <= 4:
        return "; ".join(text for _, text in items)
    main = [text for name, text in items if name in PRIMARY]
    rest = len(items) - len(main)
    if not main:
        return "; ".join(text for _, text in items[:3]) + f"; and {len(items) - 3} more (see the table)"
    return "; ".join(main) + (f"; and {rest} more (see the table)" if rest else "")


def _label(infos, name: str) -> str:
    info = infos.get(name)
    return getattr(info, "label", None) or name


def _unit(infos, name: str) -> str:
    info = infos.get(name)
    return getattr(info, "unit", "") or ""
