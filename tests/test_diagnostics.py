"""Quiet output: a bake's warnings are one line per cause (count and example), details in --json.

A real stage with what exporters leave behind: two MaterialX references that
usd-core cannot read, two meshes whose textures are missing, and a dome whose
EXR holds negative pixels (read twice by the bake, warned about once).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

from usd_shexp.envmap.environment import Environment
from usd_shexp.usd.diagnostics import classify, summarise


def _stage(tmp_path) -> str:
    (tmp_path / "m.mtlx").write_text('<?xml version="1.0"?><materialx version="1.38"></materialx>\n')
    sky = np.ones((16, 32, 3), np.float32)
    sky[0, :3] = -0.5  # negative radiance: clamped, warned about once
    Environment.from_latlong(sky).save(str(tmp_path / "sky.exr"), dtype="float")
    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    UsdGeom.SetStageUpAxis(stage, "Y")
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    UsdLux.DomeLight.Define(stage, "/World/Sky").CreateTextureFileAttr("./sky.exr")
    for k in range(2):
        mat = UsdShade.Material.Define(stage, f"/World/Looks/X{k}")
        mat.GetPrim().GetReferences().AddReference("./m.mtlx", f"/MaterialX/Materials/X{k}")
        tex_mat = UsdShade.Material.Define(stage, f"/World/Looks/T{k}")
        shader = UsdShade.Shader.Define(stage, f"/World/Looks/T{k}/Surface")
        shader.CreateIdAttr("UsdPreviewSurface")
        tex = UsdShade.Shader.Define(stage, f"/World/Looks/T{k}/Tex")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(f"./missing_{k}.png")
        shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
        tex_mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
        cube = UsdGeom.Cube.Define(stage, f"/World/Box{k}")
        cube.AddTranslateOp().Set(Gf.Vec3d(3.0 * k, 0.0, 0.0))
        UsdShade.MaterialBindingAPI.Apply(cube.GetPrim()).Bind(tex_mat)
    probe = UsdGeom.Xform.Define(stage, "/World/Probe")
    probe.AddTranslateOp().Set(Gf.Vec3d(1.5, 2.0, 0.0))
    probe.GetPrim().ApplyAPI("ShExpLightProbeAPI")
    stage.GetRootLayer().Save()
    return str(tmp_path / "s.usda")


@pytest.mark.slow
def test_bake_prints_one_line_per_cause_and_keeps_the_details(tmp_path):
    src = _stage(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "usd_shexp", "bake", src, "-o", str(tmp_path / "o" / "p.usda"),
                           "--capture-size", "8", "--supersample", "1", "--fit-samples", "256", "--bounces", "0",
                           "--jobs", "0", "--json"], capture_output=True, text=True, timeout=300)
    out, err = proc.stdout, proc.stderr  # a fresh process: usd-core's own prints would land here
    assert proc.returncode == 0, err
    lines = [line for line in err.splitlines() if line.strip()]
    texture = [line for line in lines if "texture file not found" in line]
    assert len(texture) == 1 and "(2 times; e.g. " in texture[0]
    mtlx = [line for line in lines if "MaterialX" in line]
    assert len(mtlx) == 1 and mtlx[0].startswith("usd-shexp bake: note: ") and "2 times" in mtlx[0]
    assert sum("clamped negative radiance" in line for line in lines) == 1
    assert "Cannot determine file format" not in err.replace(mtlx[0], "")  # usd-core's own print is trapped
    assert len(lines) <= 4, err
    report = json.loads(out)
    causes = {c["cause"]: c for c in report["diagnostics"]}
    assert sum(c["count"] for c in causes.values() if c["severity"] == "note") == 2
    assert any(len(c["messages"]) == 2 and "missing_0.png" in " ".join(c["messages"]) for c in causes.values())


def test_causes_blank_out_paths_and_numbers():
    a = "/World/A: texture @a.png@ not found; using the fallback (0.5, 0.5)"
    b = "/World/Deep/B: texture @b/c.png@ not found; using the fallback (1, 2)"
    assert classify(a) == classify(b) and classify(a)[0] == "warning"
    (cause,) = summarise([a, b, a])  # the repeated message counts once
    assert (cause.count, cause.example, cause.messages) == (2, a, [a, b])
