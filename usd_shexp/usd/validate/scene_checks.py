"""usd-shexp's checks of where probes sit and what they read: prim types, positions, files, volumes, domes.

Plain functions ``check(prim) -> list[Finding]`` (stage-wide ones
``check(stage, prims=None)``), catalogued and registered with
``UsdValidation`` by :mod:`usd_shexp.usd.validators`:

* :func:`check_api_target`, :func:`check_position`: a probe is an Xformable
  whose world-space position is finite;
* :func:`check_assets`: ``shexp:capture`` / ``shexp:legacySplitSum``
  resolve, and an authored capture reads as an image (header and every
  pixel, through OpenImageIO and OpenUSD's asset resolution: a file in a
  USDZ package is read as any other, :mod:`usd_shexp.usd.assets`) and is
  the one the probe was fitted from (:func:`check_capture_digest`: the
  sha256 the bake recorded);
* :func:`check_volume_target`, :func:`check_volume_grid`: a volume is
  Boundable, has bounds, a positive spacing and a grid within its
  ``maxProbes`` and :data:`usd_shexp.usd.probes.GRID_LIMIT` (counted in
  Python integers, exactly as the bake counts it);
* :func:`check_domes` (stage): every DomeLight texture resolves and reads
  (error); a lat-long that is not twice as wide as tall is a warning (the
  bake maps it by its (u, v), as renderers do);
* :func:`check_inside_geometry` (stage, opt-in): the back-face rule of
  :mod:`usd_shexp.capture.placement`.
"""

from __future__ import annotations

import math

import numpy as np
from pxr import Usd, UsdGeom

from usd_shexp.capture.placement import RAYS, THRESHOLD, Placement
from usd_shexp.envmap.image_file import Image, ImageFileError, read_image
from usd_shexp.usd.validate.findings import Finding, finding
from usd_shexp.usd.probe_io import (
    CAPTURE,
    LEGACY_SPLIT_SUM,
    LIGHT_PROBE_API,
    VOLUME_API,
    VOLUME_MAX_PROBES,
    VOLUME_SPACING,
)
from usd_shexp.usd.bake.journal import CAPTURE_DIGEST, file_digest
from usd_shexp.usd.bake.layer import RECORD_KEY
from usd_shexp.usd.probes import grid_failure, probe_prims, world_bounds
from usd_shexp.usd.scene.scene_reader import read_scene

_finding = finding


def check_api_target(prim: Usd.Prim) -> list[Finding]:
    """``ShExpLightProbeAPI`` must sit on an Xformable: the probe is at its origin."""
    if prim.IsA(UsdGeom.Xformable):
        return []
    kind = prim.GetTypeName() or "typeless"
    return [
        _finding(
            "ShExpApiNotXformable", "error", prim, None,
            f"{LIGHT_PROBE_API} is applied to a {kind} prim, which is not Xformable; the probe has no position "
            "(apply it to an Xform)",
        )
    ]


def check_position(prim: Usd.Prim) -> list[Finding]:
    """The probe's world-space position (its local-to-world translation) must be finite."""
    if not prim.IsA(UsdGeom.Xformable):
        return []  # reported by check_api_target
    xf = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    origin = tuple(xf.ExtractTranslation())
    if all(math.isfinite(x) for x in origin):
        return []
    return [_finding("ShExpNonFinitePosition", "error", prim, None,
                     f"the probe's world-space position {origin} is not finite (NaN or inf in its transform or an "
                     "ancestor's); fix the xformOps")]


def _read(path: str) -> tuple[Image | None, str | None]:
    """``(image, None)``, or ``(None, why)`` when OpenImageIO cannot read every pixel of ``path``.

    ``path``: a file or an asset behind the resolver (:mod:`usd_shexp.usd.assets`)."""
    try:
        return read_image(path, channels=3), None
    except ImageFileError as exc:
        text = str(exc)
        return None, text[len(path) + 2:] if text.startswith(f"{path}: ") else text


def _image_problem(path: str) -> str | None:
    """Why OpenImageIO cannot read every pixel of ``path``, or None."""
    return _read(path)[1]


def _asset_finding(prim, attr_name: str, name: str, what: str, damaged: str | None = None) -> list[Finding]:
    attr = prim.GetAttribute(attr_name)
    value = attr.Get() if attr and attr.HasAuthoredValue() else None
    if value is None or not value.path:
        return []
    if not value.resolvedPath:
        return [_finding(name, "error", prim, attr_name,
                         f"{what} @{value.path}@ does not resolve to a file (from {_layer_of(attr)})")]
    problem = _image_problem(value.resolvedPath) if damaged else None
    if problem:
        return [_finding(damaged, "error", prim, attr_name, f"{what} @{value.path}@ ({value.resolvedPath}): {problem}")]
    return []


def _layer_of(attr) -> str:
    for spec in attr.GetPropertyStack():
        if spec.HasDefaultValue() or spec.layer.GetNumTimeSamplesForPath(spec.path):
            return spec.layer.identifier
    return "?"


def check_assets(prim: Usd.Prim) -> list[Finding]:
    """``shexp:capture`` and ``shexp:legacySplitSum``, where authored, must resolve; a capture must read and be
    the one the probe was fitted from (:func:`check_capture_digest`)."""
    capture = _asset_finding(prim, CAPTURE, "ShExpUnresolvableCapture", "capture", "ShExpDamagedCapture")
    return (capture or check_capture_digest(prim)) + _asset_finding(
        prim, LEGACY_SPLIT_SUM, "ShExpUnresolvableSplitSum", "split-sum texture"
    )


def check_capture_digest(prim: Usd.Prim) -> list[Finding]:
    """The capture file's sha256 must be the one the bake recorded for the probe
    (``customData["usdShExp"]["captureSha256"]``); probes baked before it was recorded are not checked."""
    want = (prim.GetCustomDataByKey(RECORD_KEY) or {}).get(CAPTURE_DIGEST)
    attr = prim.GetAttribute(CAPTURE)
    value = attr.Get() if want and attr and attr.HasAuthoredValue() else None
    if value is None or not value.resolvedPath:
        return []
    try:
        found = file_digest(value.resolvedPath)
    except OSError:
        return []  # the read check reports it
    if found == want:
        return []
    return [_finding("ShExpCaptureNotFitted", "error", prim, CAPTURE,
                     f"capture @{value.path}@ ({value.resolvedPath}) is not the capture the probe was fitted from "
                     f"(sha256 {found[:16]}, the bake recorded {want[:16]}); rebake it (bake --incremental "
                     "captures it again)")]


# -- probe-volume checks -----------------------------------------------------------
def check_volume_target(prim: Usd.Prim) -> list[Finding]:
    """``ShExpProbeVolumeAPI`` must sit on a Boundable: its bounds are the volume."""
    if prim.IsA(UsdGeom.Boundable):
        return []
    kind = prim.GetTypeName() or "typeless"
    return [
        _finding(
            "ShExpVolumeNotBoundable", "error", prim, None,
            f"{VOLUME_API} is applied to a {kind} prim, which is not Boundable (apply it to a Cube or another gprim)",
        )
    ]


def _int_value(prim, name):
    attr = prim.GetAttribute(name)
    value = attr.Get() if attr else None
    try:
        return None if value is None or isinstance(value, str) else int(value)
    except (TypeError, ValueError):
        return None


def check_volume_grid(prim: Usd.Prim) -> list[Finding]:
    """Positive spacing, non-empty bounds, and a grid no larger than ``shexp:volume:maxProbes`` (and the hard limit).

    Counts the grid exactly as the bake does (:func:`usd_shexp.usd.probes.grid_failure`).
    """
    attr = prim.GetAttribute(VOLUME_SPACING)
    value = attr.Get() if attr else None
    spacing = np.array((1.0, 1.0, 1.0) if value is None else value, dtype=np.float64).ravel()
    if spacing.shape != (3,) or not np.all(np.isfinite(spacing)) or np.any(spacing <= 0):
        return [
            _finding(
                "ShExpVolumeInvalidSpacing", "error", prim, VOLUME_SPACING,
                f"every component must be a positive number, got {tuple(spacing.tolist())}",
            )
        ]
    if not prim.IsA(UsdGeom.Boundable):
        return []  # reported by check_volume_target
    bounds = world_bounds(prim, Usd.TimeCode.Default())
    if bounds is None:
        return [
            _finding(
                "ShExpVolumeEmptyBounds", "error", prim, None,
                "the volume's world-space bounds are empty (author an extent or geometry with a size)",
            )
        ]
    limit = _int_value(prim, VOLUME_MAX_PROBES)
    problem = grid_failure(bounds[0], bounds[1], spacing, 4096 if limit is None else limit)
    if problem:
        return [_finding("ShExpVolumeTooManyProbes", "error", prim, VOLUME_SPACING, problem[0].upper() + problem[1:])]
    return []


# -- stage-wide --------------------------------------------------------------------
def check_domes(stage: Usd.Stage, prims: list[Usd.Prim] | None = None) -> list[Finding]:
    """Every DomeLight texture must resolve and read; a lat-long that is not 2:1 is a warning."""
    from pxr import UsdLux

    found = []
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if not (prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1)):
            continue
        attr = prim.GetAttribute("inputs:texture:file")
        value = attr.Get() if attr else None
        if value is None or not value.path:
            continue
        name = "inputs:texture:file"
        if not value.resolvedPath:
            found.append(_finding("ShExpDomeTextureUnreadable", "error", prim, name,
                                  f"dome texture @{value.path}@ does not resolve to a file"))
            continue
        image, problem = _read(value.resolvedPath)
        if problem:
            found.append(_finding("ShExpDomeTextureUnreadable", "error", prim, name,
                                  f"dome texture @{value.path}@ ({value.resolvedPath}): {problem}"))
            continue
        fmt = prim.GetAttribute("inputs:texture:format").Get() or "automatic"
        if fmt in ("latlong", "automatic"):
            h, w = image.pixels.shape[:2]
            if w != 2 * h and not (fmt == "automatic" and h == 6 * w):
                found.append(_finding("ShExpDomeNotLatLong", "warning", prim, name,
                                      f"dome texture @{value.path}@ is {w} x {h}, not a 2:1 lat-long; the bake maps it "
                                      "by its (u, v) as renderers do (resample it to 2:1 to be exact)"))
    return found


def check_inside_geometry(stage: Usd.Stage, prims: list[Usd.Prim] | None = None) -> list[Finding]:
    """Probes inside geometry: the back-face rule of :mod:`usd_shexp.capture.placement` (``doubleSided`` honoured).

    Costs one scene read and 96 ray casts per probe; opt-in
    (``usd-shexp validate --geometry``, keyword ``ShExpGeometry``).
    """
    probes = [p for p in (prims if prims is not None else probe_prims(stage)) if p.IsA(UsdGeom.Xformable)]
    if not probes:
        return []
    scene = read_scene(stage)
    if not any(len(m.faces) for m in scene.meshes):
        return []
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    points = np.array([list(cache.GetLocalToWorldTransform(p).ExtractTranslation()) for p in probes])
    finite = np.all(np.isfinite(points), axis=1)
    share = np.zeros(len(points))
    share[finite] = Placement.from_scene(scene).backface_share(points[finite])
    return [
        _finding(
            "ShExpProbeInsideGeometry", "error", prim, None,
            f"the probe at {tuple(round(float(x), 4) for x in point)} is inside geometry: {s:.0%} of {RAYS} rays "
            f"from it first hit a back face (more than {THRESHOLD:.0%}); its capture would see the inside of a "
            "surface (move the probe, or mark open surfaces doubleSided)",
        )
        for prim, point, s in zip(probes, points, share)
        if s > THRESHOLD
    ]


__all__ = ["check_api_target", "check_position", "check_assets", "check_volume_target", "check_volume_grid",
           "check_domes", "check_inside_geometry"]
