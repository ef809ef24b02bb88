"""Real estimates, no ground truth: the raw input, each baseline filter and ``trajopt.clean`` side by side.

``motionfix bench --estimates FILE ...`` and ``benchmarks/bench_estimates.py`` call :func:`score_estimates`: per
file, :func:`motionfix.figures.score_estimate` scores the input, Butterworth, Savitzky-Golay (its best window),
Gaussian and One-Euro and the cleaned motion on label-free figures (skating where a foot point is below 2.5 cm in two
consecutive frames, penetration, the dynamics residual with each motion's own contacts, jitter) with the
plausibility checks against the input, and the verdict is the report's (:func:`motionfix.figures.compute`).
:func:`estimates_markdown` writes the table and the best-filter / cleaned ratios (target of issue 26: >= 3 on
skating, penetration and the dynamics residual; no verdict OK on a clip whose plausibility checks fail).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Mapping, Sequence

__all__ = ["score_estimates", "estimates_markdown", "TARGET_FIGURES"]

#: figures whose best-filter / cleaned ratio issue 26 asks to be at least 3
TARGET_FIGURES = ("foot_skating_label_free_mm_per_frame", "penetration_mean_mm", "dynamics_residual_bw")


def score_estimates(files: Mapping[str, str | Path] | Sequence[str | Path], *, config=None,
                    reader_options: Mapping[str, Any] | None = None, log=None) -> dict[str, dict]:
    """Clean each estimate and score it against the filters (module docstring).

    Args:
        files: paths (named by file name) or ``{name: path}``.
        config: a ``trajopt.CleanConfig`` (default: the defaults).
        reader_options: keyword options of :func:`motionfix.load` for every file.
        log: called with one line per clip (e.g. ``print``).

    Returns:
        name -> JSON-ready dict: frames, fps, status, clean seconds, ``rows`` / ``best_filter`` / ``savgol_window`` /
        ``ratios`` (:class:`motionfix.figures.EstimateScores`), the verdict, the plausibility checks and what the
        dynamics stage reported about its own solution.
    """
    import motionfix as mf
    import trajopt
    from motionfix import figures

    named = dict(files) if isinstance(files, Mapping) else {Path(str(f)).name: f for f in files}
    if not named:
        raise ValueError("score_estimates needs at least one estimate file")
    out = {}
    for name, path in named.items():
        m = mf.load(path, **dict(reader_options or {}))
        t0 = time.perf_counter()
        result = trajopt.clean(m, config) if config is not None else trajopt.clean(m)
        seconds = time.perf_counter() - t0
        scores = figures.score_estimate(m, result=result)
        figs = figures.compute(m, result.motion, result)
        out[name] = {"file": str(path), "frames": m.n_frames, "fps": m.fps, "status": result.status,
                     "clean_seconds": seconds, **scores.to_json(), "verdict": figs.verdict.to_dict(),
                     "plausibility": figs.plausibility.to_dict(), "dynamics_stage": figs.to_json()["dynamics_stage"]}
        if log is not None:
            log(f"{name}: {m.n_frames} frames, {result.status}, best filter {scores.best_filter}, ratios "
                + ", ".join(f"{k} {v:.3g}" for k, v in (scores.ratios or {}).items() if v is not None)
                + f"; verdict {figs.verdict.level}")
    return out


def _f(v, digits: int = 3) -> str:
    if v is None:
        return "-"
    if v == 0:
        return "0"
    return f"{v:.{digits}g}"


def estimates_markdown(out: Mapping[str, Mapping[str, Any]]) -> str:
    """The tables of :func:`score_estimates`' result: every motion's figures, then the ratios and verdicts."""
    lines = ["# Real estimates: label-free figures, input vs filters vs trajopt.clean", "",
             "No ground truth; every motion scored alike: skating where a foot point is below 2.5 cm in two "
             "consecutive frames (mm/frame), penetration of the lowest body point (mean and max mm), dynamics "
             "residual with the contacts the motion itself shows (body weight), jitter (m/s^3). `plausible`: the "
             "plausibility checks against the input (`motionfix.plausibility`).", "",
             "| clip | motion | skating lf | pen. mean | pen. max | dyn. res. | jitter | plausible |",
             "|---|---|---:|---:|---:|---:|---:|---|"]
    for clip, d in out.items():
        for row, r in d["rows"].items():
            label = row + (f" (window {d['savgol_window']})" if row == "savgol" else "") + \
                (" **best filter**" if row == d["best_filter"] else "")
            lines.append(f"| {clip} | {label} | {_f(r['foot_skating_label_free_mm_per_frame'])} | "
                         f"{_f(r['penetration_mean_mm'])} | {_f(r['penetration_max_mm'])} | "
                         f"{_f(r['dynamics_residual_bw'])} | {_f(r['jitter_m_per_s3'])} | "
                         f"{'yes' if r['plausible'] else 'NO: ' + '; '.join(r['reasons'])} |")
    lines += ["", "## Best filter / cleaned (target: >= 3 on each) and the verdict", "",
              "| clip | frames | status | best filter | skating lf | penetration | dyn. residual | verdict | plausible "
              "| dyn. stage's own residual |", "|---|---:|---|---|---:|---:|---:|---|---|---:|"]
    met = {k: 0 for k in TARGET_FIGURES}
    for clip, d in out.items():
        r = d["ratios"] or {}
        for k in TARGET_FIGURES:
            met[k] += int((r.get(k) is None and d["rows"]["cleaned"][k] == 0) or (r.get(k) or 0) >= 3)
        ratio = [("inf" if r.get(k) is None else _f(r[k])) for k in TARGET_FIGURES]
        ds = d.get("dynamics_stage") or {}
        lines.append(f"| {clip} | {d['frames']} | {d['status']} | {d['best_filter']} | " + " | ".join(ratio)
                     + f" | {d['verdict']['level']} | {'yes' if d['plausibility']['passed'] else 'NO'} | "
                     f"{_f(ds.get('residual_bw'))} |")
    n = len(out)
    lines += ["", "Clips meeting the 3x target: " + ", ".join(f"{k} {met[k]}/{n}" for k in TARGET_FIGURES) + ". "
              "`inf`: the cleaned value is 0. The dynamics stage's own residual is what the stage reported for its "
              "solution with its own contacts and forces; the dyn. residual columns are the metric, the same "
              "function for every motion.", ""]
    return "\n".join(lines)
