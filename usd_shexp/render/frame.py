"""One frame, all passes: :func:`render_frame` (pxr-free; docs/render.md).

1. the G-buffer (:mod:`usd_shexp.render.raster`); a camera that sees no
   geometry is a :class:`RenderInputError`;
2. SHE over it from the exported bundle (:mod:`usd_shexp.render.shading`);
3. split-sum from chains prefiltered from the records' captures
   (:mod:`usd_shexp.render.cube_chains`), same blend, linear;
4. the reference at the sampled pixels (:mod:`usd_shexp.render.reference_pixels`);
5. statistics (:mod:`usd_shexp.render.statistics`) and pictures
   (:mod:`usd_shexp.render.images`), written with ``render.json`` and
   ``samples.npz`` into the output folder at once
   (:func:`usd_shexp.export.staged_folder.staged_folder`, ``render.json`` last).

``timings`` (seconds): every part's wall time; the shading passes are
drawn ``repeats`` times and their medians reported (``she_pass_s``,
``splitsum_pass_s``).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

from usd_shexp.export.staged_folder import staged_folder
from usd_shexp.render import images
from usd_shexp.render.cube_chains import FACE, SAMPLES, prefiltered_chains
from usd_shexp.render.gl import CubeArray
from usd_shexp.render.raster import rasterise
from usd_shexp.render.reference_pixels import ReferenceSettings, capture_points, reference_values, sample_pixels
from usd_shexp.render.shading import Bundle, Shading
from usd_shexp.render.statistics import AT_PROBE, frame_statistics, nearest_probe

#: Files of a render's output folder (besides the pictures), the manifest last.
STATISTICS_NAME, SAMPLES_NAME = "render.json", "samples.npz"
FRAMES = ("she", "splitsum", "reference", "error_she", "error_splitsum")


class RenderInputError(ValueError):
    """The frame cannot be rendered as asked (one line naming the camera, stage or file)."""


@dataclass
class FrameInputs:
    """What a frame needs: the ``scene`` and its ``renderer`` (the bake's ray caster), the ``camera``, the export
    ``bundle`` folder, each record's ``captures`` (Environment, bundle record order), the scene materials'
    ``names`` and ``specular`` table (:func:`usd_shexp.render.materials.material_table`)."""

    scene: object
    renderer: object
    camera: object
    bundle: str
    captures: list
    names: list[str]
    specular: np.ndarray
    reference_samples: int = 4096
    reference: ReferenceSettings = field(default_factory=ReferenceSettings)
    repeats: int = 3
    describe: dict = field(default_factory=dict)


@dataclass
class FrameResult:
    """The frame: ``she``, ``splitsum`` ``(H, W, 3)``; ``covered`` ``(H, W)``; the sampled pixels ``pixels``
    ``(N, 2)`` (row, column) and per-pixel ``samples`` arrays; ``statistics``; ``timings``; ``files`` written."""

    she: np.ndarray
    splitsum: np.ndarray
    covered: np.ndarray
    pixels: np.ndarray
    samples: dict
    statistics: dict
    timings: dict
    files: list[str] = field(default_factory=list)
    output: str | None = None

    def summary(self) -> dict:
        return {"output": self.output, "files": self.files, "statistics": self.statistics, "timings": self.timings}


def _median(values) -> float:
    return float(np.median(values))


def render_frame(ctx, inputs: FrameInputs) -> FrameResult:
    """Render ``inputs`` (module doc) on the moderngl context ``ctx`` (:func:`write_result` writes it)."""
    t = {}
    start = time.perf_counter()
    camera = inputs.camera
    gbuffer = rasterise(ctx, inputs.scene, camera)
    t["raster_s"] = time.perf_counter() - start
    covered = gbuffer.covered
    if not covered.any():
        gbuffer.release()
        raise RenderInputError(f"camera {camera.name} sees no geometry: no triangle of the stage covers any pixel "
                               "of its frame")
    bundle = Bundle(inputs.bundle)
    shading = Shading(ctx, bundle, inputs.specular)
    try:
        she, seconds = shading.she(gbuffer, camera, inputs.repeats)
        t["she_pass_s"], t["she_pass_runs_s"] = _median(seconds), seconds
        alphas = np.unique(inputs.specular[np.unique(gbuffer.material[covered]), 3])
        levels, count, t["splitsum_prefilter_s"] = prefiltered_chains(inputs.captures, alphas)
        chains = CubeArray(levels)
        ss, seconds = shading.splitsum(gbuffer, camera, chains, count, inputs.repeats)
        chains.release()
        t["splitsum_pass_s"], t["splitsum_pass_runs_s"] = _median(seconds), seconds
    finally:
        shading.release()
        gbuffer.release()
    pixels = sample_pixels(covered, inputs.reference_samples)
    rows, cols = pixels[:, 0], pixels[:, 1]
    position = gbuffer.position[rows, cols, :3].astype(np.float64)
    normal = gbuffer.normal[rows, cols, :3].astype(np.float64)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    view = camera.position - position
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    material = gbuffer.material[rows, cols]
    f0, alpha = inputs.specular[material, :3].astype(np.float64), inputs.specular[material, 3].astype(np.float64)
    ref, seconds = reference_values(inputs.renderer, position, normal, view, alpha, f0, inputs.reference)
    t.update({f"reference_{k}": v for k, v in seconds.items()})
    radii = np.array([r["influenceRadius"] for r in bundle.manifest["records"]])
    record, distance, relative = nearest_probe(position, bundle.positions, radii)
    samples = {"pixel": pixels, "position": position, "normal": normal, "view": view, "material": material,
               "alpha": alpha, "f0": f0, "capture_point": capture_points(inputs.renderer, position, normal),
               "she": she[rows, cols].astype(np.float64), "splitsum": ss[rows, cols].astype(np.float64),
               "reference": ref, "nearest_record": record, "probe_distance": distance, "relative_distance": relative}
    stats = frame_statistics(samples["she"], samples["splitsum"], ref, [inputs.names[m] for m in material], relative)
    stats["reference_pixels"] = int(len(pixels))
    stats["covered_pixels"] = int(covered.sum())
    return FrameResult(she, ss, covered, pixels, samples, stats, t)


def _frames(result: FrameResult) -> dict:
    rows, cols = result.pixels[:, 0], result.pixels[:, 1]
    h, w = result.covered.shape
    sampled = np.zeros((h, w), bool)
    sampled[rows, cols] = True

    def sparse(values):
        image = np.zeros((h, w, 3), np.float32)
        image[rows, cols] = values
        return image

    ref = result.samples["reference"]
    return {"she": (result.she, result.covered), "splitsum": (result.splitsum, result.covered),
            "reference": (sparse(ref), sampled),
            "error_she": (sparse(np.abs(result.samples["she"] - ref)), sampled),
            "error_splitsum": (sparse(np.abs(result.samples["splitsum"] - ref)), sampled)}


def write_result(result: FrameResult, inputs: FrameInputs, bundle: Bundle, output: str) -> None:
    """Write the frame's pictures, ``samples.npz`` and ``render.json`` into the folder ``output`` at once
    (``timings["write_s"]``: the pictures' and samples' time); :class:`RenderInputError` when it cannot be written."""
    start = time.perf_counter()
    frames = _frames(result)
    scale = images.exposure(frames["reference"], frames["she"])
    try:
        with staged_folder(output, order=(SAMPLES_NAME, STATISTICS_NAME)) as tmp:
            files = images.write_frames(tmp, frames, result.covered, scale)
            np.savez_compressed(os.path.join(tmp, SAMPLES_NAME), **result.samples)
            files += [SAMPLES_NAME, STATISTICS_NAME]
            result.timings["write_s"] = time.perf_counter() - start
            if "total_s" in result.timings:
                result.timings["total_s"] += result.timings["write_s"]
            result.files, result.output = sorted(files), os.path.abspath(output)
            record = {**result.summary(), "camera": inputs.camera.name, "size": list(inputs.camera.size),
                      "exposure": scale, "colorSpace": bundle.manifest["colorSpace"],
                      "settings": {"reference_samples": inputs.reference_samples,
                                   "reference": dict(inputs.reference.__dict__), "at_probe_fraction": AT_PROBE,
                                   "splitsum_face": FACE, "splitsum_samples": SAMPLES, "repeats": inputs.repeats,
                                   "dtype": bundle.manifest["scalarType"]},
                      **inputs.describe}
            with open(os.path.join(tmp, STATISTICS_NAME), "w", encoding="utf-8") as fh:
                json.dump(record, fh, indent=1)
                fh.write("\n")
    except OSError as exc:
        raise RenderInputError(" ".join(str(exc).split())) from None


__all__ = ["FrameInputs", "FrameResult", "RenderInputError", "render_frame", "write_result", "FRAMES"]
