"""No command writes over a file the stage it reads uses (issue 25, item 3): the guard of
:mod:`usd_shexp.usd.stage_files`, through every command's CLI.

Real stages and files on disk: a textured material, a textured dome, a capture, a
MaterialX reference (usd-core cannot read it, it is still a file the stage uses), a
sublayer.  Each refused write is checked byte for byte: the file the stage uses is
unchanged and nothing new appeared beside it.
"""

from __future__ import annotations

import os

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdShade

from test_bake import tree_digest as _digest
from usd_shexp.cli import main
from usd_shexp.envmap.environment import Environment
from usd_shexp.model.probe import ShExpProbe
from usd_shexp.usd.probe_io import write_probe
from usd_shexp.usd.stage_files import OVERWRITE_FLAG, used_files


def _probe(seed: int) -> ShExpProbe:
    rng = np.random.default_rng(seed)
    p = np.zeros((25, 3), np.float32)
    p[0] = 1.0
    p[1:9] = rng.normal(0.0, 0.3, (8, 3))
    return ShExpProbe(p, rng.normal(0.0, 0.1, (8, 3)).astype(np.float32), samples=256, seed=seed)


@pytest.fixture
def stage_dir(tmp_path):
    """``scene/shot.usda`` (sublayers ``look.usda``) with a textured material, a dome, a capture, a .mtlx."""
    root = tmp_path / "scene"
    (root / "textures").mkdir(parents=True)
    buf = oiio.ImageBuf(np.full((4, 4, 3), 0.5, np.float32))
    assert buf.write(str(root / "textures" / "paving.png"), oiio.UINT8)
    sky = np.ones((8, 16, 3), np.float32)
    Environment.from_latlong(sky).save(str(root / "textures" / "sky.exr"), dtype="float")
    Environment.from_latlong(sky).to_cube(4).save(str(root / "probe_capture.exr"))
    (root / "look.mtlx").write_text('<?xml version="1.0"?><materialx version="1.38"></materialx>\n')

    look = Usd.Stage.CreateNew(str(root / "look.usda"))
    mat = UsdShade.Material.Define(look, "/World/Looks/Paving")
    surface = UsdShade.Shader.Define(look, "/World/Looks/Paving/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(look, "/World/Looks/Paving/Texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./textures/paving.png")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    look.GetRootLayer().Save()

    stage = Usd.Stage.CreateNew(str(root / "shot.usda"))
    stage.GetRootLayer().subLayerPaths.append("./look.usda")
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    UsdLux.DomeLight.Define(stage, "/World/Sky").CreateTextureFileAttr("./textures/sky.exr")
    stage.DefinePrim("/World/MtlxLook").GetReferences().AddReference("./look.mtlx")
    probe = UsdGeom.Xform.Define(stage, "/World/Probe").GetPrim()
    write_probe(_probe(1), probe)
    probe.GetAttribute("shexp:capture").Set(Sdf.AssetPath("./probe_capture.exr"))
    stage.GetRootLayer().Save()
    return root


def _cli(capsys, *args) -> tuple[int, str]:
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


def test_the_files_a_stage_uses(stage_dir):
    used = used_files(Usd.Stage.Open(str(stage_dir / "shot.usda")))
    want = {"shot.usda", "look.usda", "look.mtlx", "probe_capture.exr", "textures/paving.png", "textures/sky.exr"}
    assert {os.path.relpath(p, os.path.realpath(stage_dir)) for p in used.paths} == want


def test_preview_refuses_to_replace_a_material_texture(stage_dir, capsys):
    """The issue's reproduction: ``preview -o textures/paving.png`` replaced the paving texture."""
    before = _digest(stage_dir)
    code, err = _cli(capsys, "preview", stage_dir / "shot.usda", "-o", stage_dir / "textures" / "paving.png",
                     "--resolution", 8, "--no-reference")
    assert code == 2
    (line,) = err.strip().splitlines()
    assert "paving.png: the stage uses this file" in line
    assert f"@./textures/paving.png@ in {os.path.realpath(stage_dir / 'look.usda')}" in line
    assert "</World/Looks/Paving/Texture>.inputs:file" in line and OVERWRITE_FLAG in line
    assert _digest(stage_dir) == before  # the texture as it was, and no paving.json beside it


def test_preview_refuses_a_legend_or_a_link_over_a_used_file(stage_dir, capsys):
    # the legend of textures/notes.png is textures/notes.json, an asset the stage names
    (stage_dir / "textures" / "notes.json").write_text("{}\n")
    stage = Usd.Stage.Open(str(stage_dir / "shot.usda"))
    stage.GetPrimAtPath("/World").CreateAttribute("notes", Sdf.ValueTypeNames.Asset).Set("./textures/notes.json")
    stage.GetRootLayer().Save()
    os.link(stage_dir / "textures" / "sky.exr", stage_dir / "linked.png")  # another name of the dome's texture
    before = _digest(stage_dir)
    code, err = _cli(capsys, "preview", stage_dir / "shot.usda", "-o", stage_dir / "textures" / "notes.png",
                     "--resolution", 8, "--no-reference")
    assert code == 2 and "notes.json: the stage uses this file" in err and "</World>.notes" in err
    code, err = _cli(capsys, "preview", stage_dir / "shot.usda", "-o", stage_dir / "linked.png",
                     "--resolution", 8, "--no-reference")
    assert code == 2 and "linked.png: the stage uses this file" in err and "</World/Sky>.inputs:texture:file" in err
    assert _digest(stage_dir) == before


def test_overwrite_stage_files_lets_preview_replace_the_texture(stage_dir, capsys):
    before = _digest(stage_dir)
    code, err = _cli(capsys, "preview", stage_dir / "shot.usda", "-o", stage_dir / "textures" / "paving.png",
                     "--resolution", 8, "--no-reference", OVERWRITE_FLAG)
    assert code == 0, err
    after = _digest(stage_dir)
    assert after["textures/paving.png"] != before["textures/paving.png"] and "textures/paving.json" in after


def test_export_refuses_a_bundle_file_the_stage_uses(stage_dir, capsys):
    # the bundle's DFG table is named dfg.exr: a stage whose dome reads a dfg.exr in the output folder
    stage = Usd.Stage.Open(str(stage_dir / "shot.usda"))
    os.replace(stage_dir / "textures" / "sky.exr", stage_dir / "textures" / "dfg.exr")
    UsdLux.DomeLight(stage.GetPrimAtPath("/World/Sky")).GetTextureFileAttr().Set("./textures/dfg.exr")
    stage.GetRootLayer().Save()
    before = _digest(stage_dir)
    code, err = _cli(capsys, "export", stage_dir / "shot.usda", "-o", stage_dir / "textures")
    assert code == 2
    assert "dfg.exr: the stage uses this file" in err and "</World/Sky>.inputs:texture:file" in err
    assert _digest(stage_dir) == before
    code, err = _cli(capsys, "export", stage_dir / "shot.usda", "-o", stage_dir / "textures", OVERWRITE_FLAG)
    assert code == 0, err
    assert {"probes.shexp", "probes.json", "dfg.exr"} <= set(os.listdir(stage_dir / "textures"))


def test_export_beside_the_stage_files_is_fine(stage_dir, capsys):
    code, err = _cli(capsys, "export", stage_dir / "shot.usda", "-o", stage_dir)
    assert code == 0, err
    assert (stage_dir / "probes.shexp").is_file()


def test_validate_report_and_fix_refuse_files_the_stage_uses(stage_dir, capsys):
    # --report DIR writes DIR/index.html, DIR/report.json and DIR/images/: a stage texture in DIR/images
    os.makedirs(stage_dir / "report" / "images")
    os.replace(stage_dir / "textures" / "paving.png", stage_dir / "report" / "images" / "paving.png")
    look = Sdf.Layer.FindOrOpen(str(stage_dir / "look.usda"))
    look.GetAttributeAtPath("/World/Looks/Paving/Texture.inputs:file").default = Sdf.AssetPath(
        "./report/images/paving.png")
    look.Save()
    before = _digest(stage_dir)
    code, err = _cli(capsys, "validate", stage_dir / "shot.usda", "--no-qa", "--report", stage_dir / "report")
    assert code == 2
    assert "report/images: this output folder holds" in err and "paving.png, which the stage uses" in err
    # --fix -o over the MaterialX document the stage references
    code, err = _cli(capsys, "validate", stage_dir / "shot.usda", "--no-qa", "--fix", "-o", stage_dir / "look.mtlx")
    assert code == 2 and "look.mtlx: the stage uses this file" in err and "a reference on </World/MtlxLook>" in err
    # over a layer: refused even with the flag (the fix layer sublayers the stage)
    code, err = _cli(capsys, "validate", stage_dir / "shot.usda", "--no-qa", "--fix", "-o", stage_dir / "look.usda",
                     OVERWRITE_FLAG)
    assert code == 2 and "never writes over a layer of the stage" in err
    assert _digest(stage_dir) == before


def test_bake_refuses_an_output_whose_captures_folder_holds_a_used_capture(stage_dir, capsys):
    """``bake a.usda -o a.usdc`` would write a_captures/, which a.usda's probes read (issue 25, item 2's setup)."""
    os.makedirs(stage_dir / "shot_captures")
    os.replace(stage_dir / "probe_capture.exr", stage_dir / "shot_captures" / "Probe.exr")
    stage = Usd.Stage.Open(str(stage_dir / "shot.usda"))
    stage.GetPrimAtPath("/World/Probe").GetAttribute("shexp:capture").Set(Sdf.AssetPath("./shot_captures/Probe.exr"))
    stage.GetRootLayer().Save()
    before = _digest(stage_dir)
    code, err = _cli(capsys, "bake", stage_dir / "shot.usda", "-o", stage_dir / "shot.usdc")
    assert code == 2
    assert "shot_captures: this output folder holds" in err and "</World/Probe>.shexp:capture" in err
    assert _digest(stage_dir) == before


@pytest.mark.parametrize("command", [["preview", "-o", "x.png"], ["validate", "--no-qa"], ["export", "-o", "out"]])
def test_a_folder_given_as_the_stage_is_named_as_a_folder(stage_dir, capsys, command):
    code, err = _cli(capsys, command[0], stage_dir, *[stage_dir / c if c in ("x.png", "out") else c for c in command[1:]])
    assert code == 2
    (line,) = err.strip().splitlines()
    assert f"{stage_dir}: is a folder, not a stage file" in line
