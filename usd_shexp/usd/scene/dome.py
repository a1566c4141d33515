"""The stage's DomeLights as distant environments in the stage frame.

Orientation (UsdLux ``DomeLight`` / ``DomeLight_1`` docs): a lat-long texture
follows the OpenEXR convention (:mod:`usd_shexp.envmap.latlong`) in the dome's
*texture frame*, whose top pole is

* ``DomeLight``: the dome's local +Y, always (whatever the stage's upAxis);
* ``DomeLight_1``: per ``poleAxis`` -- ``"Y"``: local +Y; ``"Z"``: local +Z;
  ``"scene"`` (fallback): the stage's ``upAxis``.  A +Z pole is the rotation
  of +90 degrees about X that takes +Y to +Z and +Z (latitude 0, longitude 0)
  to -Y, as the schema prescribes.  This rotation applies to the dome only.

then the light's local-to-world transform (linear part ``A``) applies.  So a
world direction ``w`` reads the texture at ``normalize(R_pole^T A^-1 w)``.

Radiance = texture (converted from its colour space to ``lin_rec709_scene``
with OpenColorIO) times ``intensity * 2^exposure * color`` (times the
blackbody tint when ``enableColorTemperature``); ``normalize`` is ignored for
domes (UsdLux).  A dome with no texture is a constant environment of that
emission.  Several domes add.  Texture colour space: the ``colorSpace``
metadata of ``inputs:texture:file`` if authored, else an authored
``inputs:texture:sourceColorSpace`` (``sRGB``/``raw``), else by file type:
float data (EXR, HDR) is linear, 8/16-bit integer data is sRGB.  The texture
is read through OpenUSD's asset resolution (:mod:`usd_shexp.usd.assets`), so
a texture inside a USDZ package or behind a studio resolver reads as a file does.  A lat-long
texture that is not twice as wide as tall (McUsd's 128 x 128 PNG) is mapped
by its ``(u, v)`` as renderers do, with one warning
(:func:`usd_shexp.envmap.latlong.stretch_latlong`).
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom, UsdLux

from usd_shexp.envmap import latlong
from usd_shexp.envmap.environment import Environment, EnvironmentInputError
from usd_shexp.capture.scene import DomeLight, SceneInputError, light_emission

#: rotation taking the texture frame (pole +Y) to a +Z pole: +Y -> +Z, +Z -> -Y, +X -> +X
POLE_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def prim_emission(prim: Usd.Prim, time) -> np.ndarray:
    """UsdLux emission ``(3,)`` of a light prim: intensity, exposure, color, colour temperature."""
    light = UsdLux.LightAPI(prim)
    tint = (1.0, 1.0, 1.0)
    if light.GetEnableColorTemperatureAttr().Get(time):
        tint = tuple(UsdLux.BlackbodyTemperatureAsRgb(float(light.GetColorTemperatureAttr().Get(time))))
    color = light.GetColorAttr().Get(time)
    return light_emission(
        light.GetIntensityAttr().Get(time), light.GetExposureAttr().Get(time), tuple(color) if color else (1, 1, 1), tint
    )


def _pole_rotation(prim: Usd.Prim, stage: Usd.Stage) -> np.ndarray:
    if not prim.IsA(UsdLux.DomeLight_1):
        return np.eye(3)
    axis = UsdLux.DomeLight_1(prim).GetPoleAxisAttr().Get() or "scene"
    if axis == "scene":
        axis = UsdGeom.GetStageUpAxis(stage)
    return POLE_Z if axis == "Z" else np.eye(3)


def _is_dome(prim: Usd.Prim) -> bool:
    return prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1)


def _texture(prim: Usd.Prim, time) -> Environment | None:
    attr = prim.GetAttribute("inputs:texture:file")
    value = attr.Get(time) if attr else None
    if value is None or not value.path:
        return None
    where = f"{prim.GetPath()}: inputs:texture:file @{value.path}@"
    path = value.resolvedPath
    if not path:
        raise SceneInputError(f"{where}: texture file not found (the asset path does not resolve)")
    fmt = prim.GetAttribute("inputs:texture:format").Get(time) or "automatic"
    if fmt not in ("automatic", "latlong"):
        raise SceneInputError(f"{where}: inputs:texture:format {fmt!r} is not supported (use a latlong texture)")
    space = str(attr.GetColorSpace()) if attr.HasColorSpace() else None
    if not space:
        src = prim.GetAttribute("inputs:texture:sourceColorSpace")
        token = src.Get(time) if src and src.HasAuthoredValue() else None
        space = token if token in ("sRGB", "raw") else None
    try:  # a file, or an asset behind the resolver (a USDZ package's): usd_shexp.usd.assets
        return Environment.load(path, color_space=space or "auto", layout="latlong" if fmt == "latlong" else None,
                                stretch=True)
    except (EnvironmentInputError, SceneInputError, ValueError) as exc:
        raise SceneInputError(f"{where}: {exc}") from None


def dome_lights(stage: Usd.Stage, time=Usd.TimeCode.Default(), xform_cache: UsdGeom.XformCache | None = None) -> list[DomeLight]:
    """Every visible, active DomeLight / DomeLight_1 of ``stage`` as a :class:`~usd_shexp.capture.scene.DomeLight`.

    Raises :class:`~usd_shexp.capture.scene.SceneInputError` naming the prim and file
    for a texture that is missing, unreadable or of an unsupported format.
    """
    cache = xform_cache or UsdGeom.XformCache(time)
    out = []
    it = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
    for prim in it:
        img = UsdGeom.Imageable(prim)
        if img and img.ComputeVisibility(time) == UsdGeom.Tokens.invisible:
            it.PruneChildren()
            continue
        if not _is_dome(prim):
            continue
        env = _texture(prim, time)
        if env is None:
            env = Environment.from_latlong(np.ones((4, 8, 3), np.float32), source=f"{prim.GetPath()} (no texture)")
        m = np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64)  # row-vector convention
        a = m[:3, :3].T  # column convention: w = a @ d_local
        if abs(np.linalg.det(a)) < 1e-12:
            raise SceneInputError(f"{prim.GetPath()}: the dome light's transform is singular")
        world_to_texture = _pole_rotation(prim, stage).T @ np.linalg.inv(a)
        out.append(DomeLight(str(prim.GetPath()), env, world_to_texture, prim_emission(prim, time)))
    return out


def dome_environment(stage: Usd.Stage, time=Usd.TimeCode.Default(), height: int | None = None) -> Environment | None:
    """The sum of the stage's DomeLights as one lat-long :class:`Environment` in the stage frame.

    None when the stage has no (visible) DomeLight.  A single dome whose
    texture frame is the stage frame is returned at its own resolution,
    scaled; otherwise every dome is resampled (bilinear, at 2 x 2 sub-texel
    directions) onto a ``height x 2 height`` grid, ``height`` defaulting to the
    tallest texture (or 8 when all domes are constant).
    """
    domes = dome_lights(stage, time)
    if not domes:
        return None
    if len(domes) == 1 and np.allclose(domes[0].world_to_texture, np.eye(3)) and domes[0].environment.layout == "latlong":
        d = domes[0]
        if height is None or height == d.environment.data.shape[0]:
            return Environment.from_latlong(d.environment.data * d.scale.astype(np.float32), source=d.path)
    if height is None:
        height = max(
            (d.environment.data.shape[0] if d.environment.layout == "latlong" else 2 * d.environment.data.shape[1])
            for d in domes
        )
        height = max(8, height)
    k = 2
    dirs = latlong.texel_directions(height * k, 2 * height * k).reshape(-1, 3)
    omega = latlong.texel_solid_angles(height * k, 2 * height * k).reshape(-1)
    rad = sum(d.radiance(dirs) for d in domes)
    wv = (rad * omega[:, None]).reshape(height, k, 2 * height, k, 3).sum((1, 3))
    ws = omega.reshape(height, k, 2 * height, k).sum((1, 3))
    return Environment.from_latlong((wv / ws[..., None]).astype(np.float32), source=", ".join(d.path for d in domes))


__all__ = ["dome_environment", "dome_lights", "prim_emission", "POLE_Z"]
