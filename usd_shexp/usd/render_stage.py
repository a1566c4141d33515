"""``usd-shexp render``'s USD side: a stage's camera, scene, materials and probes as one frame (docs/render.md).

:func:`render_stage` opens the stage, finds the camera, exports the baked
probes to a temporary engine bundle with :func:`usd_shexp.usd.export_stage.export_stage`
(the frame reads the exported buffer and decoder, as an engine would),
reads the scene as the bake did (:func:`usd_shexp.usd.scene.scene_reader.read_scene`,
the bake's ``--separate-lights`` from the layer record), the materials'
specular inputs (:func:`usd_shexp.usd.scene.material_reader.specular_inputs`)
and each record's capture, and hands everything to
:func:`usd_shexp.render.frame.render_frame`.

The camera (:func:`stage_camera`): ``--camera PRIM``, else the layer's
``customLayerData["cameraSettings"]["boundCamera"]``, else the first
UsdGeomCamera in traversal order, else the framing default
(:func:`usd_shexp.render.camera.framing_camera` over the scene's bounds).
Its ``Gf.Camera`` frustum is conformed to the frame's aspect
(as ``CameraUtil.Fit`` does: the window grows along one axis) and gives the view and projection matrices.

The reference captures use the bake's ``bounces`` and ``seed`` (layer
record ``customLayerData["usdShExp"]["settings"]``) and
:class:`usd_shexp.render.reference_pixels.ReferenceSettings`' face and
supersampling.  Every input problem is a :class:`RenderError` with one line.
"""

from __future__ import annotations

import os
import tempfile
import time as _time
import warnings
from dataclasses import replace

import numpy as np
from pxr import Gf, Usd, UsdGeom

from usd_shexp.capture.raycast import CaptureRenderer
from usd_shexp.qa.report_html import ReportImage
from usd_shexp.capture.scene import SceneInputError
from usd_shexp.render.camera import Camera, framing_camera
from usd_shexp.render.frame import FrameInputs, RenderInputError, render_frame, write_result
from usd_shexp.render.gl import GLUnavailable, create_context
from usd_shexp.render.materials import material_table
from usd_shexp.render.reference_pixels import ReferenceSettings
from usd_shexp.render.shading import Bundle
from usd_shexp.usd.bake.separate import separate_scene
from usd_shexp.usd.export_stage import ExportError, export_stage
from usd_shexp.usd.inspect import load_capture
from usd_shexp.usd.scene.material_reader import specular_inputs
from usd_shexp.usd.scene.scene_reader import read_scene
from usd_shexp.usd.stage_io import open_stage


class RenderError(ValueError):
    """The stage cannot be rendered; the message is one line naming the stage, prim or file."""


def _one_line(text) -> str:
    return " ".join(str(text).split())


def bake_settings(stage) -> dict:
    """The bake's settings (``customLayerData["usdShExp"]["settings"]`` of the first layer that has them); {} if none."""
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        record = dict(layer.customLayerData).get("usdShExp") or {}
        if record.get("settings"):
            return dict(record["settings"])
    return {}


def _camera_prim(stage, where: str, path: str | None):
    if path:
        prim = stage.GetPrimAtPath(path) if path.startswith("/") else None
        if not prim:
            raise RenderError(f"{where}: --camera {path}: no such prim")
        if not prim.IsA(UsdGeom.Camera):
            raise RenderError(f"{where}: --camera {path} is a {prim.GetTypeName() or 'typeless prim'}, not a "
                              "UsdGeomCamera")
        return prim
    bound = (dict(stage.GetRootLayer().customLayerData).get("cameraSettings") or {}).get("boundCamera")
    prim = stage.GetPrimAtPath(bound) if isinstance(bound, str) and bound.startswith("/") else None
    if prim and prim.IsA(UsdGeom.Camera):
        return prim
    return next((p for p in stage.Traverse() if p.IsA(UsdGeom.Camera)), None)


def _fit_window(window, aspect: float):
    """The smallest window of ``aspect`` (width / height) around ``window``, same centre (CameraUtil's ``Fit``)."""
    lo, hi = np.array(window.GetMin()), np.array(window.GetMax())
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    if half[0] / half[1] > aspect:
        half[1] = half[0] / aspect
    else:
        half[0] = half[1] * aspect
    return Gf.Range2d(Gf.Vec2d(*(centre - half)), Gf.Vec2d(*(centre + half)))


def stage_camera(stage, where: str, path: str | None, size: tuple[int, int], time, bounds) -> Camera:
    """The frame's camera (module doc); ``bounds`` ``(lo, hi)`` of the scene for the framing default."""
    prim = _camera_prim(stage, where, path)
    if prim is None:
        return framing_camera(*bounds, size, str(UsdGeom.GetStageUpAxis(stage)))
    gf = UsdGeom.Camera(prim).GetCamera(time)
    if gf.projection != gf.Perspective:
        raise RenderError(f"{where}: camera {prim.GetPath()} is orthographic; render draws perspective cameras")
    frustum = gf.frustum
    frustum.SetWindow(_fit_window(frustum.GetWindow(), size[0] / size[1]))
    view = np.array(frustum.ComputeViewMatrix(), np.float64).T
    projection = np.array(frustum.ComputeProjectionMatrix(), np.float64).T
    return Camera(view, projection, (int(size[0]), int(size[1])), str(prim.GetPath()))


def render_stage(stage_path: str, output: str | None, camera: str | None = None, size=(1280, 720),
                 reference_samples: int = 4096, dtype: str = "float16", reference: ReferenceSettings | None = None,
                 repeats: int = 3, time=Usd.TimeCode.Default()):
    """Render the baked stage at ``stage_path`` from ``camera`` into the folder ``output`` (None: nothing written);
    returns the :class:`usd_shexp.render.frame.FrameResult`.  Raises :class:`RenderError` for bad input."""
    size = (int(size[0]), int(size[1]))
    if min(size) < 1 or reference_samples < 1:
        raise RenderError(f"--size must be positive and --reference-samples >= 1, got {size} and {reference_samples}")
    t0 = _time.perf_counter()
    try:
        ctx = create_context()
    except GLUnavailable as exc:
        raise RenderError(str(exc)) from None
    try:
        return _render(ctx, stage_path, output, camera, size, reference_samples, dtype, reference, repeats, time, t0)
    finally:
        ctx.release()


def _render(ctx, stage_path, output, camera, size, reference_samples, dtype, reference, repeats, time, t0):
    stage = open_stage(stage_path, RenderError)
    timings = {}
    with tempfile.TemporaryDirectory(prefix="usd-shexp-render-") as tmp:
        t = _time.perf_counter()
        try:
            export_stage(stage_path, os.path.join(tmp, "bundle"), dtype=dtype, time=time)
        except ExportError as exc:
            raise RenderError(_one_line(exc)) from None
        timings["export_s"] = _time.perf_counter() - t
        t = _time.perf_counter()
        settings = bake_settings(stage)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                scene = read_scene(stage, time)
            except SceneInputError as exc:
                raise RenderError(f"{stage_path}: {_one_line(exc)}") from None
        if scene.triangle_count == 0:
            raise RenderError(f"{stage_path}: the stage has no geometry to render")
        separate_scene(scene, str(settings.get("separate_lights", "none")))
        renderer = CaptureRenderer(scene, seed=int(settings.get("seed", 0)))
        cam = stage_camera(stage, stage_path, camera, size, time, scene.bounds())
        try:
            bundle = Bundle(os.path.join(tmp, "bundle"))
        except ValueError as exc:  # more volumes than a frame blends
            raise RenderError(f"{stage_path}: {exc}") from None
        records = bundle.manifest["records"]
        captures = []
        for r in records:
            try:
                env = load_capture(stage.GetPrimAtPath(r["prim"]), time)
            except ValueError as exc:
                raise RenderError(f"{stage_path}: {_one_line(exc)}") from None
            if env is None:
                raise RenderError(f"{stage_path}: <{r['prim']}> has no shexp:capture; split-sum is prefiltered from "
                                  "the probes' captures: re-bake the stage")
            captures.append(env)
        specular = specular_inputs(stage, [m.name for m in scene.materials], time)
        ref = reference or ReferenceSettings()
        ref = replace(ref, bounces=int(settings.get("bounces", ref.bounces)), seed=int(settings.get("seed", ref.seed)))
        timings["stage_s"] = _time.perf_counter() - t
        inputs = FrameInputs(scene, renderer, cam, os.path.join(tmp, "bundle"), captures,
                             [m.name for m in scene.materials], material_table(specular, bundle.alpha_range),
                             int(reference_samples), ref, int(repeats),
                             describe={"stage": os.path.abspath(stage_path), "records": len(records),
                                       "triangles": int(scene.triangle_count)})
        try:
            result = render_frame(ctx, inputs)
        except RenderInputError as exc:
            raise RenderError(f"{stage_path}: {exc}") from None
        except GLUnavailable as exc:  # e.g. a cube-map array larger than the GL implementation allows
            raise RenderError(f"{stage_path}: {exc}") from None
        result.timings = {**timings, **result.timings}
        result.timings["total_s"] = _time.perf_counter() - t0
        if output is not None:
            try:
                write_result(result, inputs, bundle, output)
            except RenderInputError as exc:
                raise RenderError(str(exc)) from None
    return result


#: The pictures of one camera in ``validate --report``'s "Frames" section, and their captions.
REPORT_PICTURES = (("she", "SHE"), ("splitsum", "split-sum"), ("reference", "reference (sampled pixels)"),
                   ("error_she", "SHE error"), ("error_splitsum", "split-sum error"))


def stage_cameras(stage_path: str, limit: int) -> list[str | None]:
    """Paths of the stage's UsdGeomCameras in traversal order, at most ``limit``; ``[None]`` (the framing
    default) when it has none."""
    stage = open_stage(stage_path, RenderError)
    paths = [str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdGeom.Camera)]
    return paths[:max(int(limit), 0)] or ([None] if limit > 0 else [])


def report_frames(stage_path: str, folder: str, cameras: int = 2, size=(480, 270),
                  reference_samples: int = 1024) -> tuple[list[ReportImage], list[dict]]:
    """The frames of up to ``cameras`` of the stage's cameras (:func:`stage_cameras`) for the validate report:
    each rendered as :func:`render_stage` does, into ``folder/<n>/``, at ``size`` with ``reference_samples``
    reference pixels.  Returns the pictures (:data:`REPORT_PICTURES` per camera, captions with the frame's
    relative MSE) and per camera ``{"camera", "statistics", "timings"}``.  Raises :class:`RenderError`
    (no GL context, an unrenderable camera)."""
    images, summaries = [], []
    for i, camera in enumerate(stage_cameras(stage_path, cameras)):
        out = os.path.join(folder, f"{i:02d}")
        result = render_stage(stage_path, out, camera=camera, size=size, reference_samples=reference_samples,
                              repeats=1)
        name = camera or "framing default"
        stats = result.statistics
        she, ss = stats.get("she"), stats.get("splitsum")
        mse = (f"relative MSE over {stats.get('pixels', 0)} sampled pixels: SHE {she:.3g}, split-sum {ss:.3g}"
               if she is not None and ss is not None else "no sampled pixels")
        for stem, label in REPORT_PICTURES:
            path = os.path.join(out, f"{stem}.png")
            if os.path.isfile(path):
                images.append(ReportImage(path, f"{name}: {label}" + (f" ({mse})" if stem == "she" else "")))
        summaries.append({"camera": name, "statistics": stats, "timings": result.timings})
    return images, summaries


__all__ = ["RenderError", "ReferenceSettings", "render_stage", "stage_camera", "bake_settings", "stage_cameras",
           "report_frames"]
