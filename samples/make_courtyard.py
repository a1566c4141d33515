"""Generate the sample scene ``samples/courtyard/`` (the generated files are committed).

A 12 x 12 m walled courtyard (Y up, metres) with a fountain, two instanced
planters referenced from ``assets/planter.usda``, UsdPreviewSurface materials
(the paving textured through a UsdUVTexture), a DomeLight with a procedural
HDR sky, one SphereLight lantern, three authored probes and one probe volume.

    python samples/make_courtyard.py [OUT_DIR]

Deterministic: running it twice gives the same files (byte for byte, but for the
DateTime header OpenImageIO stamps into sky.exr; its pixels are identical).
"""

from __future__ import annotations

import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))  # run from a checkout without installing

from usd_shexp.plugins import register_plugins  # noqa: E402

register_plugins()

import OpenImageIO as oiio  # noqa: E402
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt  # noqa: E402

from usd_shexp.envmap import latlong  # noqa: E402
from usd_shexp.envmap.environment import Environment  # noqa: E402

SUN_DIRECTION = np.array([0.45, 0.6, 0.66])  # toward the sun, Y up


def make_sky(path: str, height: int = 128) -> None:
    """Procedural sky, ``2H x H`` half-float lat-long: gradient, dim ground, a sun."""
    d = latlong.texel_directions(height, 2 * height)
    up = d[..., 1:2]
    zenith, horizon, ground = np.array([0.35, 0.55, 1.1]), np.array([1.6, 1.5, 1.35]), np.array([0.12, 0.1, 0.08])
    t = np.clip(up, 0.0, 1.0) ** 0.5
    sky = horizon * (1 - t) + zenith * t
    below = np.clip(-up * 8.0, 0.0, 1.0)
    rgb = sky * (1 - below) + ground * below
    sun = SUN_DIRECTION / np.linalg.norm(SUN_DIRECTION)
    angle = np.arccos(np.clip(d @ sun, -1.0, 1.0))[..., None]
    rgb = rgb + np.array([4000.0, 3600.0, 3000.0]) * np.exp(-((angle / 0.035) ** 2))
    Environment.from_latlong(rgb.astype(np.float32)).save(path)


def make_paving_texture(path: str, size: int = 64) -> None:
    """An 8 x 8 checker of warm stone tones, sRGB PNG."""
    y, x = np.mgrid[0:size, 0:size]
    check = ((x // (size // 8)) + (y // (size // 8))) % 2
    light, dark = np.array([0.78, 0.72, 0.62]), np.array([0.55, 0.5, 0.44])
    img = np.where(check[..., None] == 1, light, dark).astype(np.float32)
    buf = oiio.ImageBuf(img)
    if not buf.write(path, oiio.UINT8):
        raise OSError(f"{path}: {oiio.geterror()}")


def box_mesh(stage, path: str, lo, hi, material=None) -> UsdGeom.Mesh:
    """An axis-aligned box ``[lo, hi]`` as a quad Mesh with outward normals (CCW)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    pts = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0), (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    faces = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 4, 7, 3), (1, 2, 6, 5), (0, 1, 5, 4), (3, 7, 6, 2)]
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in pts]))
    mesh.CreateFaceVertexCountsAttr([4] * 6)
    mesh.CreateFaceVertexIndicesAttr([i for f in faces for i in f])
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo), Gf.Vec3f(*hi)]))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    if material is not None:
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    return mesh


def preview_material(stage, path: str, diffuse=(0.5, 0.5, 0.5), texture: str | None = None, emissive=None):
    """A UsdPreviewSurface material; ``texture`` drives diffuseColor through st."""
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.8)
    if emissive is not None:
        shader.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emissive))
    diffuse_in = shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if texture is None:
        diffuse_in.Set(Gf.Vec3f(*diffuse))
    else:
        reader = UsdShade.Shader.Define(stage, f"{path}/StReader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        tex = UsdShade.Shader.Define(stage, f"{path}/Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture)
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        diffuse_in.ConnectToSource(tex.ConnectableAPI(), "rgb")
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


def make_planter(path: str) -> None:
    """The planter asset: a stone box with a green bush on top (1 m footprint)."""
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Planter")
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.Scope.Define(stage, "/Planter/Materials")
    stone = preview_material(stage, "/Planter/Materials/Stone", diffuse=(0.6, 0.58, 0.55))
    leaf = preview_material(stage, "/Planter/Materials/Leaf", diffuse=(0.12, 0.35, 0.08))
    box_mesh(stage, "/Planter/Box", (-0.5, 0.0, -0.5), (0.5, 0.6, 0.5), stone)
    bush = UsdGeom.Sphere.Define(stage, "/Planter/Bush")
    bush.CreateRadiusAttr(0.45)
    bush.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.0, 0.0))
    UsdShade.MaterialBindingAPI.Apply(bush.GetPrim()).Bind(leaf)
    stage.GetRootLayer().Save()


def make_courtyard(out_dir: str) -> str:
    """Write the courtyard and its assets into ``out_dir``; return the stage path."""
    os.makedirs(os.path.join(out_dir, "textures"), exist_ok=True)
    os.makedirs(os.path.join(out_dir, "assets"), exist_ok=True)
    make_sky(os.path.join(out_dir, "textures", "sky.exr"))
    make_paving_texture(os.path.join(out_dir, "textures", "paving.png"))
    make_planter(os.path.join(out_dir, "assets", "planter.usda"))

    path = os.path.join(out_dir, "courtyard.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    for scope in ("Materials", "Geometry", "Lights", "Probes"):
        UsdGeom.Scope.Define(stage, f"/World/{scope}")

    paving = preview_material(stage, "/World/Materials/Paving", texture="./textures/paving.png")
    plaster = preview_material(stage, "/World/Materials/Plaster", diffuse=(0.75, 0.5, 0.35))
    stone = preview_material(stage, "/World/Materials/Stone", diffuse=(0.6, 0.6, 0.62))

    ground = UsdGeom.Mesh.Define(stage, "/World/Geometry/Ground")
    s = 6.0
    ground.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(-s, 0, -s), Gf.Vec3f(-s, 0, s), Gf.Vec3f(s, 0, s), Gf.Vec3f(s, 0, -s)]))
    ground.CreateFaceVertexCountsAttr([4])
    ground.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    ground.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-s, 0, -s), Gf.Vec3f(s, 0, s)]))
    ground.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    st = UsdGeom.PrimvarsAPI(ground).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    st.Set(Vt.Vec2fArray([Gf.Vec2f(0, 0), Gf.Vec2f(0, 3), Gf.Vec2f(3, 3), Gf.Vec2f(3, 0)]))
    UsdShade.MaterialBindingAPI.Apply(ground.GetPrim()).Bind(paving)

    walls = [((-s, 0, -s - 0.3), (s, 3, -s)), ((-s, 0, s), (s, 3, s + 0.3)),
             ((-s - 0.3, 0, -s), (-s, 3, s)), ((s, 0, -s), (s + 0.3, 2, s))]  # the east wall is lower
    for i, (lo, hi) in enumerate(walls):
        box_mesh(stage, f"/World/Geometry/Wall{i}", lo, hi, plaster)
    fountain = UsdGeom.Cylinder.Define(stage, "/World/Geometry/Fountain")
    fountain.CreateRadiusAttr(1.0)
    fountain.CreateHeightAttr(0.6)
    fountain.CreateAxisAttr(UsdGeom.Tokens.y)
    fountain.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.3, 0.0))
    UsdShade.MaterialBindingAPI.Apply(fountain.GetPrim()).Bind(stone)
    for name, (x, z) in {"PlanterNW": (-4.5, -4.5), "PlanterSE": (4.5, 4.5)}.items():
        planter = UsdGeom.Xform.Define(stage, f"/World/Geometry/{name}")
        planter.GetPrim().GetReferences().AddReference("./assets/planter.usda")
        planter.GetPrim().SetInstanceable(True)
        planter.AddTranslateOp().Set(Gf.Vec3d(x, 0.0, z))

    dome = UsdLux.DomeLight.Define(stage, "/World/Lights/Sky")
    dome.CreateTextureFileAttr("./textures/sky.exr")
    dome.CreateIntensityAttr(1.0)
    lantern = UsdLux.SphereLight.Define(stage, "/World/Lights/Lantern")
    lantern.CreateRadiusAttr(0.1)
    lantern.CreateIntensityAttr(300.0)
    lantern.CreateColorAttr(Gf.Vec3f(1.0, 0.8, 0.55))
    lantern.AddTranslateOp().Set(Gf.Vec3d(-4.0, 2.4, 3.5))

    for name, pos in {"Centre": (0.0, 1.5, 0.0), "NearWall": (-4.8, 1.2, 2.0), "Corner": (4.0, 1.0, -4.0)}.items():
        probe = UsdGeom.Xform.Define(stage, f"/World/Probes/{name}")
        probe.AddTranslateOp().Set(Gf.Vec3d(*pos))
        probe.GetPrim().ApplyAPI("ShExpLightProbeAPI")

    volume = UsdGeom.Cube.Define(stage, "/World/ProbeVolume")
    volume.CreateSizeAttr(1.0)
    volume.CreatePurposeAttr(UsdGeom.Tokens.guide)  # a region, not geometry: no capture sees it
    volume.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.5, 0.0))
    volume.AddScaleOp().Set(Gf.Vec3f(8.0, 2.0, 8.0))
    prim = volume.GetPrim()
    prim.ApplyAPI("ShExpProbeVolumeAPI")
    prim.GetAttribute("shexp:volume:spacing").Set(Gf.Vec3f(4.0, 2.0, 4.0))
    prim.GetAttribute("shexp:volume:clearance").Set(0.3)
    prim.GetAttribute("shexp:volume:maxProbes").Set(64)

    # a lighter's view from the low east wall at eye height, over the fountain (usd-shexp render,
    # validate --report's frames)
    camera = UsdGeom.Camera.Define(stage, "/World/Cameras/Main")
    camera.CreateFocalLengthAttr(18.0)
    camera.CreateHorizontalApertureAttr(36.0)
    camera.CreateVerticalApertureAttr(20.25)
    camera.CreateClippingRangeAttr(Gf.Vec2f(0.05, 100.0))
    look = Gf.Matrix4d().SetLookAt(Gf.Vec3d(5.4, 2.0, 0.8), Gf.Vec3d(-2.0, 0.6, -0.8), Gf.Vec3d(0.0, 1.0, 0.0))
    camera.AddTransformOp().Set(look.GetInverse())
    stage.GetRootLayer().Save()
    return path


if __name__ == "__main__":
    print(make_courtyard(sys.argv[1] if len(sys.argv) > 1 else os.path.join(HERE, "courtyard")))
