"""usd-shexp's UsdValidation checks: every one fires on a stage built to break it, none on a good stage.

Both routes are exercised on real stages: the plain check functions
(:func:`usd_shexp.usd.validators.check_stage`) and OpenUSD's registry, which
must find the Python plugin through plugins/plugInfo.json, import it lazily
and run it from a ``UsdValidation.ValidationContext`` by keyword.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Plug, Sdf, Usd, UsdGeom, UsdValidation, Vt

from usd_shexp.model.probe import ShExpProbe
from usd_shexp.usd import validators as v
from usd_shexp.usd.probe_io import (
    ALPHA_RANGE,
    CAPTURE,
    LEGACY_SPLIT_SUM,
    LIGHT_ANGLES,
    LIGHT_DIRECTIONS,
    LIGHT_POWERS,
    P,
    P_DEGREE,
    Q,
    VOLUME_SPACING,
    names,
    write_probe,
)

REPO = Path(__file__).resolve().parent.parent
PLUGIN_DIR = REPO / "plugins" / "shexpValidators"


#: Two probe lights: a sun-like one (powers of HDRI suns reach 1e4-1e5) and a dim one; unit directions.
GOOD_LIGHTS = np.array([[0.6, 0.8, 0.0, 2.0e4, 1.8e4, 1.5e4, 0.53], [0.0, 0.0, -1.0, 0.5, 0.5, 0.25, 9.0]], np.float32)


def good_probe(seed: int = 0) -> ShExpProbe:
    """Plausible coefficients: log PQ around log 0.5, small higher bands; two lights."""
    rng = np.random.default_rng(seed)
    p = 0.05 * rng.standard_normal((25, 3))
    p[0] = math.log(0.5) * 2.0 * math.sqrt(math.pi)  # Y00 = 1 / (2 sqrt(pi))
    return ShExpProbe(p=p, q=0.02 * rng.standard_normal((8, 3)), samples=512, seed=seed, lights=GOOD_LIGHTS)


def good_stage(folder: Path, capture: str | None = None) -> Usd.Stage:
    """A Y-up stage with one authored probe and one probe volume on a Cube; no problems."""
    stage = Usd.Stage.CreateNew(str(folder / "good.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    probe = UsdGeom.Xform.Define(stage, "/World/Probe")
    probe.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.0, 0.0))
    write_probe(good_probe(), probe.GetPrim())
    if capture:
        probe.GetPrim().GetAttribute(CAPTURE).Set(Sdf.AssetPath(capture))
    volume = UsdGeom.Cube.Define(stage, "/World/Volume")
    volume.CreateSizeAttr(2.0)
    volume.CreatePurposeAttr(UsdGeom.Tokens.guide)  # a region, not geometry (as in samples/courtyard)
    volume.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-1, -1, -1), Gf.Vec3f(1, 1, 1)]))
    volume.GetPrim().ApplyAPI(v.VOLUME_API)
    volume.GetPrim().CreateAttribute(VOLUME_SPACING, Sdf.ValueTypeNames.Float3).Set(Gf.Vec3f(0.5, 0.5, 0.5))
    stage.Save()
    return stage


def registry_findings(stage, keyword: str = v.KEYWORD) -> list[tuple[str, str, str | None, str]]:
    """(error name, prim, attribute, severity) from OpenUSD's ValidationContext by keyword."""
    out = []
    for error in UsdValidation.ValidationContext([keyword], False).Validate(stage):
        site = error.GetSites()[0]
        if site.IsProperty():
            prim, attr = str(site.GetProperty().GetPrimPath()), site.GetProperty().GetName()
        else:
            prim, attr = str(site.GetPrim().GetPath()), None
        out.append((error.GetName(), prim, attr, str(error.GetType()).rsplit(".", 1)[-1]))
    return sorted(out)


def direct_findings(stage, geometry: bool = False):
    return sorted((f.name, f.prim, f.attribute, f.severity) for f in v.check_stage(stage, geometry=geometry))


# -- the plugin as OpenUSD sees it ------------------------------------------------------
def test_plugin_info_declares_exactly_the_catalogue():
    info = json.loads((PLUGIN_DIR / "plugInfo.json").read_text())
    (plugin,) = info["Plugins"]
    assert plugin["Type"] == "python" and plugin["Name"] == v.PLUGIN_NAME
    declared = plugin["Info"]["Validators"]
    assert set(declared) == {c.name for c in v.CHECKS}
    for check in v.CHECKS:
        entry = declared[check.name]
        assert entry["keywords"] == [check.keyword]
        assert entry.get("schemaTypes", []) == ([v.SCHEMA_TYPES[check.schema]] if check.schema else [])
        assert entry["doc"].startswith(check.doc) and all(e in entry["doc"] for e in check.errors)
    # the root plugInfo.json (the one folder on PXR_PLUGINPATH_NAME) includes this folder
    root = Plug.Registry().GetPluginWithName(v.PLUGIN_NAME)
    assert root is not None and root.isPythonModule
    assert Path(root.resourcePath).resolve() == PLUGIN_DIR.resolve()


def test_registry_finds_and_loads_the_python_validators():
    registry = UsdValidation.ValidationRegistry()
    by_keyword = sorted(m.name for m in registry.GetValidatorMetadataForKeyword(v.KEYWORD))
    assert by_keyword == sorted(c.validator_name for c in v.CHECKS if c.keyword == v.KEYWORD)
    assert [m.name for m in registry.GetValidatorMetadataForKeyword(v.GEOMETRY_KEYWORD)] == [
        f"{v.PLUGIN_NAME}:ProbeInsideGeometry"
    ]
    for check in v.CHECKS:
        validator = registry.GetOrLoadValidatorByName(check.validator_name)
        assert validator is not None and registry.HasValidator(check.validator_name)
        assert list(validator.GetMetadata().GetSchemaTypes()) == (
            [v.SCHEMA_TYPES[check.schema]] if check.schema else []
        )
        assert len(validator.GetFixers()) == (1 if check.fix else 0)


# -- quiet on a good stage ---------------------------------------------------------------
def test_good_stage_has_no_findings(tmp_path):
    stage = good_stage(tmp_path)
    assert direct_findings(stage, geometry=True) == []
    assert registry_findings(stage) == []
    assert registry_findings(stage, v.GEOMETRY_KEYWORD) == []


# -- every check fires on a stage built to break it ----------------------------------------
def _set_p(stage, values):
    stage.GetPrimAtPath("/World/Probe").GetAttribute(P).Set(Vt.Vec3fArray.FromNumpy(np.asarray(values, np.float32)))


def _break_not_xformable(stage):
    scope = stage.DefinePrim("/World/Looks", "Scope")
    scope.AddAppliedSchema(v.LIGHT_PROBE_API)  # no data either, so it is also "not baked"
    return ("ShExpApiNotXformable", "/World/Looks", None, "Error"), {"ShExpNotBaked"}


def _break_not_baked(stage):
    prim = stage.GetPrimAtPath("/World/Probe")
    prim.GetAttribute(P).Set(Vt.Vec3fArray())
    prim.GetAttribute(Q).Set(Vt.Vec3fArray())
    return ("ShExpNotBaked", "/World/Probe", P, "Warn"), set()


def _break_count(stage):
    _set_p(stage, good_probe().p[:16])
    return ("ShExpCoefficientCount", "/World/Probe", P, "Error"), set()


def _break_type(stage):
    """As a hand edit would: in the layer, below the schema-aware Usd API."""
    layer = stage.GetRootLayer()
    spec = layer.GetPrimAtPath("/World/Probe")
    for name, type_name, value in ((P, Sdf.ValueTypeNames.FloatArray, Vt.FloatArray([0.5] * 74)),  # not RGB triples
                                   (ALPHA_RANGE, Sdf.ValueTypeNames.Float, 0.5)):  # a scalar for a float2
        spec.RemoveProperty(spec.properties[name])
        Sdf.AttributeSpec(spec, name, type_name).default = value
    return ("ShExpCoefficientCount", "/World/Probe", P, "Error"), {"ShExpInvalidAlphaRange"}


def _break_nan(stage):
    p = good_probe().p.copy()
    p[7, 1] = np.nan
    _set_p(stage, p)
    return ("ShExpNonFiniteCoefficient", "/World/Probe", P, "Error"), set()


def _break_alpha(stage):
    stage.GetPrimAtPath("/World/Probe").GetAttribute(ALPHA_RANGE).Set(Gf.Vec2f(0.8, 0.3))
    return ("ShExpInvalidAlphaRange", "/World/Probe", ALPHA_RANGE, "Error"), set()


def _break_lobe(stage):
    stage.GetPrimAtPath("/World/Probe").GetAttribute(names.P_LOBE).Set(Gf.Vec4f(np.nan, 2.0, 0.4, 1.0))
    return ("ShExpModelConstant", "/World/Probe", names.P_LOBE, "Error"), set()


def _break_attenuation(stage):
    stage.GetPrimAtPath("/World/Probe").GetAttribute(names.Q_ATTENUATION).Set(-0.1)
    return ("ShExpModelConstant", "/World/Probe", names.Q_ATTENUATION, "Error"), set()


def _break_float32(stage):
    p = good_probe().p.copy()
    p[0] = 400.0  # log PQ = 400 Y00 = 112.8 > log(float32 max) = 88.7
    _set_p(stage, p)
    return ("ShExpFloat32Range", "/World/Probe", P, "Error"), set()


def _break_float16(stage):
    p = good_probe().p.copy()
    p[0] = 45.0  # log PQ ~ 12.7 > log(65504) = 11.09, far inside float32
    _set_p(stage, p)
    return ("ShExpFloat16Range", "/World/Probe", P, "Warn"), set()


def _set_light(stage, name, index, value):
    attr = stage.GetPrimAtPath("/World/Probe").GetAttribute(name)
    values = np.array(attr.Get(), np.float32)
    values[index] = value
    attr.Set(Vt.Vec3fArray.FromNumpy(values))


def _break_light_count(stage):
    attr = stage.GetPrimAtPath("/World/Probe").GetAttribute(LIGHT_POWERS)
    attr.Set(attr.Get()[:1])  # two directions, one power
    return ("ShExpLightCount", "/World/Probe", LIGHT_POWERS, "Error"), set()


def _break_light_type(stage):
    """float[] where vector3f[] belongs, in the layer (as a tool without the schema might author it)."""
    spec = stage.GetRootLayer().GetPrimAtPath("/World/Probe")
    spec.RemoveProperty(spec.properties[LIGHT_DIRECTIONS])
    Sdf.AttributeSpec(spec, LIGHT_DIRECTIONS, Sdf.ValueTypeNames.FloatArray).default = Vt.FloatArray([0.0, 0.0, 1.0] * 2)
    return ("ShExpLightCount", "/World/Probe", LIGHT_DIRECTIONS, "Error"), set()


def _break_light_nan_direction(stage):
    _set_light(stage, LIGHT_DIRECTIONS, 1, (0.0, np.nan, -1.0))
    return ("ShExpNonFiniteLight", "/World/Probe", LIGHT_DIRECTIONS, "Error"), set()


def _break_light_inf_power(stage):
    _set_light(stage, LIGHT_POWERS, 0, (np.inf, 1.0, 1.0))
    return ("ShExpNonFiniteLight", "/World/Probe", LIGHT_POWERS, "Error"), set()


def _break_light_not_unit(stage):
    _set_light(stage, LIGHT_DIRECTIONS, 0, (0.6, 0.8, 0.05))  # length 1.00125: just outside 1e-3
    return ("ShExpLightNotUnit", "/World/Probe", LIGHT_DIRECTIONS, "Error"), set()


def _break_light_negative_power(stage):
    _set_light(stage, LIGHT_POWERS, 1, (0.5, -0.01, 0.25))
    return ("ShExpNegativeLightPower", "/World/Probe", LIGHT_POWERS, "Error"), set()


def _break_light_angle(stage):
    attr = stage.GetPrimAtPath("/World/Probe").GetAttribute(LIGHT_ANGLES)
    values = np.array(attr.Get(), np.float32)
    values[1] = 200.0  # more than a hemisphere across
    attr.Set(Vt.FloatArray.FromNumpy(values))
    return ("ShExpLightAngle", "/World/Probe", LIGHT_ANGLES, "Error"), set()


def _break_light_angle_count(stage):
    attr = stage.GetPrimAtPath("/World/Probe").GetAttribute(LIGHT_ANGLES)
    attr.Set(attr.Get()[:1])  # two lights, one angle
    return ("ShExpLightCount", "/World/Probe", LIGHT_ANGLES, "Error"), set()


def _break_light_color_space(stage):
    stage.GetPrimAtPath("/World/Probe").GetAttribute(LIGHT_POWERS).SetColorSpace("no_such_space")
    return ("ShExpUnknownColorSpace", "/World/Probe", LIGHT_POWERS, "Error"), set()


def _break_capture(stage):
    stage.GetPrimAtPath("/World/Probe").GetAttribute(CAPTURE).Set(Sdf.AssetPath("./missing_capture.exr"))
    return ("ShExpUnresolvableCapture", "/World/Probe", CAPTURE, "Error"), set()


def _break_splitsum(stage):
    attr = stage.GetPrimAtPath("/World/Probe").CreateAttribute(LEGACY_SPLIT_SUM, Sdf.ValueTypeNames.Asset)
    attr.Set(Sdf.AssetPath("./missing_splitsum.exr"))
    return ("ShExpUnresolvableSplitSum", "/World/Probe", LEGACY_SPLIT_SUM, "Error"), set()


def _break_color_space(stage):
    stage.GetPrimAtPath("/World/Probe").GetAttribute(P).SetColorSpace("no_such_space")
    return ("ShExpUnknownColorSpace", "/World/Probe", P, "Error"), set()


def _break_volume_target(stage):
    xf = UsdGeom.Xform.Define(stage, "/World/XformVolume").GetPrim()
    xf.AddAppliedSchema(v.VOLUME_API)
    return ("ShExpVolumeNotBoundable", "/World/XformVolume", None, "Error"), set()


def _break_volume_bounds(stage):
    mesh = UsdGeom.Mesh.Define(stage, "/World/EmptyVolume")
    mesh.GetPrim().ApplyAPI(v.VOLUME_API)
    return ("ShExpVolumeEmptyBounds", "/World/EmptyVolume", None, "Error"), set()


def _break_volume_spacing(stage):
    stage.GetPrimAtPath("/World/Volume").GetAttribute(VOLUME_SPACING).Set(Gf.Vec3f(0.5, 0.0, 0.5))
    return ("ShExpVolumeInvalidSpacing", "/World/Volume", VOLUME_SPACING, "Error"), set()


def _break_volume_count(stage):
    stage.GetPrimAtPath("/World/Volume").GetAttribute(VOLUME_SPACING).Set(Gf.Vec3f(0.05, 0.05, 0.05))
    return ("ShExpVolumeTooManyProbes", "/World/Volume", VOLUME_SPACING, "Error"), set()  # 41^3 > 4096


def _break_volume_overflow(stage):
    """A huge extent over a tiny spacing: 2e20 points per axis overflows int64 unless counted exactly."""
    prim = stage.GetPrimAtPath("/World/Volume")
    prim.GetAttribute(VOLUME_SPACING).Set(Gf.Vec3f(1e-20, 1e-20, 1e-20))
    prim.CreateAttribute(v.VOLUME_MAX_PROBES, Sdf.ValueTypeNames.Int).Set(2**31 - 1)  # the stage allows anything
    return ("ShExpVolumeTooManyProbes", "/World/Volume", VOLUME_SPACING, "Error"), set()


def _break_position(stage):
    UsdGeom.Xformable(stage.GetPrimAtPath("/World/Probe")).GetOrderedXformOps()[0].Set(Gf.Vec3d(float("nan"), 1, 0))
    return ("ShExpNonFinitePosition", "/World/Probe", None, "Error"), set()


def _truncated_exr(path: Path, width: int, height: int) -> str:
    from usd_shexp.envmap.environment import Environment

    data = np.full((height, width, 3), 0.5, np.float32)
    data += np.linspace(0, 1, width, dtype=np.float32)[None, :, None]  # not constant: compresses less
    Environment.from_latlong(data).save(str(path))
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) * 2 // 3])  # a copy cut short, as by a full disk
    return path.name


def _break_damaged_capture(stage):
    folder = Path(stage.GetRootLayer().realPath).parent
    name = _truncated_exr(folder / "capture.exr", 64, 32)
    stage.GetPrimAtPath("/World/Probe").GetAttribute(CAPTURE).Set(Sdf.AssetPath(f"./{name}"))
    return ("ShExpDamagedCapture", "/World/Probe", CAPTURE, "Error"), set()


def _add_dome(stage, texture: str):
    from pxr import UsdLux

    dome = UsdLux.DomeLight.Define(stage, "/World/Sky")
    dome.CreateTextureFileAttr(Sdf.AssetPath(texture))
    dome.CreateTextureFormatAttr(UsdLux.Tokens.latlong)


def _break_dome_damaged(stage):
    folder = Path(stage.GetRootLayer().realPath).parent
    _add_dome(stage, "./" + _truncated_exr(folder / "dome.exr", 64, 32))
    return ("ShExpDomeTextureUnreadable", "/World/Sky", "inputs:texture:file", "Error"), set()


def _break_dome_square(stage):
    import OpenImageIO as oiio

    folder = Path(stage.GetRootLayer().realPath).parent

    buf = oiio.ImageBuf(np.ones((16, 16, 3), np.float32))  # 16 x 16: a square "lat-long", as McUsd authors
    assert buf.write(str(folder / "square.exr"))
    _add_dome(stage, "./square.exr")
    return ("ShExpDomeNotLatLong", "/World/Sky", "inputs:texture:file", "Warn"), set()


BREAKERS = [
    _break_not_xformable, _break_not_baked, _break_count, _break_type, _break_nan, _break_alpha, _break_float32,
    _break_float16, _break_capture, _break_splitsum, _break_color_space, _break_volume_target,
    _break_volume_bounds, _break_volume_spacing, _break_volume_count, _break_volume_overflow, _break_position,
    _break_damaged_capture, _break_dome_damaged, _break_dome_square, _break_light_count, _break_light_type,
    _break_light_nan_direction, _break_light_inf_power, _break_light_not_unit, _break_light_negative_power,
    _break_light_angle, _break_light_angle_count, _break_light_color_space, _break_lobe, _break_attenuation,
]


@pytest.mark.parametrize("breaker", BREAKERS, ids=lambda f: f.__name__[len("_break_"):])
def test_each_check_fires_where_it_should(tmp_path, breaker):
    stage = good_stage(tmp_path)
    (name, prim, attr, usd_severity), also = breaker(stage)
    severity = {"Error": "error", "Warn": "warning"}[usd_severity]
    direct = direct_findings(stage)
    assert (name, prim, attr, severity) in direct
    assert {n for n, *_ in direct} <= {name} | also, direct
    via_usd = registry_findings(stage)
    assert (name, prim, attr, usd_severity) in via_usd
    assert len(via_usd) == len(direct)
    found = next(f for f in v.check_stage(stage) if f.name == name)
    assert prim in str(found) and (attr is None or attr in str(found))


def test_probe_inside_geometry_only_behind_its_flag(tmp_path):
    stage = good_stage(tmp_path)
    box = UsdGeom.Cube.Define(stage, "/World/Box")  # a closed box around the probe at (0, 1, 0)
    box.CreateSizeAttr(1.0)
    box.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.2, 0.0))
    assert direct_findings(stage) == []
    assert registry_findings(stage) == []
    expected = [("ShExpProbeInsideGeometry", "/World/Probe", None, "error")]
    assert direct_findings(stage, geometry=True) == expected
    assert registry_findings(stage, v.GEOMETRY_KEYWORD) == [("ShExpProbeInsideGeometry", "/World/Probe", None, "Error")]
    box.AddTranslateOp(opSuffix="away").Set(Gf.Vec3d(5.0, 0.0, 0.0))  # probe now outside the box
    assert direct_findings(stage, geometry=True) == []


def test_inside_geometry_uses_the_back_face_rule_in_a_closed_room():
    """In the single-sided room sample only the probe in the solid box and the one behind a wall are inside."""
    stage = Usd.Stage.Open(str(REPO / "samples" / "rooms" / "room_single.usda"))
    found = v.check_inside_geometry(stage)
    assert sorted(f.prim for f in found) == ["/World/Probes/InBox", "/World/Probes/InWall"]
    assert all(f.name == "ShExpProbeInsideGeometry" and "back face" in f.message for f in found)
    double = Usd.Stage.Open(str(REPO / "samples" / "rooms" / "room_double.usda"))
    assert [f.prim for f in v.check_inside_geometry(double)] == ["/World/Probes/InBox"]


# -- the numbers behind the shader-range check --------------------------------------------
def test_log_radiance_extent_of_a_constant_probe_is_its_closed_form():
    p = np.zeros((25, 3))
    p[0] = [2.0, -3.0, 5.0]
    lo, hi = v.log_radiance_extent(ShExpProbe(p=p, q=np.zeros((8, 3))))
    y00 = 1.0 / (2.0 * math.sqrt(math.pi))  # g_0(alpha) = 1 for every alpha
    assert lo == pytest.approx(-3.0 * y00, rel=1e-6) and hi == pytest.approx(5.0 * y00, rel=1e-6)
    probe = good_probe(3)
    views = __import__("usd_shexp.qa.protocol", fromlist=["qa"]).sphere_views(v.RANGE_RESOLUTION)
    direct = np.concatenate([probe.log_radiance(views.n, views.v, np.full(len(views.n), a)) for a in np.linspace(0.25, 1.0, 4)])
    assert v.log_radiance_extent(probe) == pytest.approx((direct.min(), direct.max()), rel=1e-12)
    assert v.LOG_RANGE["float16"] == pytest.approx((math.log(2.0**-14), math.log(65504.0)))


def test_degrees_from_lengths():
    assert v.degrees_from_lengths(25, 8) == (4, 2)
    assert v.degrees_from_lengths(16, 3) == (3, 1)
    assert v.degrees_from_lengths(24, 8) is None and v.degrees_from_lengths(25, 7) is None
    assert v.degrees_from_lengths(0, 0) is None


# -- fixers ---------------------------------------------------------------------------------
def test_degree_fixer_direct_and_through_usd_validation(tmp_path):
    stage = good_stage(tmp_path)
    _set_p(stage, good_probe().p[:16])  # a degree-3 array under pDegree = 4
    stage.Save()
    (finding,) = v.check_stage(stage)
    assert finding.name == "ShExpCoefficientCount" and finding.fixable
    # through UsdValidation's fixer, into a new layer over the stage (ApplyFix saves the edit target)
    source_text = (tmp_path / "good.usda").read_text()
    fixes = Sdf.Layer.CreateNew(str(tmp_path / "fixes.usda"))
    fixes.subLayerPaths.append("./good.usda")
    over = Usd.Stage.Open(fixes)
    (error,) = UsdValidation.ValidationContext([v.KEYWORD], False).Validate(over)
    (fixer,) = error.GetFixers()
    target = Usd.EditTarget(fixes)
    assert fixer.CanApplyFix(error, target)
    assert fixer.ApplyFix(error, target)
    assert over.GetPrimAtPath("/World/Probe").GetAttribute(P_DEGREE).Get() == 3
    assert Sdf.Layer.OpenAsAnonymous(str(tmp_path / "fixes.usda")).GetAttributeAtPath(
        "/World/Probe.shexp:pDegree"
    ).default == 3
    assert (tmp_path / "good.usda").read_text() == source_text
    assert v.check_stage(over) == []
    # an unfixable length (24 is no (L+1)^2) is reported as not fixable
    _set_p(stage, good_probe().p[:24])
    (finding,) = [f for f in v.check_stage(stage) if f.attribute == P]
    assert not finding.fixable and not v.apply_fixes(stage, [finding])


def test_a_fresh_process_loads_the_plugin_lazily_as_usdchecker_would(tmp_path):
    """Nothing imports usd_shexp.usd.validators: OpenUSD's Plug must import it when a validator is asked for."""
    import os
    import subprocess
    import sys

    stage = good_stage(tmp_path)
    _set_p(stage, good_probe().p[:16])
    stage.Save()
    script = (
        "import sys, json\n"
        "from usd_shexp.plugins import register_plugins\n"
        "register_plugins()\n"
        "from pxr import Usd, UsdValidation\n"
        "before = 'usd_shexp.usd.validators' in sys.modules\n"
        f"stage = Usd.Stage.Open({str(tmp_path / 'good.usda')!r})\n"
        "errors = UsdValidation.ValidationContext(['ShExp'], False).Validate(stage)\n"
        "print(json.dumps({'before': before, 'after': 'usd_shexp.usd.validators' in sys.modules,\n"
        "                  'errors': [e.GetIdentifier() for e in errors]}))\n"
    )
    env = {k: val for k, val in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    out = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result == {
        "before": False,
        "after": True,
        "errors": [f"{v.PLUGIN_NAME}:ProbeCoefficients.ShExpCoefficientCount"],
    }


def test_log_radiance_extent_covers_the_tail_factor_and_its_product():
    """With a tail block the shader also takes exp(log T) and computes PQ T: they count for overflow
    (closed form for constant terms); their underflow only drops the tail term, so the min is log PQ's."""
    y00 = 1.0 / (2.0 * math.sqrt(math.pi))
    p = np.zeros((25, 3))
    p[0] = 150.0  # log PQ = 42.3: inside float32 alone
    t = np.zeros((9, 3))
    t[0] = [200.0, -10.0, 0.0]  # log T = 56.4 (g_0 = 1): inside float32 alone, PQ T is not
    probe = ShExpProbe(p=p, q=np.zeros((8, 3)), t=t, t_degree=2, attenuation=(0.25, 0.1, 0.0))
    lo, hi = v.log_radiance_extent(probe)
    assert hi == pytest.approx(350.0 * y00, rel=1e-6) and lo == pytest.approx(150.0 * y00, rel=1e-6)
    assert hi > v.LOG_RANGE["float32"][1] > 150.0 * y00


def test_lights_within_tolerance_pass_and_do_not_enter_the_shader_range(tmp_path):
    """A light's power is a plain factor, not an exponent: a sun of 1e30 (far past float16, near float32's
    top) leaves log_radiance_extent and the range check alone; a direction 0.9995 long is within 1e-3."""
    bright = good_probe()
    bright.lights = np.array([[0.0, 0.9995, 0.0, 1e30, 1e30, 1e30]], np.float32)
    assert v.log_radiance_extent(bright) == v.log_radiance_extent(ShExpProbe(p=bright.p, q=bright.q))
    stage = good_stage(tmp_path)
    write_probe(bright, stage.GetPrimAtPath("/World/Probe"))
    stage.Save()
    assert direct_findings(stage) == [] and registry_findings(stage) == []
    _break_float16(stage)  # the range check still runs on a probe with lights
    assert direct_findings(stage) == [("ShExpFloat16Range", "/World/Probe", P, "warning")]


def test_a_probe_without_light_attributes_passes(tmp_path):
    """Probes baked before lights existed: neither attribute authored (the schema's [] fallbacks)."""
    stage = good_stage(tmp_path)
    prim = stage.GetPrimAtPath("/World/Probe")
    assert prim.RemoveProperty(LIGHT_ANGLES)  # baked before lights had an angle: point lights, fine
    stage.Save()
    assert len(prim.GetAttribute(LIGHT_ANGLES).Get()) == 0 and len(prim.GetAttribute(LIGHT_POWERS).Get()) > 0
    assert direct_findings(stage) == [] and registry_findings(stage) == []
    assert prim.RemoveProperty(LIGHT_DIRECTIONS) and prim.RemoveProperty(LIGHT_POWERS)
    stage.Save()
    assert len(prim.GetAttribute(LIGHT_POWERS).Get()) == 0
    assert direct_findings(stage) == [] and registry_findings(stage) == []


def test_a_tail_factor_past_float16_alone_is_a_float16_warning(tmp_path):
    """A half-float shader takes exp(log T) too: a tail whose exponent passes log(65504) = 11.09 while
    log PQ stays near log 0.5 is a float16 warning (and no float32 error: 25.4 < 88.7)."""
    y00 = 1.0 / (2.0 * math.sqrt(math.pi))
    base = good_probe()
    t = np.zeros((4, 3))
    t[0] = 12.0 / y00  # log T = 12 (g_0 = 1), PQ T: 12 + log 0.5
    probe = ShExpProbe(p=base.p, q=base.q, t=t, t_degree=1, attenuation=(0.25, 0.1, 0.0), samples=512,
                       lights=GOOD_LIGHTS)
    lo, hi = v.log_radiance_extent(probe)
    assert hi == pytest.approx(12.0, rel=1e-6) and lo < 0.0
    stage = good_stage(tmp_path)
    write_probe(probe, stage.GetPrimAtPath("/World/Probe"))
    stage.Save()
    assert direct_findings(stage) == [("ShExpFloat16Range", "/World/Probe", P, "warning")]
    t[0] = 9.0 / y00  # log T = 9: inside float16 as well
    write_probe(ShExpProbe(p=base.p, q=base.q, t=t, t_degree=1, attenuation=(0.25, 0.1, 0.0), samples=512,
                           lights=GOOD_LIGHTS), stage.GetPrimAtPath("/World/Probe"))
    stage.Save()
    assert direct_findings(stage) == []
