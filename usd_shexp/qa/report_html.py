"""The HTML report of ``usd-shexp validate --report DIR`` (pxr-free).

``DIR/index.html`` shows, for people:

* the verdict, any extra pictures (:class:`ReportImage`, a section
  headed :data:`EXTRA_TITLE`: rendered frames of the stage's cameras, say),
  the findings table, the findings set apart (not counted) and the failed
  thresholds;
* the aggregate QA numbers per alpha (MSE ratio SHE / split-sum, share of
  cases SHE wins) as a table and an inline SVG plot with the gate's
  ceilings, and bytes per probe; both comparisons where probes have point
  lights: "same lights" (split-sum of the capture with the same peaks split
  off plus the same lights, what the gate reads) and "end to end" (split-sum
  of the full capture);
* for each rendered probe (``validate --report-probes``, spheres of
  ``--report-size`` pixels): a sphere strip across alpha of SHE |
  reference | split-sum + lights | split-sum (``images/<probe>_strip.png``,
  drawn by :func:`usd_shexp.qa.preview.compose`), error heat maps
  ``|method - reference|`` (``images/<probe>_error.png``) with the colour
  ramp's legend in the image and in the page, and a plot of MSE against
  alpha (inline SVG, log scale).

Heat maps: per pixel the Rec.709 luminance of ``|estimate - reference|``
(linear RGB), divided by one scale per probe and material -- the 99th
percentile over SHE and the split-sum it is fairly compared with (same
lights where the render has it, else plain split-sum) and all alphas, so
they compare directly; an end-to-end row beside a same-lights one may
saturate -- and mapped through a black-red-yellow-white ramp (1 = the scale
or more).  Labels in the images are laid out from their measured size
(:mod:`usd_shexp.qa.canvas`) and never overlap.  ``DIR/report.json`` holds
the same numbers as ``--json``.  Every file is written to a temporary name
and renamed.
"""

from __future__ import annotations

import html
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usd_shexp.qa import canvas, preview
from usd_shexp.atomic_write import write_bytes, write_text

#: Heat-map ramp: (position, display RGB) control points.
RAMP = ((0.0, (0.0, 0.0, 0.0)), (0.35, (0.6, 0.0, 0.05)), (0.7, (1.0, 0.55, 0.0)), (1.0, (1.0, 1.0, 0.85)))
HEAT_PERCENTILE = 99.0
#: The heat-map legend: ramp height (pixels), tick positions (fractions of the scale), its label.
RAMP_H = 12
RAMP_TICKS = (0.0, 0.25, 0.5, 0.75, 1.0)
LEGEND_TITLE = "|error| / scale:"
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


def heat_methods(render: preview.ProbeRender) -> list[str]:
    """The methods with a heat-map row: SHE and each split-sum baseline the render has."""
    first = next(iter(render.materials))
    return [m for m in ("she", *preview.BASELINES) if (m, first) in render.images]


def heat_map_image(render: preview.ProbeRender) -> tuple[np.ndarray, dict, list]:
    """``(image (H, W, 3) uint8, scales per material, labels)``: rows material x methods (:func:`heat_methods`),
    columns alpha, and below them the colour ramp with its ticks (the legend of the error scale); ``labels``:
    every label drawn, ``{"text", "box": [x0, y0, x1, y1]}``, and each tile as ``{"text": "tile", ...}``.

    Laid out on the preview's grid (:class:`usd_shexp.qa.canvas.Grid`: columns
    and label column sized from the measured labels) so it lines up with the
    sphere strip of the same tile size.
    """
    res = render.views.resolution
    methods = heat_methods(render)
    rows = [(mat, m) for mat in render.materials for m in methods]
    mask = np.zeros((res, res), dtype=bool)
    mask[render.views.pixel[:, 0], render.views.pixel[:, 1]] = True
    # the scale: over SHE and the split-sum it is fairly compared with (same lights where drawn: the end-to-end
    # row, often 100x worse, then saturates rather than turning the other rows black)
    scaled = [m for m in methods if m != "splitsum"] if preview.BASELINES[0] in methods else methods
    scales = {}
    for mat in render.materials:
        errs = np.concatenate([error_luminance(render, m, mat)[:, mask].ravel() for m in scaled])
        scales[mat] = float(np.percentile(errs, HEAT_PERCENTILE)) if errs.size else 0.0
    white = {mat: f"white = {scales[mat]:.3g}" for mat in render.materials}
    ticks = [(f, "0" if f == 0 else ("scale" if f == 1 else f"{f:g} x scale")) for f in RAMP_TICKS]
    labels = ["alpha", LEGEND_TITLE, *render.materials, *white.values(),
              *(preview.METHOD_LABELS[m] for m in methods)]
    grid = canvas.Grid.fit(res, len(render.alphas), labels, [f"{a:.2f}" for a in render.alphas])
    row_h = grid.row_height(3)  # material, method, "white = scale"
    # the ramp spans the tiles, or more where its tick labels need the room (a tick apart: the widest + PAD)
    tick_w = max(canvas.text_width(text) for _, text in ticks) + canvas.PAD
    bar_x0 = grid.col_x(0)
    bar_x1 = max(grid.col_x(len(render.alphas) - 1) + res, bar_x0 + (len(ticks) - 1) * tick_w + 1)
    title = f"{render.name}   |error| luminance"
    width = max(grid.width, 2 * canvas.MARGIN + canvas.text_width(title, canvas.TITLE_FONT_SIZE),
                bar_x1 + canvas.text_width(ticks[-1][1]) // 2 + canvas.MARGIN)
    legend_h = 2 * canvas.LINE_H + RAMP_H + 6
    height = 2 * canvas.MARGIN + canvas.TITLE_H + canvas.HEADER_H + len(rows) * (row_h + canvas.GAP) + legend_h
    out = canvas.Canvas(width, height)
    tiles = [{"text": "ramp", "box": [bar_x0, 0, bar_x1, 0]}]  # the ramp's box, set below
    y = canvas.MARGIN
    out.text(canvas.MARGIN, y + canvas.TITLE_H - 9, title, canvas.TITLE_FONT_SIZE)
    y += canvas.TITLE_H
    out.text(canvas.MARGIN, y + canvas.HEADER_H - 7, "alpha", canvas.FONT_SIZE, canvas.DIM_TEXT)
    for i, a in enumerate(render.alphas):
        out.text(grid.centre(i), y + canvas.HEADER_H - 7, f"{a:.2f}", canvas.FONT_SIZE, canvas.DIM_TEXT, align="center")
    y += canvas.HEADER_H
    for mat, method in rows:
        lum = error_luminance(render, method, mat) / max(scales[mat], 1e-30)
        lines = ((mat, canvas.TEXT), (preview.METHOD_LABELS[method], canvas.TEXT), (white[mat], canvas.DIM_TEXT))
        for k, (line, color) in enumerate(lines):
            out.text(canvas.MARGIN, y + canvas.FONT_SIZE + k * canvas.LINE_H, line, canvas.FONT_SIZE, color)
        for i, tile in enumerate(lum):
            out.paste(grid.col_x(i), y, np.where(mask[..., None], heat_ramp(tile), canvas.CANVAS))
            tiles.append({"text": "tile", "box": [grid.col_x(i), y, grid.col_x(i) + res, y + res]})
        y += row_h + canvas.GAP
    # the legend: the ramp from 0 to the scale (per material: "white = ..." at the rows), ticks and their values
    out.text(canvas.MARGIN, y + canvas.FONT_SIZE, LEGEND_TITLE, canvas.FONT_SIZE, canvas.DIM_TEXT)
    bar = heat_ramp(np.linspace(0.0, 1.0, bar_x1 - bar_x0))
    tiles[0]["box"] = [bar_x0, y + 4, bar_x1, y + 4 + RAMP_H + 4]  # with its tick marks
    out.paste(bar_x0, y + 4, np.ascontiguousarray(np.broadcast_to(bar[None], (RAMP_H, bar_x1 - bar_x0, 3))))
    for f, text in ticks:
        x = bar_x0 + int(round(f * (bar_x1 - bar_x0 - 1)))
        out.paste(x, y + 4 + RAMP_H, np.full((4, 1, 3), canvas.TEXT))
        out.text(x, y + RAMP_H + 8 + canvas.FONT_SIZE, text, canvas.FONT_SIZE, canvas.DIM_TEXT, align="center")
    return preview.quantize(out.pixels()), scales, out.labels + tiles


def _write_png(image: np.ndarray, path: Path) -> None:
    preview.write_png(preview.Preview(image, [], [], False), path, legend=False)


# -- plots -----------------------------------------------------------------------
def svg_plot(series: list[dict], alphas, ylabel: str, log: bool = True, hline: float | None = None,
             width: int = 600, height: int = 240) -> str:
    """An inline SVG line plot against alpha.

    ``series``: ``{"label", "values" (per alpha), "color", "dash"}``; y on a
    log10 axis when ``log``; ``hline``: a dashed reference line (e.g. ratio 1).
    """
    left, right, top, bottom = 58, 220, 12, 36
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
.imgs{display:flex;gap:16px;align-items:flex-start;flex-wrap:wrap}code{font-size:12px}
figure{margin:0}figcaption{font-size:13px;max-width:640px}.ramp{width:240px;height:12px;border:1px solid #888}
table.legend td{border:none;padding:2px 6px}.frames img{max-width:100%}"""


def ramp_legend(scales: dict) -> str:
    """The heat maps' error scale as an HTML legend: per material, the colour ramp from 0 to its scale."""
    stops = ", ".join(f"rgb({r * 255:.0f},{g * 255:.0f},{b * 255:.0f}) {p:.0%}" for p, (r, g, b) in RAMP)
    rows = "".join(
        f'<tr><td>{html.escape(m)}</td><td>0</td><td><div class="ramp" style="background:linear-gradient(to right, '
        f'{stops})"></div></td><td>{scale:.3g} (and above)</td></tr>' for m, scale in scales.items())
    return f'<table class="legend"><tr><th colspan="4">error scale: |error| luminance, linear</th></tr>{rows}</table>'


def _table(header: list[str], rows: list[list]) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.4g}"


def _probe_section(item: dict, render, images: Path, rel: str, ceilings: dict) -> str:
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
        heat_img, scales, _ = heat_map_image(render)
        _write_png(heat_img, heat)
        rows = ", ".join(preview.METHOD_LABELS[m] for m in render.methods)
        parts.append(
            '<div class="imgs">'
            f'<figure><img src="{rel}/{strip.name}" alt="sphere strip"><figcaption>Rows per material: '
            f"{html.escape(rows)}; columns alpha; view +z, {render.views.resolution} px spheres, tone-mapped per "
            "material (EV at the row). Under the rows: this view's MSE ratio SHE / each split-sum.</figcaption></figure>"
            f'<figure><img src="{rel}/{heat.name}" alt="error heat maps"><figcaption>|method - reference| luminance '
            "per pixel, divided by one scale per material: the 99th percentile over SHE and the split-sum it is "
            "fairly compared with (same lights where drawn) and all alphas, so they compare directly; white is the "
            "scale or more (the end-to-end row may saturate).</figcaption>" + ramp_legend(scales) + "</figure></div>"
        )
    lit = bool(item.get("lights")) and item.get("summary_same_lights")
    parts.append(svg_plot(mse_series(mse["mse"], () if lit else (SAME_LIGHTS,)), mse["alphas"], "MSE (linear RGB)"))
    if not lit:
        rows = [[f"{a:g}", _fmt(r), f"{c:g}"] for a, r, c in zip(summary["alphas"], summary["ratio"], ceilings["no_lights"])]
        parts.append(_table(["alpha", "MSE ratio SHE / split-sum", "ceiling"], rows))
        parts.append(f"<p>SHE wins {summary['win_share']:.0%} of this probe's {summary['cases']} cases "
                     "(no probe lights: same lights = end to end).</p></div>")
        return "".join(parts)
    same = item["summary_same_lights"]
    parts.append(f"<p>{item['lights']} point light(s); same lights: {html.escape(str(item.get('same_lights')))}.</p>")
    rows = [[f"{a:g}", _fmt(r), f"{c:g}", _fmt(e)]
            for a, r, c, e in zip(summary["alphas"], same["ratio"], ceilings["lights"], summary["ratio"])]
    parts.append(_table(["alpha", "MSE ratio SHE / split-sum, same lights", "ceiling", "end to end"], rows))
    parts.append(f"<p>SHE wins {same['win_share']:.0%} (same lights), {summary['win_share']:.0%} (end to end) of "
                 f"this probe's {summary['cases']} cases.</p></div>")
    return "".join(parts)


def _aggregate_section(report: dict) -> str:
    """The aggregate QA: both comparisons where a probe QA'd has point lights, else the one; the gate's ceilings."""
    agg, same, t = report["aggregate"], report.get("aggregate_same_lights"), report["thresholds"]
    q = report.get("qa_settings") or {}
    lit = sum(1 for p in report["qa"] if p.get("lights") and p.get("mse"))
    unlit = sum(1 for p in report["qa"] if not p.get("lights") and p.get("mse"))
    ceilings = t["ceilings"]["lights" if lit else "no_lights"]
    parts = [f"<h2>Reflection QA</h2><p>{q.get('sampled')} of {q.get('candidates')} baked probe(s) "
             f"({q.get('captures')} distinct capture(s)); spheres {q.get('resolution')} px; built split-sum "
             f"face {html.escape(str(q.get('splitsum_face')))}, {q.get('splitsum_samples')} samples.  "
             "The gate: every probe's same-lights MSE ratio at most the ceiling at each alpha"
             + (" (probes without lights: " + ", ".join(f"{c:g}" for c in t["ceilings"]["no_lights"]) + ")"
                if lit and unlit and t["ceilings"]["no_lights"] != ceilings else "")
             + f"; SHE wins at least {t['min_win_rate']:.0%} of the cases.</p>"]
    if not (lit and same):
        parts.append(f"<p>{agg['cases']} cases (probe x alpha x material); SHE wins {agg['win_share']:.1%}; "
                     "no probe lights: same lights = end to end.</p>")
        parts.append(svg_plot([{"label": "SHE / split-sum", "values": agg["ratio"], "color": "#1f77b4"},
                               {"label": "ceiling (each probe)", "values": ceilings, "color": "#888", "dash": "4,3"}],
                              agg["alphas"], "MSE ratio (geometric mean)", hline=1.0))
        parts.append(_table(["alpha", "MSE ratio SHE / split-sum", "ceiling (each probe)"],
                            [[f"{a:g}", _fmt(r), f"{c:g}"] for a, r, c in zip(agg["alphas"], agg["ratio"], ceilings)]))
        return "".join(parts)
    parts.append(f"<p>{agg['cases']} cases (probe x alpha x material), {lit} probe(s) with point lights.  "
                 "<b>Same lights</b> (what the gate reads): SHE against split-sum prefiltered from the capture with "
                 "the same peaks split off, plus the probe's own point lights (the fair comparison); <b>end to "
                 "end</b>: against split-sum of the full capture.  SHE wins "
                 f"{same['win_share']:.1%} (same lights), {agg['win_share']:.1%} (end to end).</p>")
    parts.append(svg_plot([{"label": "same lights", "values": same["ratio"], "color": METHOD_COLORS[SAME_LIGHTS]},
                           {"label": "end to end", "values": agg["ratio"], "color": METHOD_COLORS["splitsum"]},
                           {"label": "ceiling (each probe)", "values": ceilings, "color": "#888", "dash": "4,3"}],
                          agg["alphas"], "MSE ratio SHE / split-sum", hline=1.0))
    rows = [[f"{a:g}", _fmt(r), _fmt(e), f"{c:g}"] for a, r, e, c in zip(agg["alphas"], same["ratio"], agg["ratio"], ceilings)]
    parts.append(_table(["alpha", "MSE ratio, same lights", "MSE ratio, end to end", "ceiling (each probe, same lights)"],
                        rows))
    return "".join(parts)


#: what :func:`write_report` writes into its folder: these files, and PNGs in the folder ``IMAGES``
REPORT_FILES, IMAGES = ("index.html", "report.json"), "images"


@dataclass(frozen=True)
class ReportImage:
    """An extra picture for the report's :data:`EXTRA_TITLE` section (a rendered frame of a stage camera, say):
    ``path`` an image a browser shows (PNG, JPEG), ``caption`` its text."""

    path: str
    caption: str = ""


#: The heading of the section that shows :class:`ReportImage` pictures.
EXTRA_TITLE = "Frames"


def _extra_section(extra: list, images: Path, rel: str) -> str:
    """The extra pictures, copied into ``images/extra/`` (the report folder stays self-contained)."""
    parts = [f'<h2>{html.escape(EXTRA_TITLE)}</h2><div class="imgs frames">']
    for i, image in enumerate(extra):
        source = Path(image.path)
        try:
            data = source.read_bytes()
        except OSError as exc:
            raise OSError(f"report image {source}: cannot read it: {exc.strerror or exc}") from None
        name = f"{i:02d}_{_slug(source.stem)}{source.suffix.lower()}"
        write_bytes(images / "extra" / name, data)
        parts.append(f'<figure><img src="{rel}/extra/{name}" alt="{html.escape(source.name)}">'
                     f"<figcaption>{html.escape(image.caption or source.name)}</figcaption></figure>")
    return "".join(parts) + "</div>"


def write_report(report: dict, renders: list, folder: str | os.PathLike, extra: list | None = None) -> Path:
    """Write ``folder/index.html``, ``folder/report.json`` and ``folder/images/*.png``; return index.html.

    ``report``: :meth:`usd_shexp.usd.validate.ValidationReport.to_dict`;
    ``renders``: :class:`usd_shexp.qa.preview.ProbeRender` objects whose
    ``name`` is a probe path (those probes get images); ``extra``:
    :class:`ReportImage` pictures shown in their own section after the
    verdict (copied into ``folder/images/extra/``).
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
    if extra:
        (images / "extra").mkdir(exist_ok=True)
        parts.append(_extra_section(extra, images, "images"))
    if report["findings"]:
        rows = [[f'<span class="{f["severity"]}">{f["severity"]}</span>', html.escape(f["name"]),
                 f"<code>{html.escape(f['prim'])}</code>", f"<code>{html.escape(f['attribute'] or '')}</code>",
                 html.escape(f["message"])] for f in report["findings"]]
        parts.append("<h2>Findings</h2>" + _table(["severity", "name", "prim", "attribute", "message"], rows))
    if report.get("set_apart"):
        rows = [[html.escape(f["name"]), f"<code>{html.escape(f['prim'])}</code>", html.escape(f["message"]),
                 html.escape(f["reason"])] for f in report["set_apart"]]
        parts.append("<h2>Set apart (reported, not counted; <code>--all</code> counts them)</h2>"
                     + _table(["name", "prim", "message", "why not counted"], rows))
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
            parts.append(_probe_section(item, by_name.get(item["path"]), images, IMAGES,
                                        report["thresholds"]["ceilings"]))
    parts.append("</body></html>")
    write_text(folder / REPORT_FILES[1], json.dumps(report, indent=1))
    index = folder / REPORT_FILES[0]
    write_text(index, "\n".join(parts))
    return index


__all__ = ["write_report", "ReportImage", "EXTRA_TITLE", "heat_map_image", "heat_methods", "heat_ramp", "ramp_legend",
           "svg_plot", "mse_series", "error_luminance"]
