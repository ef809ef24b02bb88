"""The dataset-level view of a batch: a plain-text summary table and a self-contained HTML page (``index.html``).

The page needs nothing from the network: inline CSS and SVG histograms of every metric across clips, before and after
cleaning; the clips table lists failures first, then the cleaned clips worst first, and links each clip's report (or
metrics file) and cleaned motion.

"Worst" is the mean, over the metrics, of a clip's percentile rank among the cleaned clips of the batch after cleaning
(rank 1 is the worst value: the highest for a lower-is-better metric), so that metrics of different units count alike.
"""
from __future__ import annotations

import html
import math
from collections import Counter
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from motionfix.fileio import atomic_write

__all__ = ["write_index", "render_index", "summary_table", "worst_first", "metric_names"]

#: Histogram bins per metric on the page.
BINS = 20
#: Metric columns of the clips table (the first ones in ``motionfix.metrics.METRICS`` order).
TABLE_METRICS = 6


def _metric_info() -> dict[str, Any]:
    try:
        from motionfix.metrics import METRICS
    except ImportError:
        return {}
    return dict(METRICS)


def _label(name: str, info: dict) -> str:
    i = info.get(name)
    if i is None:
        return name
    label, unit = getattr(i, "label", name), getattr(i, "unit", "")
    return f"{label} ({unit})" if unit else label


def _lower_is_better(name: str, info: dict) -> bool:
    return bool(getattr(info.get(name), "lower_is_better", True))


def metric_names(records: Sequence[dict]) -> list[str]:
    """Metrics that every cleaned clip has before and after, in ``METRICS`` order then by name."""
    ok = [r for r in records if r.get("status") == "ok" and r.get("metrics")]
    if not ok:
        return []
    common = None
    for r in ok:
        have = {n for n, v in r["metrics"].get("before", {}).items() if v is not None} & {
            n for n, v in r["metrics"].get("after", {}).items() if v is not None}
        common = have if common is None else common & have
    order = {n: i for i, n in enumerate(_metric_info())}
    return sorted(common or (), key=lambda n: (order.get(n, len(order)), n))


def worst_first(records: Sequence[dict]) -> list[dict]:
    """Failed clips first (by reason, then input), then cleaned clips by decreasing badness (see module doc)."""
    info = _metric_info()
    failed = sorted((r for r in records if r.get("status") != "ok"),
                    key=lambda r: (str(r.get("reason")), r["input"]))
    ok = [r for r in records if r.get("status") == "ok"]
    names = metric_names(ok)
    if not ok or not names:
        return failed + sorted(ok, key=lambda r: r["input"])
    ranks = np.zeros(len(ok))
    for n in names:
        v = np.array([r["metrics"]["after"][n] for r in ok], float)
        worse = v if _lower_is_better(n, info) else -v
        order = np.argsort(np.argsort(worse, kind="stable"), kind="stable")
        ranks += order / max(len(ok) - 1, 1)
    score = ranks / len(names)
    idx = sorted(range(len(ok)), key=lambda i: (-score[i], ok[i]["input"]))
    return failed + [ok[i] for i in idx]


def _fmt(v) -> str:
    if v is None:
        return "-"
    v = float(v)
    if v == 0:
        return "0"
    a = abs(v)
    return f"{v:.3g}" if 1e-3 <= a < 1e4 else f"{v:.2e}"


def _median(records, side: str, name: str) -> float:
    return float(np.median([r["metrics"][side][name] for r in records]))


def summary_table(result) -> str:
    """Counts by status and reason, speed, and each metric's median before and after over the cleaned clips."""
    recs = result.records
    ok = [r for r in recs if r.get("status") == "ok"]
    failed = [r for r in recs if r.get("status") != "ok"]
    lines = [f"batch: {len(recs)} clips in {result.out_dir}",
             f"  ran {len(result.ran)} ({result.engine}, {result.workers} workers) in {result.seconds:.1f} s "
             f"= {result.clips_per_second:.3f} clips/s; skipped {len(result.skipped)} up to date, "
             f"{len(result.skipped_failed)} failed before (--retry-failed reruns them)",
             f"  ok {len(ok)}, failed {len(failed)}"]
    for reason, n in sorted(Counter(r.get("reason") for r in failed).items(), key=lambda kv: str(kv[0])):
        lines.append(f"    {reason}: {n}")
    names = metric_names(ok)
    if names:
        info = _metric_info()
        width = max(len(_label(n, info)) for n in names)
        lines.append(f"  {'metric (median over clips)':<{width}}  {'before':>10}  {'after':>10}")
        for n in names:
            lines.append(f"  {_label(n, info):<{width}}  {_fmt(_median(ok, 'before', n)):>10}  "
                         f"{_fmt(_median(ok, 'after', n)):>10}")
    for r in failed[:20]:
        lines.append(f"  FAILED {Path(r['input']).name}: [{r.get('reason')}] {r.get('error')}")
    if len(failed) > 20:
        lines.append(f"  ... and {len(failed) - 20} more failures (see {result.manifest})")
    return "\n".join(lines)


def _histogram_svg(before: np.ndarray, after: np.ndarray, width: int = 320, height: int = 120) -> str:
    both = np.concatenate([before, after])
    lo, hi = float(both.min()), float(both.max())
    if not math.isfinite(lo) or not math.isfinite(hi):
        return ""
    if hi <= lo:
        hi = lo + (abs(lo) or 1.0) * 1e-6
    log = lo > 0 and hi / lo > 100  # heavy tails (errors before cleaning) read better on log bins
    edges = np.geomspace(lo, hi, BINS + 1) if log else np.linspace(lo, hi, BINS + 1)
    cb, _ = np.histogram(before, edges)
    ca, _ = np.histogram(after, edges)
    top = max(int(cb.max()), int(ca.max()), 1)
    pad_b, plot_h = 18, height - 24
    bw = width / BINS
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'viewBox="0 0 {width} {height}" role="img">']
    for counts, cls, off in ((cb, "b", 0.0), (ca, "a", 0.5)):
        for k, c in enumerate(counts):
            if c:
                h = plot_h * c / top
                parts.append(f'<rect class="{cls}" x="{k * bw + off * bw:.1f}" y="{height - pad_b - h:.1f}" '
                             f'width="{bw / 2:.1f}" height="{h:.1f}"><title>{_fmt(edges[k])}-{_fmt(edges[k + 1])}: '
                             f'{c} clips</title></rect>')
    parts.append(f'<line x1="0" y1="{height - pad_b}" x2="{width}" y2="{height - pad_b}" class="axis"/>')
    parts.append(f'<text x="0" y="{height - 4}">{_fmt(lo)}</text>')
    parts.append(f'<text x="{width}" y="{height - 4}" text-anchor="end">{_fmt(hi)}</text>')
    if log:
        parts.append(f'<text x="{width / 2}" y="{height - 4}" text-anchor="middle">log bins</text>')
    parts.append("</svg>")
    return "".join(parts)


_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;color:#222}
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}
td.l,th.l{text-align:left}tr.failed td{background:#fde8e8}
.grid{display:flex;flex-wrap:wrap;gap:18px}.card{border:1px solid #ddd;padding:8px;border-radius:6px}
rect.b{fill:#999}rect.a{fill:#2a6fdb}line.axis{stroke:#444}svg text{font-size:10px;fill:#444}
.key span{display:inline-block;width:12px;height:12px;margin:0 4px 0 12px}
"""


def render_index(result) -> str:
    """The dataset page of a :class:`~motionfix.app.batch.BatchResult` as one self-contained HTML document."""
    info = _metric_info()
    recs = result.records
    ok = [r for r in recs if r.get("status") == "ok"]
    failed = [r for r in recs if r.get("status") != "ok"]
    names = metric_names(ok)
    e = html.escape
    out = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>motionfix batch: {len(recs)} clips</title>"
           f"<style>{_CSS}</style></head><body>",
           f"<h1>motionfix batch</h1><p>{len(recs)} clips: <b>{len(ok)} cleaned</b>, <b>{len(failed)} failed</b>. "
           f"This run: {len(result.ran)} ran on the {e(result.engine)} engine with {result.workers} workers in "
           f"{result.seconds:.1f} s ({result.clips_per_second:.3f} clips/s), {len(result.skipped)} were up to date, "
           f"{len(result.skipped_failed)} had failed before. Manifest: <code>{e(str(result.manifest))}</code>.</p>"]
    if names:
        out.append("<h2>Metric distributions across clips</h2><p class='key'>clips per bin:"
                   "<span style='background:#999'></span>before<span style='background:#2a6fdb'></span>after</p>"
                   "<div class='grid'>")
        for n in names:
            b = np.array([r["metrics"]["before"][n] for r in ok], float)
            a = np.array([r["metrics"]["after"][n] for r in ok], float)
            desc = getattr(info.get(n), "description", "")
            out.append(f"<div class='card'><b>{e(_label(n, info))}</b><br><small>median {_fmt(np.median(b))} "
                       f"&rarr; {_fmt(np.median(a))}{' (lower is better)' if _lower_is_better(n, info) else ''}"
                       f"</small><br>{_histogram_svg(b, a)}<br><small>{e(desc)}</small></div>")
        out.append("</div>")
    cols = names[:TABLE_METRICS]
    out.append("<h2>Clips, worst first</h2><table><tr><th class='l'>clip</th><th class='l'>status</th>"
               "<th>frames</th><th>seconds</th>" + "".join(f"<th>{e(_label(n, info))}<br>before &rarr; after</th>"
                                                          for n in cols) + "<th class='l'>files / error</th></tr>")
    for r in worst_first(recs):
        name = Path(r["input"]).name
        files = r.get("files") or {}
        if r.get("status") == "ok":
            main = files.get("report") or files.get("metrics")
            clip = f"<a href='{e(main)}'>{e(name)}</a>" if main else e(name)
            links = " ".join(f"<a href='{e(f)}'>{e(k)}</a>" for k, f in sorted(files.items()))
            cells = "".join(f"<td>{_fmt(r['metrics']['before'][n])} &rarr; {_fmt(r['metrics']['after'][n])}</td>"
                            for n in cols)
            out.append(f"<tr><td class='l'>{clip}</td><td class='l'>ok</td><td>{r.get('frames', '')}</td>"
                       f"<td>{r.get('seconds', 0):.2f}</td>{cells}<td class='l'>{links}</td></tr>")
        else:
            cells = "<td></td>" * len(cols)
            diag = files.get("report")
            clip = f"<a href='{e(diag)}'>{e(name)}</a>" if diag else e(name)
            out.append(f"<tr class='failed'><td class='l'>{clip}</td><td class='l'>{e(str(r.get('reason')))}"
                       f"</td><td>{r.get('frames') or ''}</td><td>{r.get('seconds', 0):.2f}</td>{cells}"
                       f"<td class='l'>{e(str(r.get('error')))}</td></tr>")
    out.append("</table></body></html>\n")
    return "".join(out)


def write_index(result, path: str | Path) -> Path:
    """Write :func:`render_index` to ``path`` atomically."""
    return atomic_write(path, render_index(result))
