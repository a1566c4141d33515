"""``usd-shexp validate``'s default scope for composition errors (issue 25, item 6).

usd-core has no MaterialX file-format plugin, so a reference to a real,
well-formed ``.mtlx`` document is a composition error.  By default such
errors count only where they touch the probes or what the bake reads; the
rest is reported apart (exit 0), and ``--all`` counts everything as
``usdchecker`` would.  Real stages and a real MaterialX document on disk; the
CLI runs in-process.
"""

from __future__ import annotations

import json
from pathlib import Path

from pxr import Sdf, Usd, UsdGeom, UsdShade

from test_validators import good_probe
from usd_shexp.cli import main
from usd_shexp.usd.probe_io import write_probe
from usd_shexp.usd.validate.scope import MATERIALX_REASON, UNRELATED_REASON

MTLX = """<?xml version="1.0"?>
<materialx version="1.38">
  <standard_surface name="SR_red" type="surfaceshader">
    <input name="base_color" type="color3" value="0.8, 0.1, 0.1" />
  </standard_surface>
  <surfacematerial name="M_red" type="material">
    <input name="surfaceshader" type="surfaceshader" nodename="SR_red" />
  </surfacematerial>
</materialx>
"""


def stage_with(folder: Path, edit) -> Path:
    """A baked probe, a mesh bound to a UsdPreviewSurface material, a MaterialX document beside; ``edit(stage)``."""
    (folder / "red.mtlx").write_text(MTLX)
    path = folder / "scene.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    write_probe(good_probe(), UsdGeom.Xform.Define(stage, "/World/Probe").GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, "/World/Floor")
    mesh.CreatePointsAttr([(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    material = UsdShade.Material.Define(stage, "/World/Looks/Grey")
    surface = UsdShade.Shader.Define(stage, "/World/Looks/Grey/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    edit(stage)
    stage.Save()
    return path


def reference(stage, prim_path: str, asset: str, target: str | None = None, kind: str = "Material") -> None:
    prim = stage.DefinePrim(prim_path, kind)
    prim.GetReferences().AddReference(asset, Sdf.Path(target) if target else Sdf.Path())


def mtlx_material(stage, prim_path: str = "/World/Looks/Red") -> None:
    reference(stage, prim_path, "./red.mtlx", "/MaterialX/Materials/M_red")


def validate(capsys, path: Path, *args) -> tuple[int, dict, str]:
    code = main(["validate", str(path), "--no-qa", "--json", *map(str, args)])
    out, err = capsys.readouterr()
    return code, json.loads(out), err


def composition(data: dict, key: str = "findings") -> list[tuple[str, str]]:
    return [(f["prim"], f.get("reason", "")) for f in data[key] if f["name"] == "CompositionError"]


def test_unreadable_materialx_reference_on_an_unrelated_prim_passes(tmp_path, capsys):
    path = stage_with(tmp_path, mtlx_material)
    assert Usd.Stage.Open(str(path)).GetCompositionErrors()  # usd-core cannot read the document
    code, data, err = validate(capsys, path)
    assert code == 0, err
    assert data["counts"]["error"] == 0 and composition(data) == []
    assert composition(data, "set_apart") == [("/World/Looks/Red", MATERIALX_REASON)]
    assert "set apart (reported, not counted; --all counts them): 1 finding(s)" in err and "red.mtlx" in err
    code, data, _ = validate(capsys, path, "--report", tmp_path / "report")
    page = (tmp_path / "report" / "index.html").read_text()
    assert code == 0 and "<h2>Set apart" in page and "MaterialX (.mtlx) reference" in page and "passed" in page
    code, data, err = validate(capsys, path, "--all")  # usdchecker's view
    assert code == 1 and ("/World/Looks/Red", "") in composition(data) and data["set_apart"] == []


def test_materialx_reference_on_a_material_the_bake_reads_is_set_apart_too(tmp_path, capsys):
    """The floor's bound material references the document: the bake reads its UsdPreviewSurface either way."""
    path = stage_with(tmp_path, lambda stage: mtlx_material(stage, "/World/Looks/Grey"))
    code, data, err = validate(capsys, path)
    assert code == 0, err
    assert composition(data, "set_apart") == [("/World/Looks/Grey", MATERIALX_REASON)]


def test_broken_reference_on_the_probe_still_fails(tmp_path, capsys):
    path = stage_with(tmp_path, lambda stage: reference(stage, "/World/Probe", "./missing.usda", kind="Xform"))
    code, data, err = validate(capsys, path)
    assert code == 1
    assert composition(data) == [("/World/Probe", "")] and data["set_apart"] == []
    assert "missing.usda" in err
    # a MaterialX document referenced on the probe itself counts too: it touches the probe
    path = stage_with(tmp_path, lambda stage: mtlx_material(stage, "/World/Probe"))
    code, data, _ = validate(capsys, path)
    assert code == 1 and composition(data) == [("/World/Probe", "")]


def test_other_broken_references_count_where_the_bake_reads(tmp_path, capsys):
    """A missing layer on the bound material, on the mesh, or on an Xform that may have held geometry counts;
    on an unbound material or a camera it is set apart."""
    def edit(stage):
        reference(stage, "/World/Looks/Grey", "./gone_look.usda")  # bound to the floor: the bake reads it
        reference(stage, "/World/Floor", "./gone_mesh.usda", kind="Mesh")
        reference(stage, "/World/Props", "./gone_props.usda", kind="Xform")  # what was it to bring in?
        reference(stage, "/World/Looks/Unused", "./gone_unused.usda")
        reference(stage, "/World/Cam", "./gone_cam.usda", kind="Camera")

    code, data, err = validate(capsys, stage_with(tmp_path, edit))
    assert code == 1
    assert composition(data) == [("/World/Floor", ""), ("/World/Looks/Grey", ""), ("/World/Props", "")]
    assert composition(data, "set_apart") == [("/World/Cam", UNRELATED_REASON), ("/World/Looks/Unused", UNRELATED_REASON)]
