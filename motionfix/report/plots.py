"""Small hand-built SVG plots for the report: line plots with shaded intervals, bar charts and histogram grids.

Hand-built rather than matplotlib so a report renders in milliseconds, is a few kilobytes per plot, and styles with the
page's CSS (series colours come from ``class="s-before"`` / ``"s-after"`` / ``"s-gt"`` ...). Every plot is one
``<svg class="plot" data-plot="ID">`` element; the page's browser test counts them by ``data-plot``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from html import escape
from typing import Sequence

import numpy as np

__all__ = ["Series", "Band", "line_plot", "bar_chart", "histogram_grid", "nice_ticks", "empty_plot"]

_MARGIN_L, _MARGIN_R, _MARGIN_T, _MARGIN_B = 58, 14, 30, 40


@dataclass(frozen=True)
class Series:
    """One line of a :func:`line_plot`.

    Attributes:
        x, y: (N,) coordinates (NaN in y breaks the line).
        label: legend text.
        css: CSS class that colours it (``s-before``, ``s-after``, ``s-gt``, ``s-ground``, ``s-a`` ... ``s-d``).
        dashed: dashed stroke.
    """

    x: np.ndarray
    y: np.ndarray
    label: str
    css: str = "s-after"
    dashed: bool = False


@dataclass(frozen=True)
class Band:
    """A shaded x interval ``[start, stop]`` (e.g. a contact), drawn behind the lines, in a horizontal lane.

    ``lane`` / ``lanes`` split the plot height (lane 0 at the top) so several interval sets stay readable.
    """

    start: float
    stop: float
    css: str = "band"
    lane: int = 0
    lanes: int = 1
    label: str = ""


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """Round tick values covering ``[lo, hi]`` (about ``n`` of them)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return [0.0]
    if hi <= lo:
        hi = lo + (abs(lo) if lo else 1.0)
    raw = (hi - lo) / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = min((s * mag for s in (1, 2, 2.5, 5, 10) if s * mag >= raw), default=10 * mag)
    start = math.floor(lo / step + 1e-9) * step
    ticks = []
    v = start
    while v <= hi + step * 1e-6 and len(ticks) < 50:
        ticks.append(round(v, 12))
        v += step
    if ticks[-1] < hi - step * 1e-6:
        ticks.append(round(v, 12))
    return ticks


def _fmt(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e4 or a < 1e-3:
        return f"{v:.1e}"
    return f"{v:.4g}"


class _Frame:
    """Axes of one plot: data-to-pixel maps, grid, tick labels, axis titles."""

    def __init__(self, width: int, height: int, xlim: tuple[float, float], ylim: tuple[float, float],
                 *, xticks: Sequence[float] | None = None, yticks: Sequence[float] | None = None,
                 top: int = _MARGIN_T):
        self.w, self.h = width, height
        self.xt = list(xticks) if xticks is not None else nice_ticks(*xlim)
        self.yt = list(yticks) if yticks is not None else nice_ticks(*ylim)
        self.x0, self.x1 = (min(self.xt[0], xlim[0]), max(self.xt[-1], xlim[1])) if xticks is None else xlim
        self.y0, self.y1 = min(self.yt[0], ylim[0]), max(self.yt[-1], ylim[1])
        if self.x1 <= self.x0:
            self.x1 = self.x0 + 1
        if self.y1 <= self.y0:
            self.y1 = self.y0 + 1
        self.pl, self.pr = _MARGIN_L, width - _MARGIN_R
        self.pt, self.pb = top, height - _MARGIN_B

    def px(self, x):
        return self.pl + (np.asarray(x, float) - self.x0) / (self.x1 - self.x0) * (self.pr - self.pl)

    def py(self, y):
        return self.pb - (np.asarray(y, float) - self.y0) / (self.y1 - self.y0) * (self.pb - self.pt)

    def axes(self, xlabel: str, ylabel: str, *, xtick_labels: Sequence[str] | None = None) -> list[str]:
        out = [f'<rect class="plot-bg" x="{self.pl}" y="{self.pt}" width="{self.pr - self.pl}" '
               f'height="{self.pb - self.pt}"/>']
        for t in self.yt:
            if self.y0 - 1e-12 <= t <= self.y1 + 1e-12:
                y = float(self.py(t))
                out.append(f'<line class="grid" x1="{self.pl}" x2="{self.pr}" y1="{y:.1f}" y2="{y:.1f}"/>')
                out.append(f'<text class="tick" x="{self.pl - 5}" y="{y + 3.5:.1f}" text-anchor="end">'
                           f'{_fmt(t)}</text>')
        for i, t in enumerate(self.xt):
            if self.x0 - 1e-12 <= t <= self.x1 + 1e-12:
                x = float(self.px(t))
                label = xtick_labels[i] if xtick_labels is not None else _fmt(t)
                out.append(f'<line class="grid" x1="{x:.1f}" x2="{x:.1f}" y1="{self.pt}" y2="{self.pb}"/>')
                out.append(f'<text class="tick" x="{x:.1f}" y="{self.pb + 14}" text-anchor="middle">'
                           f'{escape(label)}</text>')
        out.append(f'<text class="axis-title" x="{(self.pl + self.pr) / 2:.1f}" y="{self.h - 6}" '
                   f'text-anchor="middle">{escape(xlabel)}</text>')
        cy = (self.pt + self.pb) / 2
        out.append(f'<text class="axis-title" transform="translate(13 {cy:.1f}) rotate(-90)" '
                   f'text-anchor="middle">{escape(ylabel)}</text>')
        return out


def _legend_width(legend: Sequence[tuple[str, str, bool]]) -> int:
    return sum(7 * len(label) + 26 for label, _, _ in legend)


def _top_margin(title: str, legend: Sequence[tuple[str, str, bool]], width: int) -> int:
    """Plot-area top: the title row, plus a legend row when the legend does not fit beside the title."""
    fits = _MARGIN_L + 8 * len(title) + 20 + _legend_width(legend) <= width - _MARGIN_R
    return _MARGIN_T if fits else _MARGIN_T + 18


def _svg(plot_id: str, width: int, height: int, title: str, body: list[str], legend: list[tuple[str, str, bool]],
         attrs: str = "") -> str:
    cls = "plot time-plot" if attrs else "plot"
    parts = [f'<svg class="{cls}" data-plot="{escape(plot_id)}"{attrs} xmlns="http://www.w3.org/2000/svg" '
             f'viewBox="0 0 {width} {height}" width="{width}" height="{height}" role="img" '
             f'aria-label="{escape(title)}">',
             f'<title>{escape(title)}</title>',
             f'<text class="plot-title" x="{_MARGIN_L}" y="18">{escape(title)}</text>']
    parts += body
    x = width - _MARGIN_R
    row = 0 if _top_margin(title, legend, width) == _MARGIN_T else 18
    for label, css, dashed in reversed(legend):  # right-aligned legend in the title row, or the row below
        tw = 7 * len(label) + 26
        x -= tw
        dash = ' stroke-dasharray="5 3"' if dashed else ""
        parts.append(f'<line class="line {css}" x1="{x}" x2="{x + 16}" y1="{14 + row}" y2="{14 + row}"{dash}/>')
        parts.append(f'<text class="legend" x="{x + 20}" y="{18 + row}">{escape(label)}</text>')
    parts.append("</svg>")
    return "".join(parts)


def _path(xs: np.ndarray, ys: np.ndarray) -> str:
    """SVG path data with a gap wherever y is not finite."""
    d, pen = [], False
    for x, y in zip(xs, ys):
        if not math.isfinite(y):
            pen = False
            continue
        d.append(f"{'L' if pen else 'M'}{x:.1f} {y:.1f}")
        pen = True
    return "".join(d)


def _downsample(x: np.ndarray, y: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Min/max-preserving decimation so long clips stay small without hiding spikes."""
    n = len(x)
    if n <= max_points:
        return x, y
    buckets = np.array_split(np.arange(n), max_points // 2)
    keep = []
    for b in buckets:
        yb = y[b]
        if np.all(~np.isfinite(yb)):
            keep.append(b[0])
            continue
        i0, i1 = b[np.nanargmin(yb)], b[np.nanargmax(yb)]
        keep.extend(sorted({int(i0), int(i1)}))
    keep = np.array(keep)
    return x[keep], y[keep]


def line_plot(plot_id: str, series: Sequence[Series], *, title: str, xlabel: str, ylabel: str,
              bands: Sequence[Band] = (), width: int = 640, height: int = 240, ylim: tuple[float, float] | None = None,
              max_points: int = 800, time_cursor: bool = False) -> str:
    """An SVG line plot of ``series`` over shaded ``bands``; returns the ``<svg>`` element as a string.

    ``time_cursor``: x is time in seconds; the page's player moves a vertical cursor line to the current frame and a
    click on the plot seeks there (the plot carries its x mapping in ``data-x0/x1/px0/px1`` attributes)."""
    finite_x = [np.asarray(s.x, float) for s in series if len(s.x)]
    if not finite_x:
        return empty_plot(plot_id, title, "no data", width=width, height=height)
    xs = np.concatenate(finite_x)
    ys = np.concatenate([np.asarray(s.y, float) for s in series])
    ys = ys[np.isfinite(ys)]
    xlim = (float(xs.min()), float(xs.max()))
    if ylim is None:
        ylim = (float(ys.min()), float(ys.max())) if ys.size else (0.0, 1.0)
        pad = 0.05 * (ylim[1] - ylim[0] or 1.0)
        ylim = (ylim[0] - pad, ylim[1] + pad)
    legend = [(s.label, s.css, s.dashed) for s in series]
    fr = _Frame(width, height, xlim, ylim, xticks=None, top=_top_margin(title, legend, width))
    fr.x0, fr.x1 = xlim if xlim[1] > xlim[0] else (xlim[0], xlim[0] + 1)
    body = fr.axes(xlabel, ylabel)
    for b in bands:
        x0, x1 = (float(np.clip(fr.px(v), fr.pl, fr.pr)) for v in (b.start, b.stop))
        lane_h = (fr.pb - fr.pt) / b.lanes
        y = fr.pt + b.lane * lane_h
        title_el = f"<title>{escape(b.label)}</title>" if b.label else ""
        body.append(f'<rect class="{b.css}" x="{x0:.1f}" y="{y:.1f}" width="{max(x1 - x0, 1.0):.1f}" '
                    f'height="{lane_h:.1f}">{title_el}</rect>')
    for s in series:
        x, y = _downsample(np.asarray(s.x, float), np.asarray(s.y, float), max_points)
        y = np.clip(y, fr.y0 - (fr.y1 - fr.y0), fr.y1 + (fr.y1 - fr.y0))
        dash = ' stroke-dasharray="5 3"' if s.dashed else ""
        body.append(f'<path class="line {s.css}" d="{_path(fr.px(x), fr.py(y))}"{dash}>'
                    f'<title>{escape(s.label)}</title></path>')
    attrs = ""
    if time_cursor:
        body.append(f'<line class="cursor" x1="{fr.pl}" x2="{fr.pl}" y1="{fr.pt}" y2="{fr.pb}"/>')
        attrs = f' data-x0="{fr.x0:.6g}" data-x1="{fr.x1:.6g}" data-px0="{fr.pl}" data-px1="{fr.pr}"'
    return _svg(plot_id, width, height, title, body, legend, attrs)


def bar_chart(plot_id: str, categories: Sequence[str], groups: Sequence[tuple[str, str, Sequence[float]]], *,
              title: str, ylabel: str, width: int = 640, height: int = 260, log: bool = False) -> str:
    """Grouped vertical bars: ``groups`` is a list of ``(label, css, values per category)``."""
    vals = np.array([np.asarray(v, float) for _, _, v in groups])
    finite = vals[np.isfinite(vals)]
    if not len(categories) or finite.size == 0:
        return empty_plot(plot_id, title, "no data", width=width, height=height)
    if log:
        pos = finite[finite > 0]
        lo = 10 ** math.floor(math.log10(pos.min()) - 0.3) if pos.size else 1e-3  # bars at least 0.3 decades
        hi = 10 ** math.ceil(math.log10(max(pos.max(), lo * 10))) if pos.size else 1.0
        yt = [10 ** e for e in range(int(round(math.log10(lo))), int(round(math.log10(hi))) + 1)]
        tr = np.log10
        fr = _Frame(width, height, (0, len(categories)), (math.log10(lo), math.log10(hi)),
                    xticks=[], yticks=[math.log10(t) for t in yt])
    else:
        tr = np.asarray
        fr = _Frame(width, height, (0, len(categories)), (0.0, float(finite.max()) * 1.05), xticks=[])
    fr.x0, fr.x1 = 0.0, float(len(categories))
    body = fr.axes("", ylabel)
    if log:  # relabel log ticks with their values
        body = [b for b in body if 'class="tick"' not in b]
        for e in fr.yt:
            y = float(fr.py(e))
            body.append(f'<text class="tick" x="{fr.pl - 5}" y="{y + 3.5:.1f}" text-anchor="end">{_fmt(10 ** e)}'
                        f'</text>')
    slot = (fr.pr - fr.pl) / len(categories)
    bw = slot * 0.8 / len(groups)
    for ci, cat in enumerate(categories):
        x_slot = fr.pl + ci * slot
        body.append(f'<text class="tick" x="{x_slot + slot / 2:.1f}" y="{fr.pb + 14}" text-anchor="middle">'
                    f'{escape(cat)}</text>')
        for gi, (label, css, v) in enumerate(groups):
            val = float(v[ci])
            if not math.isfinite(val) or (log and val <= 0):
                continue
            y = float(fr.py(tr(val)))
            y = min(max(y, fr.pt), fr.pb)
            x = x_slot + slot * 0.1 + gi * bw
            body.append(f'<rect class="bar {css}" x="{x:.1f}" y="{y:.1f}" width="{bw:.1f}" '
                        f'height="{fr.pb - y:.1f}"><title>{escape(cat)} {escape(label)}: {_fmt(val)}</title></rect>')
    return _svg(plot_id, width, height, title, body, [(g[0], g[1], False) for g in groups])


def histogram_grid(plot_id: str, panels: Sequence[tuple[str, np.ndarray, Sequence[tuple[str, str, np.ndarray]]]], *,
                   title: str, xlabel: str, columns: int = 4, cell: tuple[int, int] = (200, 120)) -> str:
    """Small-multiple histograms: ``panels`` is a list of ``(name, edges (B+1,), [(label, css, counts (B,)), ...])``.

    Counts are drawn as step outlines normalised to a share of frames, on a shared x axis per panel.
    """
    if not panels:
        return empty_plot(plot_id, title, "no data")
    cw, ch = cell
    rows = math.ceil(len(panels) / columns)
    width, height = columns * cw, rows * ch + 44
    body = []
    legend_items: dict[str, tuple[str, str, bool]] = {}
    for k, (name, edges, hists) in enumerate(panels):
        ox, oy = (k % columns) * cw, 28 + (k // columns) * ch
        l, r, t, b = ox + 30, ox + cw - 8, oy + 16, oy + ch - 20
        edges = np.asarray(edges, float)
        shares = [np.asarray(c, float) / max(float(np.sum(c)), 1.0) for _, _, c in hists]
        top = max([float(s.max()) for s in shares if s.size] + [1e-9])
        body.append(f'<rect class="plot-bg" x="{l}" y="{t}" width="{r - l}" height="{b - t}"/>')
        body.append(f'<text class="panel-title" x="{l}" y="{oy + 11}">{escape(name)}</text>')
        sx = (r - l) / (edges[-1] - edges[0] or 1.0)
        for (label, css, _), s in zip(hists, shares):
            legend_items[label] = (label, css, False)
            d = [f"M{l:.1f} {b:.1f}"]
            for i, v in enumerate(s):
                x0 = l + (edges[i] - edges[0]) * sx
                x1 = l + (edges[i + 1] - edges[0]) * sx
                y = b - v / top * (b - t)
                d.append(f"L{x0:.1f} {y:.1f}L{x1:.1f} {y:.1f}")
            d.append(f"L{r:.1f} {b:.1f}")
            body.append(f'<path class="line {css}" d="{"".join(d)}"><title>{escape(name)} {escape(label)}</title>'
                        f'</path>')
        body.append(f'<text class="tick" x="{l}" y="{b + 12}" text-anchor="start">{_fmt(edges[0])}</text>')
        body.append(f'<text class="tick" x="{r}" y="{b + 12}" text-anchor="end">{_fmt(edges[-1])}</text>')
    body.append(f'<text class="axis-title" x="{width / 2:.0f}" y="{height - 6}" text-anchor="middle">'
                f'{escape(xlabel)}</text>')
    return _svg(plot_id, width, height, title, body, list(legend_items.values()))


def empty_plot(plot_id: str, title: str, message: str, *, width: int = 640, height: int = 120) -> str:
    """A placeholder plot that says why there is nothing to show (still counts as the plot being present)."""
    body = [f'<rect class="plot-bg" x="{_MARGIN_L}" y="{_MARGIN_T}" width="{width - _MARGIN_L - _MARGIN_R}" '
            f'height="{height - _MARGIN_T - 10}"/>',
            f'<text class="empty" x="{width / 2:.0f}" y="{height / 2 + 10:.0f}" text-anchor="middle">'
            f'{escape(message)}</text>']
    return _svg(plot_id, width, height, title, body, [])
