"""Preview strips: sphere renders of probes across roughness, as one PNG.

For each probe, one orthographic view of a unit sphere (a view of the QA
protocol, :func:`usd_shexp.qa.protocol.sphere_views`; ``+z`` by default: the camera
on +Z looking along -Z, image up = +Y) is rendered per ``(alpha, material)``:

* ``she``: the probe's reconstruction :meth:`ShExpProbe.evaluate`;
* with a capture, ``reference`` (exact quadrature over the capture at the QA
  reference resolution, :func:`usd_shexp.qa.protocol.reference_terms`) and
  ``splitsum`` (the split-sum baseline built from the same capture).

Error numbers, with a capture: per (alpha, material) the MSE of linear RGB
over the view's sphere pixels for SHE and split-sum against the reference,
and their ratio (:func:`usd_shexp.qa.protocol.compare` on that one view).  These are
the preview's own pixels, not the 14-view QA protocol numbers.

Layout (``R`` = resolution; every tile is ``R x R``)::

    +------------------------------------------------------------------+
    | title: probe path, degrees, bytes                    (TITLE_H)   |
    | alpha         0.25     0.36     ...                  (HEADER_H)  |
    | dielectric    [tile]   [tile]   ...     (max(R, 3 lines) + GAP)  |
    | SHE                                                              |
    | EV +2.10                                                         |
    | dielectric / reference / EV ...         (with a capture)         |
    | dielectric / split-sum / EV ...         (with a capture)         |
    | MSE SHE / split-sum  0.47  0.30  ...    (LINE_H, with a capture) |
    | gold ...                                                         |
    +------------------------------------------------------------------+

one block per probe, stacked top to bottom.  The label column is as wide as
its widest label and each alpha column as wide as the larger of the tile
and its widest figure (measured text, :class:`usd_shexp.qa.canvas.Grid`),
so no label runs into another or into a tile at any ``R``.  Tile ``x, y``
(top-left pixel) of every tile are listed in :attr:`Preview.tiles`, every
label's box in :attr:`Preview.labels`, both in the JSON legend written
beside the PNG.  Outside the sphere a tile shows the canvas colour.

Tone mapping (per probe and material, shared by that material's rows so
SHE, reference and split-sum compare directly; per material because a
dielectric reflects ~4 % of what gold does)::

    display = srgb_oetf(clamp(2^EV * linear, 0, 1))

``srgb_oetf`` is OpenColorIO's ``lin_rec709_scene -> srgb_rec709_scene``
(the piecewise sRGB curve: ``12.92 x`` below 0.0031308, else
``1.055 x^(1/2.4) - 0.055``) and the result is quantised to 8 bits by
rounding.  ``EV`` is given, or automatic: the exposure that maps the mean
luminance (Rec.709 weights) of the material's SHE pixels to 0.18.  Labels are
drawn with OpenImageIO's ``render_text`` (the font shipped with OpenImageIO);
where no font is available the PNG has no text and the legend says so.
This module imports no ``pxr``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usd_shexp.envmap import capture_cache
from usd_shexp.qa import preview_captures
from usd_shexp.qa import protocol as qa
from usd_shexp.atomic_write import atomic_path
from usd_shexp.qa.canvas import (
    BLOCK_GAP,
    CANVAS,
    DIM_TEXT,
    FONT_SIZE,
    GAP,
    HEADER_H,
    LINE_H,
    MARGIN,
    TEXT,
    TITLE_FONT_SIZE,
    TITLE_H,
    Canvas,
    Grid,
    text_width,
)
from usd_shexp.envmap.colorspace import WORKING_SPACE, convert

#: Camera name -> index into :func:`usd_shexp.qa.protocol.camera_directions`.
VIEWS = {"+x": 0, "-x": 1, "+y": 2, "-y": 3, "+z": 4, "-z": 5}
#: Rows in this order; ``splitsum_same_lights``: split-sum of the capture with the probe's peaks split off plus
#: its disc lights (the QA's same-lights baseline, :mod:`usd_shexp.usd.validate.lights`), drawn by the report.
METHODS = ("she", "reference", "splitsum_same_lights", "splitsum")
METHOD_LABELS = {"she": "SHE", "reference": "reference", "splitsum_same_lights": "split-sum + lights",
                 "splitsum": "split-sum"}
#: The baselines SHE's error is compared with under the tiles, in this order.
BASELINES = ("splitsum_same_lights", "splitsum")
DISPLAY_SPACE = "srgb_rec709_scene"
#: Mean SHE luminance maps to this display-linear value under auto exposure.
AUTO_KEY = 0.18
LUMA = np.array([0.2126, 0.7152, 0.0722])

#: zlib level of the PNG (3: half the time of the default 6 for ~10 % more bytes).
PNG_COMPRESSION = 3



def view_samples(resolution: int = 96, view: str = "+z") -> qa.SphereViews:
    """The samples of one QA sphere view: ``n, v (N, 3)``, ``pixel (N, 2)``."""
    if view not in VIEWS:
        raise ValueError(f"view must be one of {', '.join(VIEWS)}; got {view!r}")
    if int(resolution) < 8:
        raise ValueError(f"preview resolution must be >= 8 pixels, got {resolution}")
    views = qa.sphere_views(int(resolution))
    sel = views.view == VIEWS[view]
    return qa.SphereViews(
        views.n[sel], views.v[sel], views.view[sel], views.pixel[sel], views.cameras, views.resolution
    )


@dataclass
class ProbeRender:
    """Linear renders of one probe.

    ``images[(method, material)]``: ``(A, R, R, 3)`` float64 linear radiance
    (0 outside the sphere), ``A = len(alphas)``; ``errors``: the
    :class:`usd_shexp.qa.protocol.QAResult` over this view (None without a capture).
    """

    name: str
    alphas: tuple[float, ...]
    materials: dict[str, tuple[float, float, float]]
    views: qa.SphereViews
    view: str
    images: dict[tuple[str, str], np.ndarray]
    errors: qa.QAResult | None = None
    info: dict = field(default_factory=dict)

    @property
    def methods(self) -> list[str]:
        return [m for m in METHODS if any(k[0] == m for k in self.images)]

    def samples(self, method: str, material: str) -> np.ndarray:
        """Linear values at the sphere pixels, ``(A, N, 3)`` (``views.pixel`` order)."""
        img = self.images[(method, material)]
        return img[:, self.views.pixel[:, 0], self.views.pixel[:, 1]]


def _scatter(views: qa.SphereViews, values: np.ndarray) -> np.ndarray:
    return views.image(values, int(views.view[0]) if len(views.view) else 0)


def render_probe(
    probe,
    name: str = "probe",
    env=None,
    *,
    alphas=qa.QA_ALPHAS,
    materials=None,
    resolution: int = 96,
    view: str = "+z",
    splitsum=True,
    splitsum_face: int | None = None,
    splitsum_samples: int = 1024,
    cache=None,
) -> ProbeRender:
    """Render ``probe`` (an :class:`ShExpProbe`) across ``alphas`` and ``materials``.

    ``env``: the probe's capture (:class:`usd_shexp.envmap.environment.Environment`)
    or None.  With it, the reference and (unless ``splitsum`` is False) the
    split-sum rows are added and the errors computed.  ``splitsum``: True
    (build :class:`usd_shexp.baselines.splitsum.SplitSum` from ``env`` with
    ``splitsum_face`` -- None: the capture's own face, at most 128,
    :func:`usd_shexp.baselines.splitsum.capture_face` -- and ``splitsum_samples``),
    False, or an object with ``evaluate(n, v, alpha, f0)``.  ``cache``: an
    :class:`usd_shexp.envmap.capture_cache.ArrayCache` for the per-capture work (the
    reference terms and the prefiltered levels, keyed by the capture's
    content), or None.  The reference quadrature is the slow part (sphere
    pixels x 32768 texels per alpha).
    """
    materials = dict(qa.MATERIALS if materials is None else materials)
    alphas = tuple(float(a) for a in alphas)
    if not alphas:
        raise ValueError("at least one alpha is needed")
    views = view_samples(resolution, view)
    methods = {"she": probe}
    terms = None
    if env is not None:
        content = capture_cache.content_hash(env) if cache is not None else None
        terms = preview_captures.reference_terms(env, views, view, alphas, cache, content)
        if splitsum is True:
            splitsum = preview_captures.splitsum(env, splitsum_face, splitsum_samples, alphas, cache, content)
        if splitsum is not False and splitsum is not None:
            methods["splitsum"] = splitsum
    return render_from_terms(probe, name, methods, views, terms, alphas, materials)


def render_from_terms(probe, name: str, methods: dict, views: qa.SphereViews, terms, alphas=qa.QA_ALPHAS,
                      materials=None) -> ProbeRender:
    """A :class:`ProbeRender` of ``methods`` (name -> object with ``evaluate(n, v, alpha, f0)``; ``"she"``
    first) on one view's samples ``views``, with the reference from ``terms`` (per alpha ``(E0, E1)`` on those
    samples, :func:`usd_shexp.qa.protocol.reference_terms`; None: no reference, no errors).  ``probe``: the
    :class:`ShExpProbe` the title describes; its ``terms`` are used for ``"she"`` when it is that method.
    """
    materials = dict(qa.MATERIALS if materials is None else materials)
    alphas = tuple(float(a) for a in alphas)
    index = int(views.view[0]) if len(views.view) else VIEWS["+z"]
    view = next((k for k, i in VIEWS.items() if i == index), "+z")
    images = {}
    errors = None if terms is None else qa.QAResult(alphas, {name: {} for name in methods})
    # SHE's (E0_hat, E1_hat) once per alpha for every material: its evaluate is F0 E0_hat + (1 - F0) E1_hat
    own = hasattr(probe, "terms") and methods.get("she") is probe
    she_terms = [probe.terms(views.n, views.v, a) for a in alphas] if own else None
    for mat, f0 in materials.items():
        f0 = np.asarray(f0, dtype=np.float64)
        truths = None if terms is None else [f0 * e0 + (1.0 - f0) * e1 for e0, e1 in terms]
        for method, model in methods.items():
            if method == "she" and she_terms is not None:
                values = [f0 * e0 + (1.0 - f0) * e1 for e0, e1 in she_terms]
            else:  # every alpha in one call (the per-sample alpha of evaluate); the values are per pixel
                count = views.n.shape[0]
                stacked = model.evaluate(np.tile(views.n, (len(alphas), 1)), np.tile(views.v, (len(alphas), 1)),
                                         np.repeat(np.asarray(alphas), count), f0=f0)
                values = list(stacked.reshape(len(alphas), count, 3))
            images[(method, mat)] = np.stack([_scatter(views, x) for x in values])
            if errors is not None:  # qa.compare's MSE, from the same values
                errors.mse[method][mat] = np.array([np.mean((x - t) ** 2) for x, t in zip(values, truths)])
        if truths is not None:
            images[("reference", mat)] = np.stack([_scatter(views, t) for t in truths])
    info = {
        "p_degree": probe.p_degree,
        "t_degree": probe.t_degree,
        "q_degree": probe.q_degree,
        "bytes": probe.nbytes(),
        "alpha_range": list(probe.alpha_range),
        "lights": probe.lights.astype(np.float64).tolist(),  # [[dx, dy, dz, Pr, Pg, Pb, angle]] (probe_lights)
    }
    return ProbeRender(name, alphas, materials, views, view, images, errors, info)


def error_rows(render: ProbeRender) -> list[dict]:
    """Per (alpha, material): ``mse_she``, ``mse_splitsum`` and ``ratio`` (None if absent)."""
    if render.errors is None:
        return []
    rows = []
    mse = render.errors.mse
    for mat in render.materials:
        for i, a in enumerate(render.alphas):
            she = float(mse["she"][mat][i])
            ss = float(mse["splitsum"][mat][i]) if "splitsum" in mse else None
            ratio = she / ss if ss else None
            rows.append({"alpha": a, "material": mat, "mse_she": she, "mse_splitsum": ss, "ratio": ratio})
    return rows


def format_error_table(renders: list[ProbeRender]) -> str:
    """A plain-text table of :func:`error_rows` for every probe with a capture."""
    lines = []
    for r in renders:
        rows = error_rows(r)
        if not rows:
            lines.append(f"{r.name}: no capture, no error numbers")
            continue
        lines.append(f"{r.name} (MSE of linear RGB over the {r.view} view's sphere pixels)")
        lines.append(f"  {'material':<11}{'alpha':>6}{'SHE':>12}{'split-sum':>12}{'ratio':>8}")
        for row in rows:
            ss = "-" if row["mse_splitsum"] is None else f"{row['mse_splitsum']:.4e}"
            ratio = "-" if row["ratio"] is None else f"{row['ratio']:.3f}"
            lines.append(f"  {row['material']:<11}{row['alpha']:>6.2f}{row['mse_she']:>12.4e}{ss:>12}{ratio:>8}")
    return "\n".join(lines)


# -- tone mapping -------------------------------------------------------------
def auto_exposure(render: ProbeRender, material: str) -> float:
    """EV mapping the mean luminance of the SHE pixels of ``material`` to :data:`AUTO_KEY`."""
    values = render.samples("she", material).reshape(-1, 3)
    mean = float(np.mean(values @ LUMA)) if values.size else 0.0
    if not np.isfinite(mean) or mean <= 0.0:
        return 0.0
    return float(np.log2(AUTO_KEY / mean))


def tonemap(linear: np.ndarray, exposure: float) -> np.ndarray:
    """Display values ``[..., 3]`` in [0, 1]: sRGB OETF of ``clamp(2^EV x, 0, 1)`` (OCIO)."""
    scaled = np.clip(np.asarray(linear, dtype=np.float64) * 2.0 ** float(exposure), 0.0, 1.0)
    return np.clip(convert(scaled, WORKING_SPACE, DISPLAY_SPACE), 0.0, 1.0)


def quantize(display: np.ndarray) -> np.ndarray:
    """8-bit code values: ``round(255 x)``."""
    return np.round(np.clip(display, 0.0, 1.0) * 255.0).astype(np.uint8)


# -- composition --------------------------------------------------------------
@dataclass
class Preview:
    """A composed preview: ``image (H, W, 3)`` uint8 sRGB, tile and probe records."""

    image: np.ndarray
    tiles: list[dict]
    probes: list[dict]
    text_rendered: bool
    labels: list = field(default_factory=list)  # {"text", "box": [x0, y0, x1, y1]} of every label drawn

    def legend(self) -> dict:
        """JSON-safe description of the layout, exposures and error numbers."""
        return {
            "width": int(self.image.shape[1]),
            "height": int(self.image.shape[0]),
            "tonemap": "display = srgb_oetf(clamp(2^EV * linear, 0, 1)), 8-bit rounded; "
            f"OCIO {WORKING_SPACE} -> {DISPLAY_SPACE}",
            "text_rendered": self.text_rendered,
            "probes": self.probes,
            "tiles": self.tiles,
            "labels": self.labels,
        }


def _baselines(render: ProbeRender) -> list[str]:
    """The split-sum methods with error figures under the tiles (same lights first)."""
    mse = render.errors.mse if render.errors is not None else {}
    return [m for m in BASELINES if m in mse]


def _error_figures(render: ProbeRender, material: str) -> list[tuple[str, list[str]]]:
    """``[(row label, figure per alpha)]``: MSE ratio SHE / each baseline, or SHE's MSE without one."""
    if render.errors is None:
        return []
    mse = render.errors.mse
    rows = [(f"MSE SHE / {METHOD_LABELS[b]}", [f"{r:.2g}" for r in mse["she"][material] / np.maximum(mse[b][material],
                                                                                                        1e-300)])
            for b in _baselines(render)]
    return rows or [("MSE SHE", [f"{x:.2g}" for x in mse["she"][material]])]


def _title(r: ProbeRender) -> str:
    info = r.info
    tail = f"/T{info['t_degree']}" if info.get("t_degree", -1) >= 0 else ""
    lights = f" + {len(info['lights'])} light{'s' if len(info['lights']) != 1 else ''}" if info.get("lights") else ""
    return f"{r.name}   P{info['p_degree']}/Q{info['q_degree']}{tail}{lights}, {info['bytes']} B"


def compose(renders: list[ProbeRender], exposure: float | None = None) -> Preview:
    """Lay out ``renders`` (same alphas and resolution) as one image; see the module doc.

    Columns and rows are sized from the labels' measured text
    (:class:`usd_shexp.qa.canvas.Grid`), so no label overlaps another or a
    tile; every label's box is in :attr:`Preview.labels`.
    """
    if not renders:
        raise ValueError("nothing to compose: no probe renders")
    alphas, res = renders[0].alphas, renders[0].views.resolution
    if any(r.alphas != alphas or r.views.resolution != res for r in renders):
        raise ValueError("every probe render of one preview must share alphas and resolution")
    evs = [{m: auto_exposure(r, m) if exposure is None else float(exposure) for m in r.materials} for r in renders]
    figures = {(i, m): _error_figures(r, m) for i, r in enumerate(renders) for m in r.materials}
    labels = ["alpha"] + [t for i, r in enumerate(renders) for m in r.materials
                          for t in [m, *(METHOD_LABELS[x] for x in r.methods), f"EV {evs[i][m]:+.2f}"]
                          + [label for label, _ in figures[(i, m)]]]
    grid = Grid.fit(res, len(alphas), labels, [f"{a:.2f}" for a in alphas]
                    + [t for rows in figures.values() for _, row in rows for t in row])
    row_h = grid.row_height(3)  # material, method, exposure
    width = max([grid.width] + [2 * MARGIN + text_width(_title(r), TITLE_FONT_SIZE) for r in renders])
    height = 2 * MARGIN + BLOCK_GAP * (len(renders) - 1) + sum(
        TITLE_H + HEADER_H + sum(len(r.methods) * (row_h + GAP) + len(figures[(i, m)]) * LINE_H + 2 * GAP
                                 for m in r.materials)
        for i, r in enumerate(renders))
    canvas = Canvas(width, height)
    tiles, probes = [], []
    y = MARGIN
    for index, r in enumerate(renders):
        canvas.text(MARGIN, y + TITLE_H - 9, _title(r), TITLE_FONT_SIZE)
        y += TITLE_H
        canvas.text(MARGIN, y + HEADER_H - 7, "alpha", FONT_SIZE, DIM_TEXT)
        for i, a in enumerate(alphas):
            canvas.text(grid.centre(i), y + HEADER_H - 7, f"{a:.2f}", FONT_SIZE, DIM_TEXT, align="center")
        y += HEADER_H
        mask = np.zeros((res, res), dtype=bool)
        mask[r.views.pixel[:, 0], r.views.pixel[:, 1]] = True
        for mat in r.materials:
            ev = evs[index][mat]
            for method in r.methods:
                for k, (line, color) in enumerate(((mat, TEXT), (METHOD_LABELS[method], TEXT), (f"EV {ev:+.2f}", DIM_TEXT))):
                    canvas.text(MARGIN, y + FONT_SIZE + k * LINE_H, line, FONT_SIZE, color)
                displays = np.where(mask[None, ..., None], tonemap(r.images[(method, mat)], ev), CANVAS)
                for i, a in enumerate(alphas):
                    x = grid.col_x(i)
                    canvas.paste(x, y, displays[i])
                    tiles.append({"probe": index, "method": method, "material": mat, "alpha": a,
                                  "x": x, "y": y, "size": res})
                y += row_h + GAP
            for label, row in figures[(index, mat)]:
                canvas.text(MARGIN, y + LINE_H - 5, label, FONT_SIZE, DIM_TEXT)
                for i, text in enumerate(row):
                    canvas.text(grid.centre(i), y + LINE_H - 5, text, FONT_SIZE, DIM_TEXT, align="center")
                y += LINE_H
            y += 2 * GAP  # the next material's rows apart from these figures
        probes.append({"name": r.name, "exposure": evs[index], "view": r.view, "methods": r.methods,
                       "materials": {k: list(v) for k, v in r.materials.items()}, "alphas": list(alphas),
                       **r.info, "errors": error_rows(r)})
        y += BLOCK_GAP
    return Preview(quantize(canvas.pixels()), tiles, probes, canvas.text_ok, canvas.labels)


# -- output -------------------------------------------------------------------
def legend_path(png_path: str | os.PathLike) -> Path:
    """The JSON legend written beside a preview PNG: ``preview.png`` -> ``preview.json``."""
    return Path(png_path).with_suffix(".json")


def _atomic_write(path: Path, writer) -> None:
    """Write through ``writer(tmp)`` to a temporary file beside ``path``, then rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        writer(tmp)


def write_png(preview: Preview, path: str | os.PathLike, legend: bool = True) -> Path:
    """Write the preview as an 8-bit RGB PNG (atomically) and its JSON legend beside it."""
    import OpenImageIO as oiio

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"preview output must be a .png file, got {path}")

    def write_image(tmp: str) -> None:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise OSError(f"{path}: OpenImageIO cannot create a PNG writer: {oiio.geterror()}")
        height, width = preview.image.shape[:2]
        spec = oiio.ImageSpec(width, height, 3, oiio.UINT8)
        spec.attribute("png:compressionLevel", PNG_COMPRESSION)
        ok = out.open(tmp, spec) and out.write_image(preview.image)
        error = out.geterror()
        out.close()
        if not ok:
            raise OSError(f"{path}: writing the preview PNG failed: {error}")

    _atomic_write(path, write_image)
    if legend:
        text = json.dumps(preview.legend(), indent=1)
        _atomic_write(legend_path(path), lambda tmp: Path(tmp).write_text(text))
    return path


__all__ = ["VIEWS", "METHODS", "BASELINES", "ProbeRender", "Preview", "view_samples", "render_probe",
           "render_from_terms", "error_rows", "format_error_table", "auto_exposure", "tonemap", "quantize", "compose",
           "write_png", "legend_path"]
