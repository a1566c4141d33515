"""`usd-shexp bake`: probe discovery, captures, the probe layer, determinism, bad input.

Real components only: stages written to ``tmp_path`` with usd-core, EXR files
through OpenImageIO, Embree ray casts, spawned worker processes.  Sizes are
small (8-16 texel faces, 256 fit samples) so the whole file runs in seconds.
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest

from usd_shexp.plugins import register_plugins

register_plugins()

import OpenImageIO as oiio  # noqa: E402
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux  # noqa: E402

from usd_shexp.envmap import cubemap  # noqa: E402
from usd_shexp.envmap import latlong
from usd_shexp.cli import main  # noqa: E402
from usd_shexp.envmap.environment import Environment  # noqa: E402
from usd_shexp.fitting.fit import Fitter, FitSettings  # noqa: E402
from usd_shexp.usd.bake import BakeInputError, BakeOptions, bake_stage, probe_seed  # noqa: E402
from usd_shexp.usd.probe_io import read_probe  # noqa: E402
from usd_shexp.usd.probes import find_probes, grid_counts, grid_points  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = dict(capture_size=8, supersample=1, fit_samples=256, target_face=8, jobs=0)


def sky_function(d: np.ndarray) -> np.ndarray:
    """A smooth test sky, linear in the direction: radiance ``(N, 3)``."""
    return np.stack([1.0 + 0.5 * d[..., 1], 1.2 + 0.3 * d[..., 0], 0.8 + 0.2 * d[..., 2] + 0.4 * d[..., 1]], -1)


def write_sky(path: str, height: int = 32) -> np.ndarray:
    data = sky_function(latlong.texel_directions(height, 2 * height)).astype(np.float32)
    Environment.from_latlong(data).save(path, dtype="float")
    return data


def new_stage(path: str, up: str = "Y") -> Usd.Stage:
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, up)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    return stage


def add_probe(stage, path: str, pos, capture: str | None = None) -> Usd.Prim:
    xf = UsdGeom.Xform.Define(stage, path)
    xf.AddTranslateOp().Set(Gf.Vec3d(*pos))
    prim = xf.GetPrim()
    prim.ApplyAPI("ShExpLightProbeAPI")
    if capture is not None:
        prim.GetAttribute("shexp:capture").Set(Sdf.AssetPath(capture))
    return prim


def add_dome(stage, texture: str, intensity: float = 1.0) -> None:
    dome = UsdLux.DomeLight.Define(stage, "/World/Sky")
    dome.CreateTextureFileAttr(texture)
    dome.CreateIntensityAttr(intensity)


def add_box(stage, path: str, centre, half: float) -> None:
    cube = UsdGeom.Cube.Define(stage, path)
    cube.CreateSizeAttr(2.0 * half)
    cube.AddTranslateOp().Set(Gf.Vec3d(*centre))


def add_volume(stage, path: str, centre, size, spacing, clearance: float, max_probes: int = 4096) -> None:
    cube = UsdGeom.Cube.Define(stage, path)
    cube.CreateSizeAttr(1.0)
    cube.CreatePurposeAttr(UsdGeom.Tokens.guide)
    cube.AddTranslateOp().Set(Gf.Vec3d(*centre))
    cube.AddScaleOp().Set(Gf.Vec3f(*size))
    prim = cube.GetPrim()
    prim.ApplyAPI("ShExpProbeVolumeAPI")
    prim.GetAttribute("shexp:volume:spacing").Set(Gf.Vec3f(*spacing))
    prim.GetAttribute("shexp:volume:clearance").Set(clearance)
    prim.GetAttribute("shexp:volume:maxProbes").Set(max_probes)


def box_scene(tmp_path, up: str = "Y") -> str:
    """A dome-lit stage: a 2 m box at the origin, two probes outside it, one inside, a volume."""
    os.makedirs(tmp_path / "src", exist_ok=True)
    write_sky(str(tmp_path / "src" / "sky.exr"))
    stage = new_stage(str(tmp_path / "src" / "scene.usda"), up)
    add_dome(stage, "./sky.exr")
    add_box(stage, "/World/Box", (0, 0, 0), 1.0)
    add_probe(stage, "/World/ProbeA", (0, 3, 0))
    add_probe(stage, "/World/ProbeB", (2.5, 0.5, -1))
    add_volume(stage, "/World/Volume", (0, 0, 0), (4, 4, 1), (2, 2, 2), 0.5)  # 3 x 3 x 1, centre in the box
    stage.GetRootLayer().Save()
    return str(tmp_path / "src" / "scene.usda")


def tree_digest(folder) -> dict[str, str]:
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            p = os.path.join(root, name)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, folder)] = hashlib.sha256(fh.read()).hexdigest()
    return out


# -- grids and discovery ---------------------------------------------------------
def test_grid_is_centred_and_counted():
    assert grid_counts([0, 0, 0], [4, 2, 1], [1, 1, 1]).tolist() == [5, 3, 2]
    idx, pts = grid_points([0, 0, 0], [4.5, 1, 0.5], [2, 2, 2])
    assert grid_counts([0, 0, 0], [4.5, 1, 0.5], [2, 2, 2]).tolist() == [3, 1, 1]
    np.testing.assert_allclose(pts[:, 0], [0.25, 2.25, 4.25])
    np.testing.assert_allclose(pts[:, 1:], [[0.5, 0.25]] * 3)
    assert idx.tolist() == [[0, 0, 0], [1, 0, 0], [2, 0, 0]]


@pytest.mark.slow
def test_volume_drops_points_inside_or_near_geometry(tmp_path):
    from usd_shexp.capture.raycast import CaptureRenderer
    from usd_shexp.usd.scene.scene_reader import read_scene

    stage = new_stage(str(tmp_path / "v.usda"))
    add_box(stage, "/World/Box", (0, 0, 0), 1.0)
    add_volume(stage, "/World/Volume", (0, 0, 0), (6, 6, 6), (1, 1, 1), 0.5)
    sites, failures = find_probes(stage, geometry=CaptureRenderer(read_scene(stage)))
    assert failures == []
    # independent reference: distance from p to the box [-1, 1]^3 (closed form), grid -3..3 step 1
    grid = np.stack(np.meshgrid(*[np.arange(-3.0, 4.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    outside = np.max(np.abs(grid), axis=1) > 1
    dist = np.linalg.norm(np.maximum(np.abs(grid) - 1.0, 0.0), axis=1)
    want = grid[outside & (dist >= 0.5)]
    got = np.array([s.position for s in sites])
    assert len(got) == len(want) > 200
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert all(s.generated and s.volume == "/World/Volume" for s in sites)
    assert sites[0].path == "/World/Volume/probe_00_00_00"
    # the local translate under the volume's scale/translate lands on the world position
    xf = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Volume")).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    for s in sites[:5]:
        np.testing.assert_allclose(xf.Transform(Gf.Vec3d(*s.local_position)), s.position, atol=1e-9)


def test_volume_over_its_maximum_count_is_a_failure(tmp_path):
    stage = new_stage(str(tmp_path / "v.usda"))
    add_volume(stage, "/World/Volume", (0, 0, 0), (4, 4, 4), (1, 1, 1), 0.0, max_probes=100)
    sites, failures = find_probes(stage)
    assert sites == []
    assert failures[0].path == "/World/Volume" and "125 probes exceeds shexp:volume:maxProbes = 100" in failures[0].reason


def test_a_volume_whose_points_are_all_dropped_says_so(tmp_path):
    """A volume inside a solid (here: authored in metres in a centimetre scene's block) gives no probe:
    the bake's error names the volume and why its points went, not 'apply ShExpProbeVolumeAPI'."""
    stage = new_stage(str(tmp_path / "v.usda"))
    add_box(stage, "/World/Block", (0, 0, 0), 50.0)
    add_volume(stage, "/World/Volume", (0, 0, 0), (2, 2, 2), (1, 1, 1), 0.1)
    stage.GetRootLayer().Save()
    with pytest.raises(BakeInputError, match=r"probe volume /World/Volume: none of its 27 grid points is usable "
                                             r"\(inside geometry: 27; check its bounds"):
        bake_stage(str(tmp_path / "v.usda"), str(tmp_path / "out.usda"), BakeOptions(jobs=0))
    assert not (tmp_path / "out.usda").exists()


def test_volume_settings_of_the_wrong_type_are_failures_naming_the_file(tmp_path):
    """Attributes authored under another type name than the schema's (a user's hand-written layer)."""
    cases = {'float shexp:volume:spacing = 2': "shexp:volume:spacing must be three numbers (float3), got 2.0 "
                                               "(authored as float in ",
             'float3 shexp:volume:clearance = (1, 1, 1)': "shexp:volume:clearance must be a number (float), got ",
             'string shexp:volume:maxProbes = "lots"': "shexp:volume:maxProbes must be a number (int), got 'lots'",
             'float shexp:volume:maxProbes = 2.5': "shexp:volume:maxProbes must be an integer, got 2.5"}
    for i, (line, want) in enumerate(cases.items()):
        folder = tmp_path / str(i)
        folder.mkdir()
        (folder / "v.usda").write_text(f"""#usda 1.0
def Cube "Volume" (prepend apiSchemas = ["ShExpProbeVolumeAPI"])
{{
    double size = 4
    uniform token purpose = "guide"
    {line}
}}
""")
        sites, failures = find_probes(Usd.Stage.Open(str(folder / "v.usda")))
        assert sites == [] and [f.path for f in failures] == ["/Volume"]
        assert want in failures[0].reason, failures[0].reason
        assert i != 0 or failures[0].reason.endswith(f"{folder / 'v.usda'})")


def test_discovery_honours_payloads_instances_and_up_axis(tmp_path):
    asset = new_stage(str(tmp_path / "asset.usda"))
    add_probe(asset, "/World/Inner", (1, 2, 3))
    asset.GetRootLayer().Save()
    stage = new_stage(str(tmp_path / "s.usda"), up="Z")
    loaded = UsdGeom.Xform.Define(stage, "/World/Loaded")
    loaded.GetPrim().GetPayloads().AddPayload("./asset.usda")
    loaded.AddTranslateOp().Set(Gf.Vec3d(10, 0, 0))
    inst = UsdGeom.Xform.Define(stage, "/World/Inst").GetPrim()
    inst.GetReferences().AddReference("./asset.usda")
    inst.SetInstanceable(True)
    stage.GetRootLayer().Save()
    stage = Usd.Stage.Open(str(tmp_path / "s.usda"), Usd.Stage.LoadAll)
    sites, failures = find_probes(stage)
    assert [(s.path, s.position) for s in sites] == [("/World/Loaded/Inner", (11.0, 2.0, 3.0))]
    assert [f.path for f in failures] == ["/World/Inst/Inner"] and "instance" in failures[0].reason


# -- captures and the written layer ----------------------------------------------
@pytest.mark.slow
def test_dome_only_stage_reproduces_the_dome(tmp_path):
    """No geometry: auto -> dome; the written capture matches the sky function within 1 %."""
    write_sky(str(tmp_path / "sky.exr"), height=64)
    stage = new_stage(str(tmp_path / "dome.usda"))
    add_dome(stage, "./sky.exr", intensity=2.0)
    add_probe(stage, "/World/P0", (0, 1, 0))
    add_probe(stage, "/World/P1", (5, 1, 0))
    stage.GetRootLayer().Save()
    report = bake_stage(str(tmp_path / "dome.usda"), str(tmp_path / "out" / "p.usda"), BakeOptions(**{**SMALL, "capture_size": 16}))
    assert report.exit_code == 0 and [p.mode for p in report.probes] == ["dome", "dome"]
    assert report.probes[0].capture == report.probes[1].capture == "./p_captures/dome-environment.exr"
    env = Environment.load(str(tmp_path / "out" / "p_captures" / "dome-environment.exr"))
    want = 2.0 * sky_function(cubemap.texel_directions(16))
    assert np.max(np.abs(env.data - want) / want) < 0.01
    assert report.probes[0].probe.bit_equal(report.probes[1].probe)


def test_probe_lights_are_baked_recorded_and_can_be_turned_off(tmp_path, capsys):
    """A dome with a sun: the default keeps it on the probes as a light; --probe-lights 0 does not."""
    height = 64
    dirs = latlong.texel_directions(height, 2 * height)
    sun = np.array([0.3, 0.8, 0.52]) / np.linalg.norm([0.3, 0.8, 0.52])
    data = sky_function(dirs) + np.where((dirs @ sun > np.cos(np.radians(4.0)))[..., None], 500.0, 0.0)
    Environment.from_latlong(data.astype(np.float32)).save(str(tmp_path / "sun.exr"), dtype="float")
    stage = new_stage(str(tmp_path / "sun.usda"))
    add_dome(stage, "./sun.exr")
    add_probe(stage, "/World/P0", (0, 1, 0))
    stage.GetRootLayer().Save()
    outs = {}
    for name, extra in (("lights", []), ("none", ["--probe-lights", 0])):
        out = tmp_path / name / "p.usda"
        code, _, _ = run_cli(capsys, tmp_path / "sun.usda", "-o", out, "--capture-size", 16, "--fit-samples", 512,
                             "--target-face", 8, "--jobs", 0, *extra)
        assert code == 0
        layer = Usd.Stage.Open(str(out))
        outs[name] = (read_probe(layer.GetPrimAtPath("/World/P0")), layer.GetRootLayer().customLayerData)
    probe, data = outs["lights"]
    assert 1 <= len(probe.lights) <= FitSettings().lights and data["usdShExp"]["fit"]["lights"] == FitSettings().lights
    assert data["usdShExp"]["fit"]["light_min_share"] == FitSettings().light_min_share
    # the first light is the sun: its direction in the stage frame, and most of the 500 x 4-degree disc's power
    assert np.degrees(np.arccos(probe.lights[0, :3] @ sun)) < 1.5
    disc = 500.0 * 2.0 * np.pi * (1.0 - np.cos(np.radians(4.0)))
    assert 0.8 * disc < probe.lights[0, 3:6].mean() < 1.02 * disc, (probe.lights[0], disc)
    # its angle: the 8-degree disc as face-16 texels (5.6 degrees each) see it; measured 11.2
    assert 7.0 < probe.lights[0, 6] < 14.0, probe.lights[0]
    probe, data = outs["none"]
    assert probe.lights.shape == (0, 7) and data["usdShExp"]["fit"]["lights"] == 0
    code, _, err = run_cli(capsys, tmp_path / "sun.usda", "-o", tmp_path / "bad.usda", "--probe-lights", -1)
    assert code == 2 and "--probe-lights must be >= 0" in err


@pytest.mark.slow
def test_probe_layer_structure_and_reproducible_captures(tmp_path):
    src = box_scene(tmp_path, up="Z")
    before = tree_digest(tmp_path / "src")
    out = str(tmp_path / "build" / "probes.usda")
    options = BakeOptions(**SMALL)
    report = bake_stage(src, out, options)
    assert tree_digest(tmp_path / "src") == before  # source layers and images untouched
    paths = [p.path for p in report.probes]
    assert "/World/ProbeA" in paths and "/World/ProbeB" in paths
    assert len(paths) == 10 and "/World/Volume/probe_00_00_00" in paths
    assert "/World/Volume/probe_01_01_00" not in paths  # the grid point in the box
    assert report.exit_code == 0 and all(p.mode == "raycast" for p in report.probes)

    layer = Sdf.Layer.FindOrOpen(out)
    assert list(layer.subLayerPaths) == ["../src/scene.usda"]
    assert layer.pseudoRoot.GetInfo("upAxis") == "Z" and layer.defaultPrim == "World"
    settings = layer.customLayerData["usdShExp"]["settings"]
    assert settings["capture_size"] == 8 and settings["fit_samples"] == 256 and settings["seed"] == 0
    record = dict(layer.customLayerData["usdShExp"]["fit"])
    assert FitSettings.from_record(record) == options.fit_settings()
    assert list(record["p_lobe"]) == list(options.fit_settings().p_lobe) and len(record["p_alpha_degrees"]) == 2
    specs = []
    layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: specs.append(p) if p.IsPrimPath() else None)
    for path in specs:
        spec = layer.GetPrimAtPath(path)
        generated = path.GetParentPath() == Sdf.Path("/World/Volume")
        assert spec.specifier == (Sdf.SpecifierDef if generated else Sdf.SpecifierOver), path

    stage = Usd.Stage.Open(out)
    fitter = Fitter(options.fit_settings())
    assert stage.GetPrimAtPath("/World/Box").IsA(UsdGeom.Cube)  # the whole scene shows through
    written = {}
    for result in report.probes:
        prim = stage.GetPrimAtPath(result.path)
        probe = read_probe(prim)
        assert probe.bit_equal(result.probe)
        capture = os.path.join(os.path.dirname(out), probe.extra["capture"])
        inp = oiio.ImageInput.open(capture)
        spec = inp.spec()
        inp.close()
        assert spec.format == oiio.HALF and (spec.width, spec.height) == (8, 48)
        written[result.path] = (probe, capture)
    # the validator's reproduction: the same Fitter settings on the written captures of a chunk
    # (probes sorted by path, chunk_size at a time) give the coefficients bit for bit
    ordered = sorted(written)
    for start in range(0, len(ordered), options.chunk_size):
        members = ordered[start : start + options.chunk_size]
        refits = fitter.fit_many([Environment.load(written[p][1]) for p in members])
        for path, refit in zip(members, refits):
            assert refit.bit_equal(written[path][0]), path


@pytest.mark.slow
def test_results_do_not_depend_on_jobs(tmp_path):
    src = box_scene(tmp_path)
    one = bake_stage(src, str(tmp_path / "j1" / "p.usda"), BakeOptions(**{**SMALL, "jobs": 1}))
    two = bake_stage(src, str(tmp_path / "j2" / "p.usda"), BakeOptions(**{**SMALL, "jobs": 2}))
    assert [p.path for p in one.probes] == [p.path for p in two.probes] and len(one.baked) >= 10
    for a, b in zip(one.probes, two.probes):
        assert a.probe.bit_equal(b.probe), a.path
    with open(tmp_path / "j1" / "p.usda") as f1, open(tmp_path / "j2" / "p.usda") as f2:
        assert f1.read() == f2.read()
    assert probe_seed(0, "/World/ProbeA") != probe_seed(0, "/World/ProbeB") != probe_seed(1, "/World/ProbeB")


@pytest.mark.slow
def test_failed_probes_are_reported_and_the_rest_written(tmp_path):
    src = box_scene(tmp_path)
    (tmp_path / "src" / "broken.exr").write_bytes(b"not an image at all")
    stage = Usd.Stage.Open(src)
    add_probe(stage, "/World/Inside", (0.2, 0.1, 0.0))
    add_probe(stage, "/World/Unreadable", (0, 4, 0), capture="./broken.exr")
    add_probe(stage, "/World/Missing", (0, 5, 0), capture="./nowhere.exr")
    add_probe(stage, "/World/FromFile", (0, 6, 0), capture="./sky.exr")
    stage.GetRootLayer().Save()
    out = str(tmp_path / "o" / "p.usda")
    report = bake_stage(src, out, BakeOptions(**SMALL))
    reasons = {p.path: p.reason for p in report.failed}
    assert set(reasons) == {"/World/Inside", "/World/Unreadable", "/World/Missing"}
    assert reasons["/World/Inside"].startswith("probe is inside geometry (no free position within")
    assert "broken.exr" in reasons["/World/Unreadable"]
    assert "@./nowhere.exr@ does not resolve" in reasons["/World/Missing"]
    assert report.exit_code == 1
    stage = Usd.Stage.Open(out)
    assert read_probe(stage.GetPrimAtPath("/World/FromFile")).extra["capture"] == "./p_captures/World/FromFile.exr"
    # the failed probe is not in the output layer, so nothing authors coefficients on it
    assert not Sdf.Layer.FindOrOpen(out).GetPrimAtPath("/World/Inside")
    assert not stage.GetPrimAtPath("/World/Inside").GetAttribute("shexp:p").HasAuthoredValue()
    # a file capture is the authored image, resampled to a cube
    fitted = Environment.load(str(tmp_path / "o" / "p_captures" / "World" / "FromFile.exr"))
    want = sky_function(cubemap.texel_directions(8))
    assert np.max(np.abs(fitted.data - want) / want) < 0.01

    strict = bake_stage(src, str(tmp_path / "s" / "p.usda"), BakeOptions(**{**SMALL, "strict": True}))
    assert strict.aborted and strict.exit_code == 1 and not os.path.exists(tmp_path / "s" / "p.usda")


# -- bad input through the CLI ----------------------------------------------------
def run_cli(capsys, *args) -> tuple[int, str, str]:
    code = main(["bake", *map(str, args)])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.slow
def test_cli_json_summary_and_exit_codes(tmp_path, capsys):
    src = box_scene(tmp_path)
    code, out, err = run_cli(capsys, src, "-o", tmp_path / "c" / "p.usda", "--capture-size", 8, "--supersample", 1,
                             "--fit-samples", 256, "--jobs", 0, "--json")
    summary = json.loads(out)
    assert code == 0 and summary["exit_code"] == 0
    assert summary["found"] == summary["baked"] == 10 and summary["failed"] == []
    assert summary["output"] == str(tmp_path / "c" / "p.usda") and summary["timings"]["total_s"] > 0
    assert os.path.isdir(summary["captures_dir"])


def test_cli_bad_inputs(tmp_path, capsys):
    garbage = tmp_path / "garbage.usda"
    garbage.write_text("#usda 1.0\n(\n this is not usda {{{\n")
    code, _, err = run_cli(capsys, garbage, "-o", tmp_path / "o.usda")
    assert code == 2 and "garbage.usda" in err and "cannot open the stage" in err

    empty = new_stage(str(tmp_path / "empty.usda"))
    empty.GetRootLayer().Save()
    code, _, err = run_cli(capsys, tmp_path / "empty.usda", "-o", tmp_path / "o.usda")
    assert code == 2 and "no probes found" in err

    src = box_scene(tmp_path)
    (tmp_path / "afile").write_text("")
    code, _, err = run_cli(capsys, src, "-o", tmp_path / "afile" / "o.usda")
    assert code == 2 and "cannot write the output layer" in err
    code, _, err = run_cli(capsys, src, "-o", src)
    assert code == 2 and "source layers are never modified" in err

    stage = new_stage(str(tmp_path / "nodome.usda"))
    add_dome(stage, "./missing_sky.exr")
    add_probe(stage, "/World/P", (0, 0, 0))
    stage.GetRootLayer().Save()
    code, _, err = run_cli(capsys, tmp_path / "nodome.usda", "-o", tmp_path / "o.usda")
    assert code == 2 and "missing_sky.exr" in err


@pytest.mark.slow
def test_missing_mesh_texture_warns_and_bakes(tmp_path):
    src = box_scene(tmp_path)
    stage = Usd.Stage.Open(src)
    from pxr import UsdShade

    mat = UsdShade.Material.Define(stage, "/World/Mat")
    shader = UsdShade.Shader.Define(stage, "/World/Mat/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(stage, "/World/Mat/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./no_such_texture.png")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(stage.GetPrimAtPath("/World/Box")).Bind(mat)
    stage.GetRootLayer().Save()
    report = bake_stage(src, str(tmp_path / "t" / "p.usda"), BakeOptions(**SMALL))
    assert report.exit_code == 0
    assert any("no_such_texture.png" in w for w in report.warnings)


def test_bake_input_errors_are_exceptions(tmp_path):
    with pytest.raises(BakeInputError, match="no such stage file"):
        bake_stage(str(tmp_path / "nope.usda"), str(tmp_path / "o.usda"))
    with pytest.raises(BakeInputError, match="alpha-range"):
        bake_stage(box_scene(tmp_path), str(tmp_path / "o.usda"), BakeOptions(alpha_range=(0.5, 0.2)))


def test_probe_position_is_read_at_the_bake_time(tmp_path):
    stage = new_stage(str(tmp_path / "t.usda"))
    op = UsdGeom.Xform.Define(stage, "/World/Moving").AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 0.0)
    op.Set(Gf.Vec3d(10, 0, 0), 10.0)
    stage.GetPrimAtPath("/World/Moving").ApplyAPI("ShExpLightProbeAPI")
    (site,), _ = find_probes(stage, Usd.TimeCode(2.5))
    assert site.position == (2.5, 0.0, 0.0)


# -- the shipped sample -------------------------------------------------------------
def test_committed_sample_matches_its_generator(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_courtyard", os.path.join(REPO, "samples", "make_courtyard.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.make_courtyard(str(tmp_path))
    committed = os.path.join(REPO, "samples", "courtyard")
    for name in ("courtyard.usda", os.path.join("assets", "planter.usda")):
        with open(os.path.join(committed, name)) as a, open(tmp_path / name) as b:
            assert a.read() == b.read(), name
    for name in (os.path.join("textures", "sky.exr"), os.path.join("textures", "paving.png")):
        a, b = (oiio.ImageBuf(os.path.join(root, name)) for root in (committed, str(tmp_path)))
        assert np.array_equal(a.get_pixels(oiio.FLOAT), b.get_pixels(oiio.FLOAT)), name
    sky = oiio.ImageInput.open(os.path.join(committed, "textures", "sky.exr"))
    assert (sky.spec().width, sky.spec().height, sky.spec().format) == (256, 128, oiio.HALF)
    sky.close()


@pytest.mark.slow
def test_sample_bakes(tmp_path):
    report = bake_stage(os.path.join(REPO, "samples", "courtyard", "courtyard.usda"), str(tmp_path / "p.usda"),
                        BakeOptions(**SMALL))
    # 3 authored probes and all 18 grid points: three were moved off geometry, none dropped
    assert report.exit_code == 0 and len(report.baked) == 21
    paths = {p.path for p in report.probes}
    assert {"/World/Probes/Centre", "/World/Probes/NearWall", "/World/Probes/Corner"} <= paths
    assert report.volumes["/World/ProbeVolume"] == {"grid": 18, "kept": 18, "moved": 3, "dropped": {}}
    assert all(p.mode == "raycast" for p in report.probes)
    # the grid point inside the fountain (a cylinder of radius 1 over y in [0, 0.6]) moved above it, clear by
    # the volume's clearance (0.3), by at most a quarter of the smallest spacing (2)
    fountain = next(p for p in report.probes if p.path == "/World/ProbeVolume/probe_01_00_01")
    assert fountain.moved_from == (0.0, 0.5, 0.0)
    x, y, z = fountain.position
    assert np.hypot(x, z) >= 1.3 - 1e-6 or y >= 0.9 - 1e-6
    assert np.linalg.norm(np.subtract(fountain.position, fountain.moved_from)) <= 0.5 + 1e-9
    record = Sdf.Layer.FindOrOpen(str(tmp_path / "p.usda")).customLayerData["usdShExp"]["moved"]
    assert tuple(record["/World/ProbeVolume/probe_01_00_01"]["authored"]) == (0.0, 0.5, 0.0)
    baked = Usd.Stage.Open(str(tmp_path / "p.usda"))
    xf = UsdGeom.Xformable(baked.GetPrimAtPath(fountain.path))
    np.testing.assert_allclose(xf.ComputeLocalToWorldTransform(0).ExtractTranslation(), fountain.position, atol=1e-9)


# -- chunks, incremental rebakes, interruptions, Dask ----------------------------------
FAST = dict(SMALL, bounces=0, chunk_size=2)


def capture_pixels(folder) -> dict[str, str]:
    """sha256 of every capture's half pixels, read with ImageInput (no image cache shared across tests).

    A file that cannot be read maps to a message with its size and OIIO's error, so a failure says what it saw.
    """
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            if not name.endswith(".exr"):
                continue  # the folder's manifest
            p = os.path.join(root, name)
            inp = oiio.ImageInput.open(p)
            pixels = inp.read_image(oiio.HALF) if inp is not None else None
            if inp is not None:
                inp.close()
            key = os.path.relpath(p, folder)
            if pixels is None:
                out[key] = f"unreadable: {os.path.getsize(p)} bytes: {oiio.geterror()}"
            else:
                out[key] = hashlib.sha256(np.ascontiguousarray(pixels).tobytes()).hexdigest()
    return out


def read_bytes(path) -> bytes:
    with open(path, "rb") as fh:
        return fh.read()


def test_sdf_writer_authors_what_write_probe_authors(tmp_path):
    from usd_shexp.model.probe import ShExpProbe
    from usd_shexp.usd.bake.journal import Baked
    from usd_shexp.usd.bake.layer import write_layer
    from usd_shexp.usd.probe_io import write_probe

    stage = new_stage(str(tmp_path / "s.usda"))
    add_probe(stage, "/World/P", (1, 2, 3))
    stage.GetRootLayer().Save()
    rng = np.random.default_rng(3)
    probe = ShExpProbe(p=rng.normal(size=(25, 3)).astype(np.float32), q=rng.normal(size=(8, 3)).astype(np.float32),
                       p_degree=4, q_degree=2, alpha_range=(0.25, 1.0), samples=256, seed=7, fit_error=0.125)
    out = str(tmp_path / "o" / "p.usda")
    os.makedirs(tmp_path / "o")
    write_layer(str(tmp_path / "s.usda"), out, {"version": "x"}, [
        Baked("/World/P", "f", "c", probe, "./c/P.exr"),
        Baked("/World/P/Gen", "g", "c", probe, "./c/G.exr", local_position=(0.5, 0.0, -1.0)),
    ])
    root = Sdf.Layer.CreateAnonymous()
    root.subLayerPaths.append(str(tmp_path / "s.usda"))
    ref = Usd.Stage.Open(root)
    probe.extra["capture"] = "./c/P.exr"
    write_probe(probe, ref.GetPrimAtPath("/World/P"))
    gen = UsdGeom.Xform.Define(ref, "/World/P/Gen")
    gen.AddTranslateOp().Set(Gf.Vec3d(0.5, 0.0, -1.0))
    probe.extra["capture"] = "./c/G.exr"
    write_probe(probe, gen.GetPrim())
    got_layer, want_layer = Sdf.Layer.FindOrOpen(out), root
    for path in ("/World/P", "/World/P/Gen"):
        got, want = got_layer.GetPrimAtPath(path), want_layer.GetPrimAtPath(path)
        assert (got.specifier, got.typeName) == (want.specifier, want.typeName), path
        assert got.GetInfo("apiSchemas") == want.GetInfo("apiSchemas")
        assert sorted(got.attributes.keys()) == sorted(want.attributes.keys()), path
        for name in want.attributes.keys():
            a, b = got.attributes[name], want.attributes[name]
            assert (a.typeName, a.variability, a.custom, a.default) == (b.typeName, b.variability, b.custom, b.default), name
            assert a.GetInfo("colorSpace") == b.GetInfo("colorSpace"), name
        assert dict(got.customData)["usdShExp"]["fingerprint"] in ("f", "g")
    composed = Usd.Stage.Open(out)
    for path in ("/World/P", "/World/P/Gen"):
        assert read_probe(composed.GetPrimAtPath(path)).bit_equal(probe)
    np.testing.assert_allclose(
        UsdGeom.Xformable(composed.GetPrimAtPath("/World/P/Gen")).ComputeLocalToWorldTransform(0).ExtractTranslation(),
        (1.5, 2.0, 2.0))


@pytest.mark.slow
def test_incremental_rebakes_and_interruptions_match_a_full_bake(tmp_path):
    """Ctrl-C mid-bake writes nothing; --incremental finishes it, re-uses unchanged chunks, and
    every result is byte-identical to a full bake of the same stage."""
    from usd_shexp.usd.bake.journal import journal_dir

    src = box_scene(tmp_path)
    clean = bake_stage(src, str(tmp_path / "a" / "p.usda"), BakeOptions(**FAST))
    assert clean.exit_code == 0 and clean.chunks == 5  # 10 probes, 2 per chunk

    out = str(tmp_path / "b" / "p.usda")

    def interrupt(result, done, total):
        if done == 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        bake_stage(src, out, BakeOptions(**FAST), progress=interrupt)
    assert not os.path.exists(out)
    assert len(os.listdir(journal_dir(out))) == 2  # the two finished chunks
    resumed = bake_stage(src, out, BakeOptions(**FAST, incremental=True))
    assert resumed.exit_code == 0 and resumed.chunks_run == 3
    assert sum(p.reused == "coefficients" for p in resumed.probes) == 4
    assert read_bytes(out) == read_bytes(tmp_path / "a" / "p.usda")
    assert not os.path.exists(journal_dir(out))  # consumed by the final write

    again = bake_stage(src, out, BakeOptions(**FAST, incremental=True))
    assert again.chunks_run == 0 and all(p.reused == "coefficients" for p in again.probes)
    assert read_bytes(out) == read_bytes(tmp_path / "a" / "p.usda")

    # move one probe: only its chunk runs; its chunk-mate is refitted from its capture
    stage = Usd.Stage.Open(src)
    UsdGeom.Xformable(stage.GetPrimAtPath("/World/ProbeB")).GetOrderedXformOps()[0].Set(Gf.Vec3d(2.5, 0.7, -1))
    stage.GetRootLayer().Save()
    moved = bake_stage(src, out, BakeOptions(**FAST, incremental=True))
    reused = {p.path: p.reused for p in moved.probes}
    assert moved.chunks_run == 1 and reused["/World/ProbeB"] is None and list(reused.values()).count("capture") == 1
    assert list(reused.values()).count("coefficients") == 8
    fresh = bake_stage(src, str(tmp_path / "c" / "p.usda"), BakeOptions(**FAST))
    assert read_bytes(out) == read_bytes(tmp_path / "c" / "p.usda")
    assert capture_pixels(tmp_path / "b" / "p_captures") == capture_pixels(tmp_path / "c" / "p_captures")
    assert fresh.probes[1].path == "/World/ProbeB" and not fresh.probes[1].probe.bit_equal(clean.probes[1].probe)


@pytest.mark.slow
def test_a_killed_worker_stops_the_bake_and_incremental_resumes(tmp_path):
    import multiprocessing
    import signal

    from usd_shexp.commands.bake import summary

    src = box_scene(tmp_path)
    out = str(tmp_path / "k" / "p.usda")

    def kill_workers(result, done, total):
        if done == 1:
            for child in multiprocessing.active_children():
                os.kill(child.pid, signal.SIGKILL)

    report = bake_stage(src, out, BakeOptions(**{**FAST, "jobs": 1}), progress=kill_workers)
    assert report.aborted and report.exit_code == 1 and "worker process died" in report.interrupted
    assert not os.path.exists(out)
    line = summary(report, incremental=False)  # the CLI's last line: why nothing was written
    assert "--strict" not in line and line.endswith("nothing written (a worker was lost; finished chunks are "
                                                    "journaled: rerun with --incremental)"), line
    resumed = bake_stage(src, out, BakeOptions(**{**FAST, "jobs": 1, "incremental": True}))
    assert resumed.exit_code == 0 and sum(p.reused == "coefficients" for p in resumed.probes) >= 2
    clean = bake_stage(src, str(tmp_path / "a" / "p.usda"), BakeOptions(**FAST))
    assert read_bytes(out) == read_bytes(tmp_path / "a" / "p.usda")
    assert [p.path for p in clean.probes] == [p.path for p in resumed.probes]


@pytest.mark.slow
def test_dask_cluster_bake_is_identical_to_a_local_bake(tmp_path):
    distributed = pytest.importorskip("distributed")
    src = box_scene(tmp_path)
    local = bake_stage(src, str(tmp_path / "local" / "p.usda"), BakeOptions(**{**FAST, "chunk_size": 3}))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, local_directory=str(tmp_path / "dask")) as cluster:
        farm = bake_stage(src, str(tmp_path / "farm" / "p.usda"),
                          BakeOptions(**{**FAST, "chunk_size": 3, "scheduler": cluster.scheduler_address}))
    assert farm.exit_code == 0 and local.exit_code == 0 and farm.chunks_run == 4
    assert read_bytes(tmp_path / "farm" / "p.usda") == read_bytes(tmp_path / "local" / "p.usda")
    assert capture_pixels(tmp_path / "farm" / "p_captures") == capture_pixels(tmp_path / "local" / "p_captures")
    for a, b in zip(local.probes, farm.probes):
        assert a.probe.bit_equal(b.probe), a.path


@pytest.mark.slow
def test_cli_incremental_scheduler_and_chunk_options(tmp_path, capsys):
    src = box_scene(tmp_path)
    args = ("--capture-size", 8, "--supersample", 1, "--fit-samples", 256, "--bounces", 0, "--jobs", 0, "--chunk-size", 4)
    code, out, _ = run_cli(capsys, src, "-o", tmp_path / "c" / "p.usdc", *args, "--json")
    assert code == 0 and json.loads(out)["chunks"] == {"total": 3, "run": 3}
    code, out, _ = run_cli(capsys, src, "-o", tmp_path / "c" / "p.usdc", *args, "--incremental", "--json")
    summary = json.loads(out)
    assert code == 0 and summary["chunks"]["run"] == 0 and summary["reused"]["coefficients"] == 10
    code, _, err = run_cli(capsys, src, "-o", tmp_path / "d" / "p.usda", *args, "--scheduler", "tcp://127.0.0.1:9")
    assert code == 2 and "tcp://127.0.0.1:9" in err
    code, _, err = run_cli(capsys, src, "-o", tmp_path / "d" / "p.usda", "--chunk-size", 0)
    assert code == 2 and "--chunk-size" in err
