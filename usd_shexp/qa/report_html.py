"""The HTML report of ``usd-shexp validate --report DIR`` (pxr-free).

``DIR/index.html`` shows, for people:

* the verdict, the findings table and the failed thresholds;
* the aggregate QA numbers per alpha (MSE ratio SHE / split-sum, share of
  cases SHE wins) as a table and an inline SVG plot, and bytes per probe;
  both comparisons where probes have point lights: "same lights" (split-sum
  of the capture with the same peaks split off plus the same lights) and
  "end to end" (split-sum of the full capture, what the thresholds read);
* for each rendered probe (``validate --report-probes``): a sphere strip
  across alpha of SHE | reference | split-sum (``images/<probe>_strip.png``,
  drawn by :func:`usd_shexp.qa.preview.compose`), error heat maps
  ``|method - reference|`` (``images/<probe>_error.png``) and a plot of MSE
  against alpha (inline SVG, log scale).

Heat maps: per pixel the Rec.709 luminance of ``|estimate - reference|``
(linear RGB), divided by one scale per probe and material -- the 99th
percentile over both methods and all alphas, so SHE and split-sum compare
directly -- and mapped through a black-red-yellow-white ramp (1 = the scale
or more).  ``DIR/report.json`` holds the same numbers as ``--json``.  Every
file is written to a temporary name and renamed.
"""

from __future__ import annotations

import html
import json
import os
import re
from pathlib import Path

import numpy as np

from usd_shexp.qa import preview
from usd_shexp.atomic_write import write_text

#: Heat-map ramp: (position, display RGB) control points.
RAMP = ((0.0, (0.0, 0.0, 0.0)), (0.35, (0.6, 0.0, 0.05)), (0.7, (1.0, 0.55, 0.0)), (1.0, (1.0, 1.0, 0.85)))
HEAT_PERCENTILE = 99.0
METHOD_COLORS = {"she": "#1f77b4", "splitsum": "#d62728", "splitsum_same_lights": "#2ca02c"}
#: The same-lights baseline's name in a QA result (usd_shexp.usd.validate.lights.SAME_LIGHTS).
SAME_LIGHTS = "splitsum_same_lights"
LABELS = {"she": "SHE", "splitsum": "split-sum", SAME_LIGHTS: "split-sum + same lights"}
MATERIAL_DASH = {"dielectric": "", "gold": "5,3"}


def _slug(path: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", path).strip("_") or "root"


# -- images ----------------------------------------------------------------------
def heat_ramp(x: np.ndarray) -> np.ndarray:
    """Display RGB ``[..., 3]`` of :data:`RAMP` at ``x`` (clamped to [0, 1])."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    pos = [p for p, _ in RAMP]
    return np.stack([np.interp(x, pos, [c[i] for _, c in RAMP]) for i in range(3)], axis=-1)


def error_luminance(render: preview.ProbeRender, method: str, material: str) -> np.ndarray:
    """``(A, R, R)`` luminance of ``|method - reference|`` (0 outside the sphere)."""
    diff = np.abs(render.images[(method, material)] - render.images[("reference", material)])
    return diff @ preview.LUMA


def heat_map_image(render: preview.ProbeRender) -> tuple[np.ndarray, dict]:
    """``(image (H, W, 3) uint8, scales per material)``: rows material x {SHE, split-sum}, columns alpha.

    Laid out like :func:`usd_shexp.qa.preview.compose` (same margins, label
    column and tile positions) so it lines up with the sphere strip; a ramp
    bar at the bottom shows 0 .. scale.
    """
    res, gap, margin, label_w = render.views.resolution, preview.GAP, preview.MARGIN, preview.LABEL_W
    first = next(iter(render.materials))
    methods = [m for m in ("she", "splitsum") if (m, first) in render.images]
    rows = [(mat, m) for mat in render.materials for m in methods]
    col_x = [margin + label_w + i * (res + gap) for i in range(len(render.alphas))]
    width = col_x[-1] + res + margin
    height = 2 * margin + preview.TITLE_H + preview.HEADER_H + len(rows) * (res + gap) + preview.ERROR_H + 10
    canvas = preview._Canvas(width, height)  # the preview's OpenImageIO canvas (tiles + text)
    mask = np.zeros((res, res), dtype=bool)
    mask[render.views.pixel[:, 0], render.views.pixel[:, 1]] = True
    scales = {}
    for mat in render.materials:
        errs = np.concatenate([error_luminance(render, m, mat)[:, mask].ravel() for m in methods])
        scales[mat] = float(np.percentile(errs, HEAT_PERCENTILE)) if errs.size else 0.0
    y = margin
    canvas.text(margin, y + preview.TITLE_H - 7, f"{render.name}   |error| luminance", preview.TITLE_FONT_SIZE)
    y += preview.TITLE_H
    canvas.text(margin, y + preview.HEADER_H - 4, "alpha", preview.FONT_SIZE, preview.DIM_TEXT)
    for x, a in zip(col_x, render.alphas):
        canvas.text(x + res // 2, y + preview.HEADER_H - 4, f"{a:.2f}", preview.FONT_SIZE, preview.DIM_TEXT, align="center")
    y += preview.HEADER_H
    for mat, method in rows:
        lum = error_luminance(render, method, mat) / max(scales[mat], 1e-30)
        canvas.text(margin, y + res // 2, f"{mat} {preview.METHOD_LABELS[method]}")
        canvas.text(margin, y + res // 2 + 13, f"white = {scales[mat]:.3g}", preview.FONT_SIZE - 1, preview.DIM_TEXT)
        for x, tile in zip(col_x, lum):
            canvas.paste(x, y, np.where(mask[..., None], heat_ramp(tile), preview.CANVAS))
        y += res + gap
    bar = np.broadcast_to(heat_ramp(np.linspace(0.0, 1.0, col_x[-1] + res - col_x[0]))[None], (8, col_x[-1] + res - col_x[0], 3))
    canvas.paste(col_x[0], y + 4, bar)
    canvas.text(margin, y + 12, "0 .. scale", preview.FONT_SIZE, preview.DIM_TEXT)
    return preview.quantize(canvas.pixels()), scales


def _write_png(image: np.ndarray, path: Path) -> None:
    preview.write_png(preview.Preview(image, [], [], False), path, legend=False)


# -- plots -----------------------------------------------------------------------
def svg_plot(series: list[dict], alphas, ylabel: str, log: bool = True, hline: float | None = None,
             width: int = 420, height: int = 240) -> str:
    """An inline SVG line plot against alpha.

    ``series``: ``{"label", "values" (per alpha), "color", "dash"}``; y on a
    log10 axis when ``log``; ``hline``: a dashed reference line (e.g. ratio 1).
    """
    left, right, top, bottom = 58, 120, 12, 36
    vals = np.array([v for s in series for v in s["values"] if v is not None and np.isfinite(v) and (v > 0 or not log)])
    if hline is not None:
        vals = np.append(vals, hline)
    if vals.size == 0:
        return "<p>(no data to plot)</p>"
    f = np.log10 if log else (lambda x: np.asarray(x, dtype=np.float64))
    lo, hi = float(f(vals.min())), float(f(vals.max()))
    if log:
        lo, hi = np.floor(lo), np.ceil(hi)
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    a0, a1 = float(min(alphas)), float(max(alphas))
    pw, ph = width - left - right, height - top - bottom

    def xy(a, v):
        return left + (a - a0) / max(a1 - a0, 1e-12) * pw, top + (hi - float(f(v))) / (hi - lo) * ph

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" class="plot">',
           f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#888"/>']
    ticks = np.arange(lo, hi + 0.5) if log else np.linspace(lo, hi, 5)
    for t in ticks:
        y = top + (hi - t) / (hi - lo) * ph
        label = f"1e{int(t)}" if log else f"{t:.3g}"
        out.append(f'<line x1="{left - 4}" y1="{y:.1f}" x2="{left}" y2="{y:.1f}" stroke="#888"/>'
                   f'<text x="{left - 6}" y="{y + 4:.1f}" text-anchor="end" font-size="10">{label}</text>')
    for a in alphas:
        x, _ = xy(a, 10 ** lo if log else lo)
        out.append(f'<text x="{x:.1f}" y="{top + ph + 14}" text-anchor="middle" font-size="10">{a:g}</text>')
    out.append(f'<text x="{left + pw / 2}" y="{height - 4}" text-anchor="middle" font-size="11">alpha</text>')
    out.append(f'<text x="12" y="{top + ph / 2}" font-size="11" transform="rotate(-90 12 {top + ph / 2})" '
               f'text-anchor="middle">{html.escape(ylabel)}</text>')
    if hline is not None:
        _, y = xy(a0, hline)
        out.append(f'<line x1="{left}" y1="{y:.1f}" x2="{left + pw}" y2="{y:.1f}" stroke="#555" stroke-dasharray="2,3"/>')
    for i, s in enumerate(series):
        pts = [xy(a, v) for a, v in zip(alphas, s["values"]) if v is not None and np.isfinite(v) and (v > 0 or not log)]
        dash = f' stroke-dasharray="{s["dash"]}"' if s.get("dash") else ""
        path = " ".join(f"{x:.1f},{y:.1f}" for x, y in pts)
        out.append(f'<polyline points="{path}" fill="none" stroke="{s["color"]}" stroke-width="1.6"{dash}/>')
        out += [f'<circle cx="{x:.1f}" cy="{y:.1f}" r="2.4" fill="{s["color"]}"/>' for x, y in pts]
        ly = top + 10 + 14 * i
        out.append(f'<line x1="{left + pw + 8}" y1="{ly}" x2="{left + pw + 26}" y2="{ly}" stroke="{s["color"]}" '
                   f'stroke-width="1.6"{dash}/><text x="{left + pw + 30}" y="{ly + 4}" font-size="10">'
                   f'{html.escape(s["label"])}</text>')
    out.append("</svg>")
    return "".join(out)


def mse_series(mse: dict, skip=()) -> list[dict]:
    """Plot series ``method x material`` from a QAResult dict's ``mse`` (but the methods in ``skip``)."""
    return [{"label": f"{LABELS.get(m, m)} {mat}", "values": vals, "color": METHOD_COLORS.get(m, "#333"),
             "dash": MATERIAL_DASH.get(mat, "")}
            for m, by_mat in mse.items() if m not in skip for mat, vals in by_mat.items()]


# -- the page ----------------------------------------------------------------------
_CSS = """body{font-family:sans-serif;margin:24px;color:#222;max-width:1100px}
table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #ccc;padding:3px 8px;font-size:13px}
th{background:#f2f2f2}.error{color:#b00}.warning{color:#a60}.ok{color:#080}
img{image-rendering:pixelated;border:1px solid #ddd}.probe{margin:28px 0;border-top:1px solid #ddd}
.imgs{display:flex;gap:16px;align-items:flex-start;flex-wrap:wrap}code{font-size:12px}"""


def _table(header: list[str], rows: list[list]) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.4g}"


def _probe_section(item: dict, render, images: Path, rel: str) -> str:
    parts = [f'<div class="probe"><h3><code>{html.escape(item["path"])}</code></h3>']
    if item.get("skipped"):
        return parts[0] + f"<p>QA skipped: {html.escape(item['skipped'])}</p></div>"
    summary, mse = item["summary"], item["mse"]
    parts.append(f"<p>split-sum baseline: {html.escape(str(item.get('splitsum')))} (face {item.get('splitsum_face')}); "
                 f"capture <code>{html.escape(str(item.get('capture')))}</code></p>")
    if render is not None:
        slug = _slug(item["path"])
        strip, heat = images / f"{slug}_strip.png", images / f"{slug}_error.png"
        preview.write_png(preview.compose([render]), strip, legend=False)
        heat_img, scales = heat_map_image(render)
        _write_png(heat_img, heat)
        scale_txt = ", ".join(f"{m}: {s:.3g}" for m, s in scales.items())
        parts.append(
            '<div class="imgs">'
            f'<figure><img src="{rel}/{strip.name}" alt="sphere strip"><figcaption>SHE | reference | split-sum per '
            "material across alpha (view +z, tone-mapped per material)</figcaption></figure>"
            f'<figure><img src="{rel}/{heat.name}" alt="error heat maps"><figcaption>|error| luminance, rows per '
            f"material: SHE, split-sum; columns alpha; white = scale ({html.escape(scale_txt)})</figcaption></figure>"
            "</div>"
        )
    lit = bool(item.get("lights")) and item.get("summary_same_lights")
    parts.append(svg_plot(mse_series(mse["mse"], () if lit else (SAME_LIGHTS,)), mse["alphas"], "MSE (linear RGB)"))
    if not lit:
        rows = [[f"{a:g}", _fmt(r)] for a, r in zip(summary["alphas"], summary["ratio"])]
        parts.append(_table(["alpha", "MSE ratio SHE / split-sum"], rows))
        parts.append(f"<p>SHE wins {summary['win_share']:.0%} of this probe's {summary['cases']} cases "
                     "(no probe lights: same lights = end to end).</p></div>")
        return "".join(parts)
    same = item["summary_same_lights"]
    parts.append(f"<p>{item['lights']} point light(s); same lights: {html.escape(str(item.get('same_lights')))}.</p>")
    rows = [[f"{a:g}", _fmt(r), _fmt(e)] for a, r, e in zip(summary["alphas"], same["ratio"], summary["ratio"])]
    parts.append(_table(["alpha", "MSE ratio SHE / split-sum, same lights", "end to end"], rows))
    parts.append(f"<p>SHE wins {same['win_share']:.0%} (same lights), {summary['win_share']:.0%} (end to end) of "
                 f"this probe's {summary['cases']} cases.</p></div>")
    return "".join(parts)


def _aggregate_section(report: dict) -> str:
    """The aggregate QA: both comparisons where a probe QA'd has point lights, else the one."""
    agg, same, t = report["aggregate"], report.get("aggregate_same_lights"), report["thresholds"]
    q = report.get("qa_settings") or {}
    lit = sum(1 for p in report["qa"] if p.get("lights") and p.get("mse"))
    parts = [f"<h2>Reflection QA</h2><p>{q.get('sampled')} of {q.get('candidates')} baked probe(s) "
             f"({q.get('captures')} distinct capture(s)); spheres {q.get('resolution')} px; built split-sum "
             f"face {html.escape(str(q.get('splitsum_face')))}, {q.get('splitsum_samples')} samples.</p>"]
    if not (lit and same):
        parts.append(f"<p>{agg['cases']} cases (probe x alpha x material); SHE wins {agg['win_share']:.1%} "
                     f"(threshold {t['min_win_rate']:.0%}); no probe lights: same lights = end to end.</p>")
        parts.append(svg_plot([{"label": "SHE / split-sum", "values": agg["ratio"], "color": "#1f77b4"}],
                              agg["alphas"], "MSE ratio (geometric mean)", hline=1.0))
        parts.append(_table(["alpha", "MSE ratio SHE / split-sum", "threshold"],
                            [[f"{a:g}", _fmt(r), f"{t['max_mse_ratio']:g}"] for a, r in zip(agg["alphas"], agg["ratio"])]))
        return "".join(parts)
    parts.append(f"<p>{agg['cases']} cases (probe x alpha x material), {lit} probe(s) with point lights.  "
                 "<b>Same lights</b>: SHE against split-sum prefiltered from the capture with the same peaks split "
                 "off, plus the probe's own point lights (the fair comparison); <b>end to end</b>: against split-sum "
                 "of the full capture (what the thresholds read).  SHE wins "
                 f"{same['win_share']:.1%} (same lights), {agg['win_share']:.1%} (end to end; threshold "
                 f"{t['min_win_rate']:.0%}).</p>")
    parts.append(svg_plot([{"label": "same lights", "values": same["ratio"], "color": METHOD_COLORS[SAME_LIGHTS]},
                           {"label": "end to end", "values": agg["ratio"], "color": METHOD_COLORS["splitsum"]}],
                          agg["alphas"], "MSE ratio SHE / split-sum", hline=1.0))
    rows = [[f"{a:g}", _fmt(r), _fmt(e), f"{t['max_mse_ratio']:g}"]
            for a, r, e in zip(agg["alphas"], same["ratio"], agg["ratio"])]
    parts.append(_table(["alpha", "MSE ratio, same lights", "MSE ratio, end to end", "threshold (end to end)"], rows))
    return "".join(parts)


#: what :func:`write_report` writes into its folder: these files, and PNGs in the folder ``IMAGES``
REPORT_FILES, IMAGES = ("index.html", "report.json"), "images"


def write_report(report: dict, renders: list, folder: str | os.PathLike) -> Path:
    """Write ``folder/index.html``, ``folder/report.json`` and ``folder/images/*.png``; return index.html.

    ``report``: :meth:`usd_shexp.usd.validate.ValidationReport.to_dict`;
    ``renders``: :class:`usd_shexp.qa.preview.ProbeRender` objects whose
    ``name`` is a probe path (those probes get images).
    """
    folder = Path(folder)
    images = folder / IMAGES
    images.mkdir(parents=True, exist_ok=True)
    by_name = {r.name: r for r in renders}
    verdict = '<span class="ok">passed</span>' if report["exit_code"] == 0 else '<span class="error">FAILED</span>'
    c = report["counts"]
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>usd-shexp validate: "
             f"{html.escape(report['stage'])}</title><style>{_CSS}</style></head><body>",
             f"<h1>usd-shexp validate</h1><p><code>{html.escape(report['stage'])}</code>: {verdict} "
             f"(exit code {report['exit_code']}) -- {c['error']} error(s), {c['warning']} warning(s), "
             f"{report['probes']} probe(s); checks via {html.escape(report['route'])}</p>"]
    if report["findings"]:
        rows = [[f'<span class="{f["severity"]}">{f["severity"]}</span>', html.escape(f["name"]),
                 f"<code>{html.escape(f['prim'])}</code>", f"<code>{html.escape(f['attribute'] or '')}</code>",
                 html.escape(f["message"])] for f in report["findings"]]
        parts.append("<h2>Findings</h2>" + _table(["severity", "name", "prim", "attribute", "message"], rows))
    if report["threshold_failures"]:
        items = "".join(f"<li class='error'>{html.escape(m)}</li>" for m in report["threshold_failures"])
        parts.append(f"<h2>Failed QA thresholds</h2><ul>{items}</ul>")
    if report.get("aggregate"):
        parts.append(_aggregate_section(report))
    if report.get("bytes"):
        rows = [[html.escape(k), f"{v['per_probe_mean']:.0f}", str(v["total"])] for k, v in report["bytes"].items()]
        parts.append("<h2>Bytes per probe</h2>" + _table(["encoding", "per probe", "total"], rows))
    if report["qa"]:
        parts.append("<h2>Probes</h2>")
        for item in report["qa"]:
            parts.append(_probe_section(item, by_name.get(item["path"]), images, IMAGES))
    parts.append("</body></html>")
    write_text(folder / REPORT_FILES[1], json.dumps(report, indent=1))
    index = folder / REPORT_FILES[0]
    write_text(index, "\n".join(parts))
    return index


__all__ = ["write_report", "heat_map_image", "heat_ramp", "svg_plot", "mse_series", "error_luminance"]
