"""Assemble the report page: gather what the motions, the metrics and the cleaner's result say, then fill the template.

The page is one self-contained HTML file: inline CSS, inline SVG plots, the motion data as JSON in a
``<script type="application/json">`` element and the player as inline JavaScript. Nothing is fetched.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import re
from dataclasses import dataclass, field
from html import escape
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import FormatError
from ..arrays import jsonable
from ..motion import Motion
from . import plots
from .plots import Band, Series
from .verdict import Verdict, change

__all__ = ["ReportContent", "gather", "render_html", "player_data", "TRACK_COLORS"]

#: Player colours of the tracks (the CSS uses the same values for the plot series).
TRACK_COLORS = {"ground_truth": "#3b3b3b", "before": "#e4572e", "after": "#1f6fd1"}
_TRACK_LABELS = {"ground_truth": "ground truth", "before": "before", "after": "after"}


@dataclass
class ReportContent:
    """Everything the page shows, computed once (the metrics JSON is :meth:`to_json`).

    Attributes:
        before, after, ground_truth: the motions (``after`` is ``None`` when the clean produced nothing usable).
        result: the cleaner's result (``trajopt.CleanResult`` or a :class:`SavedClean` read back), or ``None``.
        metrics: ``{"before": {...}, "after": {...} | None, "ground_truth": {...} | None}`` from
            :func:`motionfix.metrics.evaluate` (the ground truth's own values are a reference column).
        verdict: the summary in words.
        status: the cleaner's status, or ``None`` when no result was given.
        failure: why the clean failed (``None`` when it did not).
        contacts, ground: the contact schedule and ground the metrics and plots use.
        notes: ``(origin, kind, text)`` tuples: every assumption and warning of the readers, the cleaner and the
            report itself, each once.
        before_ground: the ground the input (and the ground truth) is scored against: ``ground``, or, where the
            cleaner moved the input onto the floor, the ground fitted to the input in its own frame.
        figures: the :class:`motionfix.figures.Figures` every number above comes from (``OUT.clean.json`` holds
            the same under ``"figures"``).
    """

    before: Motion
    after: Motion | None
    ground_truth: Motion | None
    result: Any
    metrics: dict
    verdict: Verdict
    status: str | None
    failure: str | None
    contacts: Any
    ground: Any
    notes: list = field(default_factory=list)
    before_ground: Any = None
    figures: Any = None

    def to_json(self) -> dict:
        """The metrics JSON written beside the report for pipelines."""
        from ..metrics import METRICS

        out = {
            "before": jsonable(self.metrics.get("before")),
            "after": jsonable(self.metrics.get("after")),
            "ground_truth": jsonable(self.metrics.get("ground_truth")),
            "units": {k: getattr(v, "unit", "") for k, v in METRICS.items()},
            "status": self.status,
            "failure": self.failure,
            "verdict": self.verdict.to_dict(),
            "frames": self.before.n_frames,
            "fps": self.before.fps,
            "sources": {k: (m.metadata.get("source") if m is not None else None)
                        for k, m in (("before", self.before), ("after", self.after),
                                     ("ground_truth", self.ground_truth))},
            "notes": [{"origin": o, "kind": k, "text": t} for o, k, t in self.notes],
        }
        if self.figures is not None:
            out["figures"] = self.figures.to_json()
        stats = getattr(self.result, "stats", None)
        if stats is not None:
            out["solver"] = jsonable(_fields(stats))
        objective = getattr(self.result, "objective", None)
        if objective:
            out["objective"] = jsonable(dict(objective))
        dyn = getattr(self.result, "dynamics", None)
        if dyn is not None:
            out["dynamics"] = jsonable({k: getattr(dyn, k, None) for k in (
                "status", "iterations", "seconds", "body_weight", "mean_residual_share", "mean_input_residual_share")})
        return out




def _fields(obj) -> dict:
    import dataclasses

    if dataclasses.is_dataclass(obj):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return dict(obj)
    return {k: v for k, v in vars(obj).items() if not k.startswith("_")}


# ---- gathering ------------------------------------------------------------------------------------------------------
def gather(before: Motion, after: Motion | None, result=None, ground_truth: Motion | None = None, *,
           figures=None) -> ReportContent:
    """What the report shows: the shared figures (:func:`motionfix.figures.compute`: metrics, label-free figures,
    plausibility checks, verdict, contacts, ground), plus every reader's and the cleaner's notes. ``figures``: those
    figures, when the caller computed them for exactly these arguments already."""
    from ..figures import compute

    figs = compute(before, after, result=result, ground_truth=ground_truth) if figures is None else figures
    after = figs.after
    notes: list[tuple[str, str, str]] = list(figs.notes)
    for label, m in (("input", before), ("cleaned", after), ("ground truth", ground_truth)):
        if m is None:
            continue
        for kind in ("assumptions", "warnings"):
            for text in m.metadata.get(kind, ()) or ():
                notes.append((label, kind[:-1], str(text)))
        fidelity = m.metadata.get("fidelity")
        if fidelity:
            notes.append((label, "assumption", f"retargeting fidelity: {fidelity}"))
    if result is not None:
        for text in getattr(result, "warnings", ()) or ():
            notes.append(("cleaner", "warning", str(text)))
        for text in getattr(getattr(result, "dynamics", None), "warnings", ()) or ():
            notes.append(("dynamics stage", "warning", str(text)))
        for text in getattr(result, "assumptions", ()) or ():
            notes.append(("cleaner", "assumption", str(text)))
    # one entry per distinct (kind, text), in order of appearance (the cleaned motion inherits the input's notes)
    seen, unique = set(), []
    for n in notes:
        if n[1:] not in seen:
            seen.add(n[1:])
            unique.append(n)
    return ReportContent(before, after, ground_truth, result, dict(figs.metrics), figs.verdict, figs.status,
                         figs.failure, figs.contacts, figs.ground, unique, figs.before_ground, figs)


# ---- player data ----------------------------------------------------------------------------------------------------
def player_data(content: ReportContent, max_frames: int = 2000) -> dict:
    """The JSON the page's player reads (positions in integer millimetres; frames decimated above ``max_frames``)."""
    from ..video import figure_points

    ref = content.before
    names, parents, _ = figure_points(ref.slice(0, 1))
    step = max(1, math.ceil(ref.n_frames / max_frames))
    tracks = []
    for key, m in (("ground_truth", content.ground_truth), ("before", content.before), ("after", content.after)):
        if m is None:
            continue
        pos = figure_points(m)[2][::step]
        tracks.append({"name": key, "label": _TRACK_LABELS[key], "color": TRACK_COLORS[key],
                       "alpha": 0.55 if key == "ground_truth" else 1.0,
                       "positions": np.rint(pos * 1000).astype(np.int64).ravel().tolist()})
    contacts = None
    sched = content.contacts
    if sched is not None and sched.n_frames == ref.n_frames:
        idx = [names.index(p) for p in sched.points if p in names]
        cols = [sched.index(p) for p in sched.points if p in names]
        mask = np.asarray(sched.mask)[::step][:, cols]
        contacts = {"points": idx, "mask": mask.astype(np.int8).ravel().tolist()}
    centre = ref.root_position.mean(axis=0)
    xz = centre[[0, 2]]
    g = content.ground
    gp = [float(xz[0]), float(np.asarray(g.height(xz))), float(xz[1])]
    gn = [float(v) for v in np.asarray(g.normal(xz)).reshape(3)]
    return {"fps": ref.fps / step, "frames": int(math.ceil(ref.n_frames / step)), "points": names,
            "parents": parents, "tracks": tracks, "contacts": contacts, "ground": {"point": gp, "normal": gn}}


# ---- sections -------------------------------------------------------------------------------------------------------
def _fmt(v) -> str:
    if v is None:
        return "&ndash;"
    v = float(v)
    if not math.isfinite(v):
        return escape(str(v))
    a = abs(v)
    if a < 1e-9:
        return "0"
    if a < 1e-3 or a >= 1e5:
        return f"{v:.2e}"
    return f"{v:.4g}" if a < 100 else f"{v:,.1f}"


def _summary_html(c: ReportContent) -> str:
    v = c.verdict
    cls = {"ok": "ok", "warn": "warn", "bad": "bad"}[v.level]
    label = {"ok": "OK", "warn": "CHECK", "bad": "FAILED"}[v.level]
    items = "".join(f'<li class="{escape(f.kind)}">{escape(f.text)}</li>' for f in v.findings)
    what = []
    b, a = c.before, c.after
    what.append(f"{b.n_frames} frames at {b.fps:g} fps ({b.duration:.2f} s) on {escape(b.skeleton.name)}")
    if c.contacts is not None:
        what.append(f"{c.contacts.contact_share * 100:.0f}% of frames in contact "
                    f"(contacts {escape(str(c.contacts.source))})")
    if a is not None:
        d = np.linalg.norm(a.kinematics.positions - b.kinematics.positions, axis=-1)
        what.append(f"joints moved by the clean: mean {d.mean() * 1000:.1f} mm, max {d.max() * 1000:.1f} mm")
    return (f'<div class="verdict"><span class="status {cls}">{label}</span><strong>{escape(v.headline)}</strong>'
            f'<ul class="findings">{items}</ul></div><p class="legend-note">{"; ".join(what)}.</p>')


def _metrics_html(c: ReportContent) -> str:
    from ..metrics import METRICS

    mb, ma, mg = c.metrics["before"], c.metrics["after"], c.metrics["ground_truth"]
    names = [n for n in METRICS if n in mb or (ma and n in ma)] + \
        [n for n in mb if n not in METRICS]
    head = ["metric", "unit"] + (["ground truth"] if mg is not None else []) + ["before", "after", "change", ""]
    rows = ["<table><thead><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr></thead><tbody>"]
    for n in names:
        info = METRICS.get(n)
        label = getattr(info, "label", n) or n
        unit = getattr(info, "unit", "") or ""
        b = mb.get(n)
        a = ma.get(n) if ma else None
        cells = [f'<td title="{escape(n)}">{escape(label)}</td>', f'<td><span class="unit">{escape(unit)}</span></td>']
        if mg is not None:
            cells.append(f"<td>{_fmt(mg.get(n))}</td>")
        cells += [f"<td>{_fmt(b)}</td>"]
        cls, change_s = "", "&ndash;"
        if a is not None and b is not None and math.isfinite(a) and math.isfinite(b):
            diff = a - b
            cls = change(n, b, a, METRICS) or ""  # the verdict's own rule: unchanged metrics are neither colour
            if not cls:
                change_s = "unchanged" if abs(diff) < 1e-12 or _fmt(a) == _fmt(b) else (
                    ("+" if diff > 0 else "") + _fmt(diff))
            else:
                change_s = ("+" if diff > 0 else "") + _fmt(diff) + (
                    f" ({diff / abs(b) * 100:+.0f}%)" if abs(b) > 1e-9 else "")
        cells += [f'<td class="{cls}">{_fmt(a)}</td>', f'<td class="{cls}">{change_s}</td>',
                  f'<td class="desc">{escape(getattr(info, "description", "") or "")}</td>']
        rows.append("<tr>" + "".join(cells) + "</tr>")
    rows.append("</tbody></table>")
    note = ("Ground-truth column: the reference motion's own values. Metrics against the ground truth (errors) are "
            "those of each motion compared with it." if mg is not None else "No ground truth given: the table shows "
            "reference-free metrics only.")
    return ("".join(rows) + f'<p class="legend-note">{note} Green: better, red: worse (by 3% or more, and by more '
            'than the unit\'s smallest shown change).</p>' + _label_free_html(c))


def _label_free_html(c: ReportContent) -> str:
    """The label-free figures (nobody's contact labels) and the plausibility checks, from :attr:`figures`."""
    from ..metrics import LABEL_FREE, METRICS

    f = c.figures
    if f is None:
        return ""
    fb, fa = f.label_free.get("before"), f.label_free.get("after")
    rows = ["<h3>Label-free figures</h3><table><thead><tr><th>figure</th><th>unit</th><th>before</th><th>after</th>"
            "</tr></thead><tbody>"]
    for n in LABEL_FREE:
        info = METRICS[n]
        label = info.label + (" (own contacts)" if n == "dynamics_residual_bw" else "")
        rows.append(f'<tr><td title="label_free.{escape(n)}">{escape(label)}</td><td><span class="unit">'
                    f'{escape(info.unit)}</span></td><td>{_fmt(fb.get(n))}</td>'
                    f'<td>{_fmt(None if fa is None else fa.get(n))}</td></tr>')
    ds = f.dynamics_stage
    if ds is not None:
        rows.append('<tr><td title="dynamics_stage.residual_bw">Dyn. residual as the dynamics stage measured it'
                    f'</td><td><span class="unit">body weight</span></td><td>{_fmt(ds.get("input_residual_bw"))}'
                    f'</td><td>{_fmt(ds.get("residual_bw"))}</td></tr>')
    rows.append("</tbody></table>")
    note = ("Scored without anybody's contact labels: skating where a foot point is below 2.5 cm in two consecutive "
            "frames; the dynamics residual with the contacts each motion itself shows.")
    if ds is not None:
        note += (" The dynamics stage's own residual uses its contacts and forces; the verdict judges the metric, "
                 "computed alike for every motion.")
    items = "".join(f'<li class="{"good" if ch.passed else "bad"}">{escape(ch.text)}</li>'
                    for ch in f.plausibility.checks)
    who = "the cleaned motion against the input" if c.after is not None else "the input on its own"
    return ("".join(rows) + f'<p class="legend-note">{escape(note)}</p>'
            f'<h3>Plausibility checks ({escape(who)})</h3><ul class="findings">{items}</ul>')


def _foot_plots(c: ReportContent) -> list[str]:
    sk = c.before.skeleton
    t = c.before.times
    out = []
    for side in sorted(sk.feet):
        pts = [fp for fp in sk.foot_points if fp.side == side]
        series, bands = [], []
        styles = {"heel": "s-a", "toe": "s-c"}
        for fp in pts:
            k = [p.name for p in sk.foot_points].index(fp.name)
            for key, m, dashed in (("before", c.before, True), ("after", c.after, False)):
                if m is None:
                    continue
                y = np.asarray(m.kinematics.foot_points[:, k, 1])
                css = "s-before" if key == "before" else styles.get(fp.kind, "s-after")
                series.append(Series(t, y, f"{fp.kind} {key}", css, dashed))
        # the ground under the (cleaned) foot
        ref = c.after if c.after is not None else c.before
        k0 = [p.name for p in sk.foot_points].index(pts[0].name)
        xz = np.asarray(ref.kinematics.foot_points[:, k0][:, [0, 2]])
        series.append(Series(t, np.asarray(c.ground.height(xz), float), "ground", "s-ground"))
        if c.before_ground is not None and c.before_ground is not c.ground:
            xzb = np.asarray(c.before.kinematics.foot_points[:, k0][:, [0, 2]])
            series.append(Series(t, np.asarray(c.before_ground.height(xzb), float), "input's ground", "s-ground",
                                 True))
        if c.contacts is not None:
            for lane, fp in enumerate(pts):
                if fp.name in c.contacts.points:
                    for a, b in c.contacts.intervals(fp.name):
                        bands.append(Band(t[a], t[min(b, len(t)) - 1] + c.before.dt, f"band-{fp.kind}", lane,
                                          len(pts), f"{fp.name} contact frames {a}-{b - 1}"))
        out.append(plots.line_plot(f"foot-height-{side}", series, title=f"{side.capitalize()} foot height",
                                   xlabel="time (s)", ylabel="height (m)", bands=bands, time_cursor=True))
    return out


def _dynamics_plots(c: ReportContent) -> list[str]:
    """CoM height, vertical GRF and the dynamics residual from ``result.dynamics`` (trajopt's DynamicsResult)."""
    dyn = getattr(c.result, "dynamics", None) if c.result is not None else None
    t = c.before.times
    if dyn is None:
        msg = ("the dynamics stage did not run" if c.result is not None else "no cleaner result given")
        return [plots.empty_plot("com-height", "Centre of mass height", msg),
                plots.empty_plot("grf-vertical", "Vertical ground reaction force", msg)]
    com = _first_attr(dyn, ("com",))
    com_input = _first_attr(dyn, ("com_input",))
    forces = _first_attr(dyn, ("contact_forces",))
    series = [Series(t, np.asarray(c.before.kinematics.com[:, 1]), "before", "s-before", True)]
    if com_input is not None:
        ci = np.asarray(com_input, float)
        series.append(Series(t[: len(ci)], ci[:, 1], "kinematic stage", "s-a", True))
    if com is not None:
        cc = np.asarray(com, float)
        series.append(Series(t[: len(cc)], cc[:, 1], "after (dynamics stage)", "s-after"))
    out = [plots.line_plot("com-height", series, title="Centre of mass height", xlabel="time (s)",
                           ylabel="height (m)", time_cursor=True)]
    weight = float(_first_attr(dyn, ("body_weight",)) or c.before.skeleton.total_mass * 9.81)
    if forces is not None:
        f = np.asarray(forces, float)
        fy = f[..., 1].sum(axis=1) if f.ndim == 3 else f[:, 1]
        grf = [Series(t[: len(fy)], fy, "vertical GRF (feet)", "s-after"),
               Series(t, np.full(len(t), weight), "body weight", "s-ground", True)]
        body = _first_attr(dyn, ("body_forces",))
        if body is not None and np.asarray(body).size and np.any(np.asarray(body, float)[..., 1] != 0):
            by = np.asarray(body, float)[..., 1].sum(axis=1)  # hands, knees, back where they touch
            grf.insert(1, Series(t[: len(by)], by, "vertical GRF (hands, knees, back)", "s-a"))
        out.append(plots.line_plot("grf-vertical", grf,
                                   title="Vertical ground reaction force (sum over contacts)", xlabel="time (s)",
                                   ylabel="force (N)", time_cursor=True))
    else:
        out.append(plots.empty_plot("grf-vertical", "Vertical ground reaction force",
                                    "the dynamics result has no contact forces"))
    share, share_in = _first_attr(dyn, ("residual_share",)), _first_attr(dyn, ("input_residual_share",))
    if share is not None:
        rs = [Series(t[: len(share)], np.asarray(share, float), "after", "s-after")]
        if share_in is not None:
            rs.insert(0, Series(t[: len(share_in)], np.asarray(share_in, float), "kinematic stage", "s-a", True))
        out.append(plots.line_plot("dynamics-residual", rs, title="Dynamics residual (external force beyond "
                                   "contacts)", xlabel="time (s)", ylabel="share of body weight",
                                   time_cursor=True))
    return out


def _first_attr(obj, names: Sequence[str]):
    for n in names:
        v = obj.get(n) if isinstance(obj, Mapping) else getattr(obj, n, None)
        if v is not None:
            return v
    return None


def _histogram_edges(motions: Sequence[Motion], bins: int = 40) -> np.ndarray:
    """Shared bin edges (rad/s) for every motion's histograms: 0 to a round number above the 99th percentile of all
    their joint speeds (faster frames land in the last bin), so the histograms use the plot's width."""
    from ..metrics import angular_speeds

    speeds = [s for m in motions if m.n_frames >= 2 for s in angular_speeds(m).values()]
    top = float(np.percentile(np.concatenate(speeds), 99)) if speeds else 1.0
    top = plots.nice_ticks(0.0, max(top, 1e-3), 4)[-1]
    return np.linspace(0.0, top, bins + 1)


def _histogram_plot(c: ReportContent) -> str:
    from ..metrics import angular_velocity_histograms

    edges = _histogram_edges([m for m in (c.before, c.after, c.ground_truth) if m is not None])
    hb = angular_velocity_histograms(c.before, bins=edges)
    others = [(label, css, angular_velocity_histograms(m, bins=edges))
              for label, css, m in (("after", "s-after", c.after), ("ground truth", "s-gt", c.ground_truth))
              if m is not None and edges is not None]
    panels = []
    for joint, (counts, edges) in hb.items():
        hists = [("before", "s-before", np.asarray(counts))]
        for label, css, h in others:
            if joint in h and len(h[joint][1]) == len(edges) and np.allclose(h[joint][1], edges):
                hists.append((label, css, np.asarray(h[joint][0])))
        panels.append((joint, np.asarray(edges), hists))
    return plots.histogram_grid("angular-velocity-histograms", panels,
                                title="Per-joint angular velocity histograms (share of frames)",
                                xlabel="angular speed (rad/s); the last bin holds everything faster",
                                columns=4, cell=(320, 120))


def _jitter_plot(c: ReportContent) -> str:
    from ..metrics import jitter

    sk = c.before.skeleton
    names = list(sk.names) + [fp.name for fp in sk.foot_points]  # metrics.keypoints order: joints, then foot points
    jb = np.asarray(jitter(c.before).per_joint_m_per_s3, float)
    groups = [("before", "s-before", jb)]
    if c.after is not None:
        groups.append(("after", "s-after", np.asarray(jitter(c.after).per_joint_m_per_s3, float)))
    if c.ground_truth is not None:
        groups.append(("ground truth", "s-gt", np.asarray(jitter(c.ground_truth).per_joint_m_per_s3, float)))
    short = [n.replace("left_", "L ").replace("right_", "R ") for n in names[: len(jb)]]
    return plots.bar_chart("per-joint-jitter", short, groups, title="Per-joint jitter (mean jerk norm)",
                           ylabel="jerk (m/s\u00b3)", log=True, width=1280, height=260)


def _plots_html(c: ReportContent) -> str:
    foot = _foot_plots(c)
    dyn = _dynamics_plots(c)
    return (f'<h3>Foot heights, contacts and the ground</h3><div class="row">{"".join(foot)}</div>'
            '<p class="legend-note">Shaded: contact intervals of the heel (upper lane) and toe (lower lane) used '
            'to score both motions; dashed: before, solid: after.</p>'
            f'<h3>Centre of mass and ground reaction force</h3><div class="row">{"".join(dyn)}</div>'
            f'<h3>Per-joint jitter</h3>{_jitter_plot(c)}'
            f'<h3>Angular velocity histograms</h3>{_histogram_plot(c)}')


def _solver_html(c: ReportContent) -> str:
    r = c.result
    if r is None:
        return ('<p>No cleaner result was given (the report compares two motion files), so there is no solver '
                'status, iteration count or objective.</p>')
    status = c.status or "unknown"
    cls = "ok" if status == "converged" else ("warn" if status == "iteration_limit" else "bad")
    parts = [f'<p><span class="status {cls}" style="display:inline-block;padding:2px 10px;border-radius:12px;'
             f'color:#fff">{escape(status)}</span></p>']
    stats = getattr(r, "stats", None)
    if stats is not None:
        kv = "".join(f"<div>{escape(str(k))}</div><div>{escape(_stat(v))}</div>" for k, v in _fields(stats).items())
        parts.append(f'<div class="kv">{kv}</div>')
    dyn = getattr(r, "dynamics", None)
    if dyn is not None:
        keys = ("status", "iterations", "seconds", "body_weight")
        kv = "".join(f"<div>dynamics {escape(k)}</div><div>{escape(_stat(getattr(dyn, k)))}</div>"
                     for k in keys if getattr(dyn, k, None) is not None)
        parts.append(f'<h3>Dynamics stage</h3><div class="kv">{kv}</div>')
    obj = getattr(r, "objective", None)
    if obj:
        items = sorted(((str(k), float(v)) for k, v in dict(obj).items()), key=lambda kv: -abs(kv[1]))
        total = sum(abs(v) for _, v in items) or 1.0
        rows = "".join(f"<tr><td>{escape(k)}</td><td>{_fmt(v)}</td><td>{abs(v) / total * 100:.1f}%</td></tr>"
                       for k, v in items)
        parts.append(f"<h3>Objective terms</h3><table><thead><tr><th>term</th><th>value</th><th>share</th></tr>"
                     f"</thead><tbody>{rows}</tbody></table>")
        names = [k for k, _ in items]
        parts.append(plots.bar_chart("objective-terms", names, [("objective", "s-after", [v for _, v in items])],
                                     title="Objective terms at the solution", ylabel="value", log=True,
                                     width=900, height=240))
    return "".join(parts)


def _stat(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.4g}"
    if isinstance(v, Mapping):
        return ", ".join(f"{k} {_stat(x)}" for k, x in v.items()) or "none"
    if isinstance(v, (list, tuple)):
        if len(v) > 8:
            from collections import Counter

            return ", ".join(f"{n} x {k}" for k, n in Counter(map(str, v)).items())
        return ", ".join(_stat(x) for x in v) or "none"
    return str(v)


def _notes_html(c: ReportContent) -> str:
    if not c.notes:
        return "<p>The readers, the contact detector and the cleaner recorded no assumptions or warnings.</p>"
    rows = []
    for kind in ("warning", "assumption"):
        items = [(o, t) for o, k, t in c.notes if k == kind]
        if items:
            lis = "".join(f'<li><span class="tag">{escape(o)}</span>{escape(t)}</li>' for o, t in items)
            rows.append(f"<h3>{kind.capitalize()}s ({len(items)})</h3><ul class=\"notes\">{lis}</ul>")
    return "".join(rows)


def _template(name: str) -> str:
    return resources.files(__package__).joinpath(name).read_text(encoding="utf-8")


def _script_json(data) -> str:
    """JSON safe inside a ``<script>`` element."""
    s = json.dumps(data, separators=(",", ":"), allow_nan=False)
    return s.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def _source_label(role: str, motion: Motion, default: str) -> str:
    src = motion.metadata.get("source")
    if not src:
        return f"{escape(role)}: {escape(default)}"
    return f'{escape(role)}: <span title="{escape(str(src))}">{escape(Path(str(src)).name)}</span>'


#: Files of a run folder the imitation section shows when present: the policy beside the reference (written by
#: ``rl.evaluate(RUN, video=RUN / POLICY_VIDEO, beside_reference=True)``) and that evaluation's result.
POLICY_VIDEO, POLICY_EVAL = "policy.webm", "eval.json"


def imitation_html(run_dir: str | Path) -> str:
    """The imitation section: learning curves (mean episode return and length per update) and the last updates'
    tracking reward terms of a ``motionfix imitate`` run folder (its ``log.json``; no torch needed); with
    ``RUN/policy.webm`` the policy's first evaluation episode beside the reference (embedded by the path ``RUN`` was
    given as, like ``--video``), with ``RUN/eval.json`` (an :meth:`rl.imitate.EvalResult.as_dict`) the evaluation.

    Raises ``FileNotFoundError`` without the folder or its log, :class:`FormatError` for a log that is not a training
    log (not JSON, no rows, rows without steps, return or episode length)."""
    run = Path(run_dir)
    log = run / "log.json"
    if not run.is_dir():
        raise FileNotFoundError(f"{run}: no such run folder (the imitation run to show in the report)")
    if not log.is_file():
        raise FileNotFoundError(f"{log}: no training log in the run folder (written by motionfix imitate)")
    try:
        rows = json.loads(log.read_text())["rows"]
        steps = np.array([r["global_step"] for r in rows], float)
        ret = np.array([np.nan if r["mean_return"] is None else r["mean_return"] for r in rows], float)
        length = np.array([np.nan if r["mean_length_s"] is None else r["mean_length_s"] for r in rows], float)
    except (ValueError, KeyError, TypeError) as e:
        raise FormatError(log, f"not a motionfix training log ({type(e).__name__}: {e})", field="rows") from None
    if not len(rows):
        raise FormatError(log, "the training log has no rows", field="rows")
    last = rows[-5:]

    def mean(key):
        v = [r[key] for r in last if r.get(key) is not None]
        return float(np.mean(v)) if v else float("nan")
    terms = ", ".join(f"{name} {mean('reward_' + key):.3f}" for key, name in
                      (("pose", "pose"), ("velocity", "velocity"), ("end_effector", "end effectors"), ("com", "CoM")))
    plot = [plots.line_plot("imitation-return", [Series(steps, ret, "mean episode return", "s-after")],
                            title="Mean episode return per update", xlabel="environment steps", ylabel="return"),
            plots.line_plot("imitation-length", [Series(steps, length, "mean episode length", "s-after")],
                            title="Mean episode length per update", xlabel="environment steps",
                            ylabel="episode length (s)")]
    extra = ""
    ev_path = run / POLICY_EVAL
    if ev_path.is_file():
        try:
            ev = json.loads(ev_path.read_text())
            extra += (f'<p class="legend-note">Evaluation ({int(ev["episodes"])} deterministic episodes from '
                      f'{"random phases" if ev.get("random_start") else "frame 0"}): '
                      f'{float(ev["mean_completed"]):.0%} of the clip completed without a fall on average '
                      f'({float(ev["mean_episode_seconds"]):.2f} of {float(ev["clip_seconds"]):.2f} s), '
                      f'{int(ev["falls"])} falls, return {float(ev["mean_return"]):.1f}, pose reward '
                      f'{float(ev["reward_pose"]):.3f}.</p>')
        except (ValueError, KeyError, TypeError) as e:
            raise FormatError(ev_path, f"not an evaluation result ({type(e).__name__}: {e})") from None
    if (run / POLICY_VIDEO).is_file():
        v = escape((run / POLICY_VIDEO).as_posix())
        extra += (f'<h3>Policy beside the reference</h3><video controls loop muted src="{v}"></video>'
                  '<p class="legend-note">Left: the reference; right: the simulated character driven by the '
                  'policy (its first evaluation episode).</p>')
    return (f'<h3>Imitation: <code>{escape(run.as_posix())}</code></h3><div class="row">{"".join(plot)}</div>'
            f'<p class="legend-note">{int(steps[-1])} environment steps in {len(rows)} updates over '
            f'{float(rows[-1].get("seconds") or 0.0) / 60:.1f} min; over the last {len(last)} updates: mean episode '
            f'{mean("mean_length_s"):.2f} s, return {mean("mean_return"):.2f}, '
            f'{int(sum(r.get("falls") or 0 for r in last))} falls in '
            f'{int(sum(r.get("episodes") or 0 for r in last))} episodes; '
            f'reward terms per step: {escape(terms)}. '
            'Training episodes start at random phases of the reference; <code>motionfix play RUN</code> evaluates '
            'the policy from frame 0.</p>' + extra)


def render_html(c: ReportContent, *, title: str | None = None, video: str | Path | None = None,
                imitation: str | Path | None = None) -> str:
    """The page as one HTML string (``imitation``: a ``motionfix imitate`` run folder whose learning curves to show)."""
    from .._version import __version__

    src = c.before.metadata.get("source") or "input"
    title = title or f"motionfix report: {Path(str(src)).name}"
    subtitle = [_source_label("before", c.before, "input")]
    if c.after is not None:
        subtitle.append(_source_label("after", c.after, "cleaned motion"))
    if c.ground_truth is not None:
        subtitle.append(_source_label("ground truth", c.ground_truth, "given"))
    video_html = ""
    if video is not None:
        v = escape(Path(video).as_posix())
        video_html = (f'<h3>Video</h3><video controls loop muted src="{v}"></video>'
                      f'<p class="legend-note">Side-by-side rendering, file <code>{v}</code> (relative to this '
                      'report).</p>')
    note = ("Orange: before, blue: after" + (", grey: ground truth" if c.ground_truth is not None else "")
            + ("; green rings: foot points in contact." if c.contacts is not None else "."))
    if c.after is None:
        note = "Only the input is shown: " + escape(c.failure or "no cleaned motion") + "."
    fill = {
        "title": escape(title), "subtitle": " &middot; ".join(subtitle), "version": escape(__version__),
        "generated": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "style": _template("style.css"), "player_js": _template("player.js"),
        "summary": _summary_html(c), "metrics": _metrics_html(c),
        "plots": _plots_html(c) + (imitation_html(imitation) if imitation is not None else ""),
        "solver": _solver_html(c), "notes": _notes_html(c), "video": video_html, "player_note": note,
        "motion_data": _script_json(player_data(c)),
    }
    # one pass, so that filled-in text is never scanned for placeholders again
    return re.sub(r"\{\{(\w+)\}\}", lambda m: fill[m.group(1)], _template("template.html"))
