"""Assets read through OpenUSD's asset resolution (issue 25, item 7): USDZ packages bake, validate, preview.

Real packages made with ``UsdUtils.CreateNewUsdzPackage`` and ``Sdf.ZipFileWriter``
from small stages authored here; the loose files are moved away once packaged, so
every texture and capture must come out of the package through ``Ar``.  References:
the pixels written (a float EXR sky read back exactly, an 8-bit PNG against the sRGB
transfer function), and the bake of the loose stage (bit-identical captures and
coefficients).
"""

from __future__ import annotations

import json
import os
import tempfile

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdShade, UsdUtils

from test_bake import SMALL, add_box, add_dome, add_probe, new_stage, tree_digest, write_sky
from usd_shexp.cli import main
from usd_shexp.envmap import image_file
from usd_shexp.envmap.environment import Environment, EnvironmentInputError
from usd_shexp.usd import assets
from usd_shexp.usd.bake import BakeOptions, bake_stage
from usd_shexp.usd.scene.dome import dome_environment
from usd_shexp.usd.scene.scene_reader import read_scene

WOOD = (200, 100, 50)  # the 8-bit texel values of the material's texture


def srgb_to_linear(code: int) -> float:
    """IEC 61966-2-1's decoding of an 8-bit sRGB value (independent of OpenColorIO)."""
    c = code / 255.0
    return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4


def write_wood(path) -> None:
    buf = oiio.ImageBuf(np.broadcast_to(np.array(WOOD, np.uint8), (4, 4, 3)).copy())
    assert buf.write(str(path)), buf.geterror()


def add_textured_material(stage, prim_path: str, texture: str) -> None:
    """A UsdPreviewSurface whose diffuseColor is the UsdUVTexture ``texture``, bound to ``prim_path``."""
    mat = UsdShade.Material.Define(stage, "/World/Looks/Wood")
    surface = UsdShade.Shader.Define(stage, "/World/Looks/Wood/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(stage, "/World/Looks/Wood/Texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture)
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(stage.GetPrimAtPath(prim_path)).Bind(mat)


def scene(folder, sky: str, wood: str) -> str:
    """A dome-lit stage with a wooden box and one probe above it; the textures as named."""
    stage = new_stage(str(folder / "scene.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.meters)
    add_dome(stage, sky)
    add_box(stage, "/World/Box", (0, 0, 0), 1.0)
    add_textured_material(stage, "/World/Box", wood)
    add_probe(stage, "/World/Probe", (0, 3, 0))
    stage.GetRootLayer().Save()
    return str(folder / "scene.usda")


OPTIONS = BakeOptions(**{**SMALL, "bounces": 1})


@pytest.fixture(scope="module")
def packaged(tmp_path_factory):
    """``(root, sky)``: ``root/pkg/scene.usdz``, packaged from ``root/src`` and then moved to ``root/src.moved``."""
    root = tmp_path_factory.mktemp("usdz")
    os.makedirs(root / "src" / "textures")
    sky = write_sky(str(root / "src" / "textures" / "sky.exr"), height=16)
    write_wood(root / "src" / "textures" / "wood.png")
    src = scene(root / "src", "./textures/sky.exr", "./textures/wood.png")
    os.makedirs(root / "pkg")
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(src), str(root / "pkg" / "scene.usdz"))
    os.rename(root / "src", root / "src.moved")
    return root, sky


def test_the_package_s_textures_are_read_through_ar(packaged):
    root, sky = packaged
    stage = Usd.Stage.Open(str(root / "pkg" / "scene.usdz"))
    value = stage.GetPrimAtPath("/World/Sky").GetAttribute("inputs:texture:file").Get()
    assert value.resolvedPath.endswith("scene.usdz[textures/sky.exr]")
    assert np.array_equal(dome_environment(stage).data, sky)  # float EXR: exactly the pixels written
    materials = [m for m in read_scene(stage).materials if m.texture is not None]
    assert len(materials) == 1
    want = np.array([srgb_to_linear(c) for c in WOOD])
    np.testing.assert_allclose(materials[0].texture.reshape(-1, 3), np.broadcast_to(want, (16, 3)), rtol=5e-5)  # OCIO: a fitted curve


@pytest.mark.slow
def test_a_usdz_package_bakes_as_its_loose_files_do(packaged):
    root, _ = packaged
    loose = bake_stage(str(root / "src.moved" / "scene.usda"), str(root / "loose" / "p.usda"), OPTIONS)
    assert loose.exit_code == 0
    report = bake_stage(str(root / "pkg" / "scene.usdz"), str(root / "zipped" / "p.usda"), OPTIONS)
    assert report.exit_code == 0, [p.reason for p in report.failed]
    assert not [w for w in report.warnings if "not found" in w or "cannot read" in w], report.warnings
    assert tree_digest(root / "zipped" / "p_captures") == tree_digest(root / "loose" / "p_captures")
    (a,), (b,) = loose.baked, report.baked
    assert a.probe.bit_equal(b.probe)


@pytest.mark.slow
def test_a_packaged_bake_validates_and_previews(packaged, capsys, tmp_path):
    """The baked layer and its captures packaged too (the scene package nested inside): CI on a delivered usdz."""
    root, _ = packaged
    baked = tmp_path / "baked"
    report = bake_stage(str(root / "pkg" / "scene.usdz"), str(baked / "p.usda"), OPTIONS)
    assert report.exit_code == 0
    delivered = str(tmp_path / "delivered.usdz")
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(baked / "p.usda")), delivered)
    os.rename(baked, tmp_path / "baked.moved")  # the captures only in the package now
    capsys.readouterr()

    assert main(["validate", delivered, "--json", "--qa-resolution", "8"]) == 0
    out = json.loads(capsys.readouterr().out)
    (qa,) = out["qa"]
    assert qa["capture"].endswith("delivered.usdz[p_captures/World/Probe.exr]") and qa["mse"] and not qa["skipped"]
    assert not [f for f in out["findings"] if f["severity"] == "error"]

    png = tmp_path / "preview.png"
    assert main(["preview", delivered, "-o", str(png), "--resolution", "8", "--json"]) == 0
    legend = json.loads(capsys.readouterr().out)
    assert not legend["failed"] and png.is_file()
    assert legend["probes"][0]["errors"], legend["probes"][0]  # the reference rows: the capture was read


@pytest.mark.slow
def test_a_texture_named_with_the_package_syntax_in_a_plain_layer(tmp_path, capsys):
    """``@./textures.usdz[sky.exr]@`` in a .usda: resolved by Ar's package resolver, read from the package."""
    loose = tmp_path / "loose"
    os.makedirs(loose)
    sky = write_sky(str(loose / "sky.exr"), height=16)
    write_wood(loose / "wood.png")
    writer = Sdf.ZipFileWriter.CreateNew(str(tmp_path / "textures.usdz"))
    for name in ("sky.exr", "wood.png"):
        writer.AddFile(str(loose / name), name)
    writer.Save()
    os.rename(loose, tmp_path / "loose.moved")
    src = scene(tmp_path, "./textures.usdz[sky.exr]", "./textures.usdz[wood.png]")

    stage = Usd.Stage.Open(src)
    assert np.array_equal(dome_environment(stage).data, sky)
    (material,) = [m for m in read_scene(stage).materials if m.texture is not None]
    np.testing.assert_allclose(material.texture[0, 0], [srgb_to_linear(c) for c in WOOD], rtol=5e-5)
    assert main(["validate", src, "--no-qa", "--json"]) == 0
    findings = json.loads(capsys.readouterr().out)["findings"]
    assert not [f for f in findings if f["name"] == "ShExpDomeTextureUnreadable"]
    report = bake_stage(src, str(tmp_path / "out" / "p.usda"), OPTIONS)
    assert report.exit_code == 0 and not [w for w in report.warnings if "wood.png" in w]


def test_image_files_need_the_reader_for_assets_and_leave_no_temporary(packaged):
    root, sky = packaged
    name = f"{root / 'pkg' / 'scene.usdz'}[textures/sky.exr]"
    temp = set(os.listdir(tempfile.gettempdir()))
    assert np.array_equal(Environment.load(name).data, sky)
    assert set(os.listdir(tempfile.gettempdir())) == temp  # the copy OpenImageIO read is gone
    previous = image_file.install_reader(None)
    try:
        assert previous is assets.read_asset  # importing usd_shexp.usd installed it
        with pytest.raises(EnvironmentInputError, match=r"scene\.usdz\[textures/sky\.exr\]: does not exist"):
            Environment.load(name)
    finally:
        image_file.install_reader(previous)
    assert assets.read_asset(f"{root / 'pkg' / 'scene.usdz'}[textures/none.exr]") is None
