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

    +-------------------------------------------------------------+
    | title: probe path, degrees, bytes               (TITLE_H)   |
    | alpha        0.25   0.36   ...                  (HEADER_H)  |
    | dielectric SHE     [tile] [tile] ...            (R + GAP)   |
    |   EV +2.10                                                  |
    | dielectric ref     [tile] [tile] ...   (with a capture)     |
    | dielectric split   [tile] [tile] ...   (with a capture)     |
    | SHE/split MSE      0.47   0.30   ...   (ERROR_H, capture)   |
    | gold ...                                                    |
    +-------------------------------------------------------------+

one block per probe, stacked top to bottom.  Tile ``x, y`` (top-left
pixel) of every tile are listed in :attr:`Preview.tiles` and in the JSON
legend written beside the PNG.  Outside the sphere a tile shows the canvas
colour.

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
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usd_shexp.envmap import capture_cache
from usd_shexp.qa import preview_captures
from usd_shexp.qa import protocol as qa
from usd_shexp.atomic_write import atomic_path
from usd_shexp.envmap.colorspace import WORKING_SPACE, convert

#: Camera name -> index into :func:`usd_shexp.qa.protocol.camera_directions`.
VIEWS = {"+x": 0, "-x": 1, "+y": 2, "-y": 3, "+z": 4, "-z": 5}
METHODS = ("she", "reference", "splitsum")
METHOD_LABELS = {"she": "SHE", "reference": "reference", "splitsum": "split-sum"}
DISPLAY_SPACE = "srgb_rec709_scene"
#: Mean SHE luminance maps to this display-linear value under auto exposure.
AUTO_KEY = 0.18
LUMA = np.array([0.2126, 0.7152, 0.0722])

#: zlib level of the PNG (3: half the time of the default 6 for ~10 % more bytes).
PNG_COMPRESSION = 3

# Layout, pixels.
MARGIN, GAP, LABEL_W = 8, 4, 128
TITLE_H, HEADER_H, ERROR_H, BLOCK_GAP = 22, 16, 16, 12
FONT_SIZE, TITLE_FONT_SIZE = 11, 13
CANVAS = (0.12, 0.12, 0.12)
TEXT = (0.92, 0.92, 0.92)
DIM_TEXT = (0.65, 0.65, 0.65)


def view_samples(resolution: int = 64, view: str = "+z") -> qa.SphereViews:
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
    resolution: int = 64,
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
    images = {}
    errors = None if terms is None else qa.QAResult(alphas, {name: {} for name in methods})
    # SHE's (E0_hat, E1_hat) once per alpha for every material: its evaluate is F0 E0_hat + (1 - F0) E1_hat
    she_terms = [probe.terms(views.n, views.v, a) for a in alphas] if hasattr(probe, "terms") else None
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
        }


def _block_height(render: ProbeRender, resolution: int) -> int:
    rows = len(render.materials) * len(render.methods)
    errs = len(render.materials) if render.errors is not None else 0
    return TITLE_H + HEADER_H + rows * (resolution + GAP) + errs * ERROR_H


class _Canvas:
    """An OpenImageIO float buffer in display values, with text drawing."""

    def __init__(self, width: int, height: int):
        import OpenImageIO as oiio

        self._oiio = oiio
        self.buf = oiio.ImageBuf(oiio.ImageSpec(width, height, 3, oiio.FLOAT))
        oiio.ImageBufAlgo.fill(self.buf, CANVAS)
        self.text_ok = True

    def paste(self, x: int, y: int, display: np.ndarray) -> None:
        h, w = display.shape[:2]
        roi = self._oiio.ROI(x, x + w, y, y + h, 0, 1, 0, 3)
        self.buf.set_pixels(roi, np.ascontiguousarray(display, dtype=np.float32))

    def text(self, x: int, y: int, text: str, size: int = FONT_SIZE, color=TEXT, align: str = "left") -> None:
        """Draw ``text`` with its baseline at ``y``; records failure instead of raising."""
        if not self.text_ok:
            return
        ok = self._oiio.ImageBufAlgo.render_text(self.buf, int(x), int(y), text, size, "", color, alignx=align)
        if not ok:
            self.text_ok = False
            warnings.warn(f"OpenImageIO could not draw text ({self.buf.geterror()}); the PNG has no labels, "
                          "see its JSON legend", stacklevel=3)

    def pixels(self) -> np.ndarray:
        return self.buf.get_pixels(self._oiio.FLOAT)


def compose(renders: list[ProbeRender], exposure: float | None = None) -> Preview:
    """Lay out ``renders`` (same alphas and resolution) as one image; see the module doc."""
    if not renders:
        raise ValueError("nothing to compose: no probe renders")
    alphas, res = renders[0].alphas, renders[0].views.resolution
    if any(r.alphas != alphas or r.views.resolution != res for r in renders):
        raise ValueError("every probe render of one preview must share alphas and resolution")
    width = 2 * MARGIN + LABEL_W + len(alphas) * (res + GAP) - GAP
    height = 2 * MARGIN + sum(_block_height(r, res) for r in renders) + BLOCK_GAP * (len(renders) - 1)
    canvas = _Canvas(width, height)
    col_x = [MARGIN + LABEL_W + i * (res + GAP) for i in range(len(alphas))]
    tiles, probes = [], []
    y = MARGIN
    for index, r in enumerate(renders):
        evs = {m: auto_exposure(r, m) if exposure is None else float(exposure) for m in r.materials}
        info = r.info
        tail = f"/T{info['t_degree']}" if info.get("t_degree", -1) >= 0 else ""
        lights = f" + {len(info['lights'])} light{'s' if len(info['lights']) != 1 else ''}" if info.get("lights") else ""
        title = f"{r.name}   P{info['p_degree']}/Q{info['q_degree']}{tail}{lights}, {info['bytes']} B"
        canvas.text(MARGIN, y + TITLE_H - 7, title, TITLE_FONT_SIZE)
        y += TITLE_H
        canvas.text(MARGIN, y + HEADER_H - 4, "alpha", FONT_SIZE, DIM_TEXT)
        for x, a in zip(col_x, alphas):
            canvas.text(x + res // 2, y + HEADER_H - 4, f"{a:.2f}", FONT_SIZE, DIM_TEXT, align="center")
        y += HEADER_H
        mask = np.zeros((res, res), dtype=bool)
        mask[r.views.pixel[:, 0], r.views.pixel[:, 1]] = True
        for mat in r.materials:
            for method in r.methods:
                canvas.text(MARGIN, y + res // 2, f"{mat} {METHOD_LABELS[method]}")
                canvas.text(MARGIN, y + res // 2 + 13, f"EV {evs[mat]:+.2f}", FONT_SIZE - 1, DIM_TEXT)
                displays = np.where(mask[None, ..., None], tonemap(r.images[(method, mat)], evs[mat]), CANVAS)
                for i, (x, a) in enumerate(zip(col_x, alphas)):
                    canvas.paste(x, y, displays[i])
                    tiles.append({"probe": index, "method": method, "material": mat, "alpha": a,
                                  "x": x, "y": y, "size": res})
                y += res + GAP
            if r.errors is not None:
                rows = [row for row in error_rows(r) if row["material"] == mat]
                label = "SHE/split MSE" if "splitsum" in r.errors.mse else "SHE MSE"
                canvas.text(MARGIN, y + ERROR_H - 5, label, FONT_SIZE, DIM_TEXT)
                for x, row in zip(col_x, rows):
                    value = row["ratio"] if row["ratio"] is not None else row["mse_she"]
                    canvas.text(x + res // 2, y + ERROR_H - 5, f"{value:.2g}", FONT_SIZE, DIM_TEXT, align="center")
                y += ERROR_H
        probes.append({"name": r.name, "exposure": evs, "view": r.view, "methods": r.methods,
                       "materials": {k: list(v) for k, v in r.materials.items()}, "alphas": list(alphas),
                       **info, "errors": error_rows(r)})
        y += BLOCK_GAP
    return Preview(quantize(canvas.pixels()), tiles, probes, canvas.text_ok)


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


__all__ = [
    "VIEWS",
    "ProbeRender",
    "Preview",
    "view_samples",
    "render_probe",
    "error_rows",
    "format_error_table",
    "auto_exposure",
    "tonemap",
    "quantize",
    "compose",
    "write_png",
    "legend_path",
]
