"""The usdShExp schema plugin, its registration, and ShExpProbe <-> prim I/O.

Everything runs against real usd-core: the committed plugin, stages saved to
``tmp_path`` and reopened, and fresh Python processes where registration
order (or the plugin's absence) matters.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from pxr import Gf, Plug, Sdf, Usd, UsdGeom, Vt  # conftest.py registered the plugins first

from usd_shexp import ShExpProbe
from usd_shexp.plugins import PluginRegistrationError, plugin_paths, register_plugins
from usd_shexp.usd.probe_io import MODEL_FALLBACKS, ProbeDataError, names, read_probe, write_probe
from usd_shexp.usd.bake.layer import author_spec, read_spec

REPO = Path(__file__).resolve().parent.parent
RESOURCES = REPO / "plugins" / "usdShExp" / "resources"


def run_python(code: str, env_extra: dict | None = None, cwd=None) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter with no plugin path set."""
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in [os.environ.get("PYTHONPATH")] if p])
    env.update(env_extra or {})
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, env=env, cwd=cwd, timeout=120
    )


def random_lights(rng, count: int) -> np.ndarray:
    """``(count, 7)`` float32 lights: unit directions (normalised in float64), powers spanning decades,
    angular diameters 0 to 30 degrees (the first a point light)."""
    d = rng.standard_normal((count, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    angles = rng.uniform(0.0, 30.0, (count, 1)) * (np.arange(count) > 0)[:, None]
    return np.concatenate([d, 10.0 ** rng.uniform(-2, 5, (count, 3)), angles], axis=1).astype(np.float32)


def random_probe(p_degree=4, q_degree=2, seed=0, t_degree=1, lights=2, alpha_terms=((2, 1), 1)) -> ShExpProbe:
    rng = np.random.default_rng(seed)
    n_t = (t_degree + 1) ** 2 if t_degree >= 0 else 0
    pa_degrees, qa_degree = alpha_terms or ((), -1)
    n_pa = sum((d + 1) ** 2 for d in pa_degrees)
    n_qa = (qa_degree + 1) ** 2 - 1 if qa_degree >= 1 else 0
    lo = np.float32(rng.uniform(0.05, 0.5))
    hi = np.float32(rng.uniform(0.6, 1.0))
    return ShExpProbe(
        p=rng.standard_normal(((p_degree + 1) ** 2, 3)).astype(np.float32) * 3,
        q=rng.standard_normal(((q_degree + 1) ** 2 - 1, 3)).astype(np.float32),
        p_degree=p_degree,
        q_degree=q_degree,
        alpha_range=(float(lo), float(hi)),
        samples=int(rng.integers(1, 1 << 20)),
        seed=int(rng.integers(0, 1 << 62)),
        fit_error=float(rng.uniform(0, 0.2)),
        extra={"capture": "captures/probe_0.exr", "influence_radius": 2.5, "legacy_split_sum": "legacy/probe_0.exr"},
        attenuation=tuple(float(np.float32(c)) for c in rng.uniform(0.0, 0.6, 3)),
        t=rng.standard_normal((n_t, 3)).astype(np.float32) * 0.5,
        t_degree=t_degree,
        lights=random_lights(rng, lights),
        p_alpha=rng.standard_normal((n_pa, 3)).astype(np.float32),
        p_alpha_degrees=pa_degrees,
        q_alpha=rng.standard_normal((n_qa, 3)).astype(np.float32) * 0.3,
        q_alpha_degree=qa_degree,
        p_lobe=(float(np.float16(rng.uniform(0.1, 0.9))), 1.5, float(np.float16(rng.uniform(0, 0.5))), 2.0)
        if alpha_terms else (0.0, 1.0, 0.0, 1.0),
    )


def new_xform(tmp_path, name="probes.usda", path="/World/Probe"):
    stage = Usd.Stage.CreateNew(str(tmp_path / name))
    prim = UsdGeom.Xform.Define(stage, path).GetPrim()
    return stage, prim


def reopen(stage, path="/World/Probe"):
    """Save ``stage``, drop it, and open its file again from disk."""
    stage.Save()
    file_path = stage.GetRootLayer().realPath
    del stage
    reopened = Usd.Stage.Open(file_path)
    return reopened, reopened.GetPrimAtPath(path)


# -- generated files -----------------------------------------------------------
def test_generated_files_are_what_usdgenschema_makes(tmp_path):
    run = subprocess.run(
        [sys.executable, str(REPO / "schemas" / "usdShExp" / "generate.py"), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    for name in ("plugInfo.json", "generatedSchema.usda"):
        fresh = (tmp_path / name).read_bytes()
        committed = (RESOURCES / name).read_bytes()
        assert fresh == committed, (
            f"plugins/usdShExp/resources/{name} differs from usdGenSchema's output for schemas/usdShExp/schema.usda; "
            "run `python schemas/usdShExp/generate.py` and commit the result"
        )
    info = json.loads("".join(l for l in (RESOURCES / "plugInfo.json").read_text().splitlines(True) if not l.startswith("#")))
    (plugin,) = info["Plugins"]
    assert (plugin["Name"], plugin["Type"], plugin["Root"], plugin["ResourcePath"]) == ("usdShExp", "resource", "..", "resources")
    assert "@" not in json.dumps(info), "a CMake placeholder was left in plugInfo.json"


# -- the registered schemas ------------------------------------------------------
LIGHT_PROBE_PROPERTIES = {
    # name: (type, uniform, fallback)
    names.P_DEGREE: ("int", True, 4),
    names.Q_DEGREE: ("int", True, 2),
    names.P: ("color3f[]", False, []),
    names.Q: ("color3f[]", False, []),
    names.T_DEGREE: ("int", True, -1),
    names.T: ("color3f[]", False, []),
    names.LIGHT_DIRECTIONS: ("vector3f[]", False, []),
    names.LIGHT_POWERS: ("color3f[]", False, []),
    names.LIGHT_ANGLES: ("float[]", False, []),
    names.P_ALPHA_DEGREES: ("int[]", True, []),
    names.P_ALPHA: ("color3f[]", False, []),
    names.Q_ALPHA_DEGREE: ("int", True, -1),
    names.Q_ALPHA: ("color3f[]", False, []),
    names.P_ATTENUATION: ("float", True, 0.5),
    names.Q_ATTENUATION: ("float", True, 0.5),
    names.T_ATTENUATION: ("float", True, 0.5),
    names.P_LOBE: ("float4", True, (0.0, 1.0, 0.0, 1.0)),
    names.ALPHA_RANGE: ("float2", True, (0.25, 1.0)),
    names.CAPTURE: ("asset", False, ""),
    names.FIT_SAMPLES: ("int", True, 0),
    names.FIT_SEED: ("int64", True, 0),
    names.FIT_ERROR: ("double", True, -1.0),
    names.INFLUENCE_RADIUS: ("float", True, 0.0),
    names.LEGACY_SPLIT_SUM: ("asset", False, ""),
}
VOLUME_PROPERTIES = {
    names.VOLUME_SPACING: ("float3", True, (1.0, 1.0, 1.0)),
    names.VOLUME_CLEARANCE: ("float", True, float(np.float32(0.1))),
    names.VOLUME_MAX_PROBES: ("int", True, 4096),
}


def plain(value):
    if isinstance(value, Sdf.AssetPath):
        return value.path
    if hasattr(value, "__len__") and not isinstance(value, str):
        return tuple(float(x) for x in value) if len(value) and not hasattr(value[0], "__len__") else list(value)
    return value


@pytest.mark.parametrize(
    "api, expected", [(names.LIGHT_PROBE_API, LIGHT_PROBE_PROPERTIES), (names.VOLUME_API, VOLUME_PROPERTIES)]
)
def test_schema_properties_types_fallbacks_and_docs(api, expected):
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(api)
    assert definition is not None, f"{api} is not registered"
    assert sorted(definition.GetPropertyNames()) == sorted(expected)
    assert len(definition.GetDocumentation()) > 80
    for name, (type_name, uniform, fallback) in expected.items():
        prop = definition.GetAttributeDefinition(name)
        assert str(prop.GetTypeName()) == type_name, name
        assert (prop.GetVariability() == Sdf.VariabilityUniform) == uniform, name
        got = plain(prop.GetFallbackValue())
        if isinstance(fallback, tuple):
            np.testing.assert_allclose(got, fallback, rtol=1e-7, err_msg=name)
        else:
            assert got == fallback, name
        assert len(definition.GetPropertyDocumentation(name)) > 30, f"{name} has no doc string"


def test_docs_say_what_the_coefficients_encode():
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(names.LIGHT_PROBE_API)
    api_doc = " ".join(definition.GetDocumentation().split())
    assert "E = F0 S PQ + (1 - F0) B PQ T" in api_doc
    assert "albedo-normalised" in api_doc and "E0 = S PQ" in api_doc
    for name in (names.P, names.Q):
        doc = " ".join(definition.GetPropertyDocumentation(name).split())
        assert "albedo-normalised" in doc and "E0 = S PQ" in doc and "not log E0" in doc, name
        assert "Attenuation" in doc, name
    for name in (names.P_ATTENUATION, names.Q_ATTENUATION, names.T_ATTENUATION):
        assert "exp(-l (l+1) c alpha)" in " ".join(definition.GetPropertyDocumentation(name).split()), name
    assert "T = 1" in " ".join(definition.GetPropertyDocumentation(names.T_DEGREE).split())


def test_docs_say_what_the_light_numbers_mean():
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(names.LIGHT_PROBE_API)
    doc = lambda name: " ".join(definition.GetPropertyDocumentation(name).split())  # noqa: E731
    directions, powers = doc(names.LIGHT_DIRECTIONS), doc(names.LIGHT_POWERS)
    for phrase in ("Unit directions", "toward the", "frame of the stage", names.LIGHT_POWERS, "same length",
                   "Empty (the fallback) means no lights"):
        assert phrase in directions, phrase
    for phrase in ("integral of the light's radiance over its solid angle", "radiance x sr, >= 0",
                   "illuminance at normal incidence of the equivalent directional light", "colour space of shexp:p",
                   "GGX directional lights", "docs/schema.md", "E0 += P_k / 12 D(n.h) V(n.v, n.l_kj) max(n.l_kj, 0)",
                   "(1 - v.h)^5", "h = normalize(v + l_kj)", "Empty (the fallback) means no lights"):
        assert phrase in powers, phrase
    angles = doc(names.LIGHT_ANGLES)
    for phrase in ("Angular diameter in degrees", "0 to 180", "inputs:angle", "c = cos(angle / 2)",
                   "(j + 1/2) pi / 3", "t1 = normalize(d x e)", "0 is a point light", "empty (the fallback)"):
        assert phrase in angles, phrase
    assert "disc lights" in " ".join(definition.GetDocumentation().split())
    for name, phrase in ((names.P_ALPHA, "p_i + phi pa_1,i + phi^2 pa_2,i"), (names.P_ALPHA_DEGREES, "phi = (2 alpha"),
                         (names.Q_ALPHA, "phi g_l(alpha; qAttenuation) Y_i(h_r) qa_i"),
                         (names.P_LOBE, "s = kappa sqrt(alpha) (1 - n.v)^e"),
                         (names.P_LOBE, "alpha_p = alpha (1 - beta (1 - n.v)^f)")):
        assert phrase in doc(name), name


def test_a_probe_without_the_new_attributes_reads_as_the_talks_model(tmp_path):
    """A layer written before the tail and attenuation attributes existed (plain attributes only)."""
    stage, prim = new_xform(tmp_path)
    probe = random_probe(t_degree=-1, lights=0, alpha_terms=None)
    probe.attenuation = (0.5, 0.5, 0.5)
    write_probe(probe, prim)
    for name in (names.T_DEGREE, names.T, names.P_ATTENUATION, names.Q_ATTENUATION, names.T_ATTENUATION,
                 names.LIGHT_DIRECTIONS, names.LIGHT_POWERS, names.LIGHT_ANGLES, names.P_ALPHA_DEGREES, names.P_ALPHA,
                 names.Q_ALPHA_DEGREE, names.Q_ALPHA, names.P_LOBE):
        assert prim.RemoveProperty(name)
    stage, prim = reopen(stage)
    assert not prim.GetAttribute(names.LIGHT_POWERS).HasAuthoredValue()
    back = read_probe(prim)
    assert back.t_degree == -1 and back.t.shape == (0, 3) and back.attenuation == (0.5, 0.5, 0.5)
    assert back.lights.shape == (0, 7) and back.lights.dtype == np.float32
    assert (back.p_alpha_degrees, back.q_alpha_degree, back.p_alpha.shape, back.q_alpha.shape) == ((), -1, (0, 3), (0, 3))
    assert back.p_lobe == (0.0, 1.0, 0.0, 1.0) and back.bit_equal(probe)


def test_lights_without_angles_read_as_point_lights_and_bad_alpha_terms_are_refused(tmp_path):
    """A layer from before the lights had an angle; alpha-term arrays whose lengths do not match their degrees."""
    stage, prim = new_xform(tmp_path)
    probe = random_probe(lights=3)
    write_probe(probe, prim)
    assert prim.RemoveProperty(names.LIGHT_ANGLES)
    back = read_probe(prim)
    np.testing.assert_array_equal(back.lights[:, :6], probe.lights[:, :6])
    assert np.all(back.lights[:, 6] == 0.0)
    prim.GetAttribute(names.P_ALPHA).Set(Vt.Vec3fArray.FromNumpy(probe.p_alpha[:-1]))
    with pytest.raises(ProbeDataError, match=r"<Probe>\.shexp:pAlpha: has 12 entries, expected 13 for shexp:pAlphaDegrees"
                                             .replace("<Probe>", "</World/Probe>")):
        read_probe(prim)
    prim.GetAttribute(names.P_ALPHA).Set(Vt.Vec3fArray.FromNumpy(probe.p_alpha))
    prim.GetAttribute(names.Q_ALPHA_DEGREE).Set(0)
    with pytest.raises(ProbeDataError, match="shexp:qAlphaDegree: must be -1"):
        read_probe(prim)
    prim.GetAttribute(names.Q_ALPHA_DEGREE).Set(probe.q_alpha_degree)
    assert read_probe(prim).p_lobe == probe.p_lobe and probe.p_lobe[0] > 0
    prim.GetAttribute(names.P_LOBE).Set(Gf.Vec4f(0.5, 2.0, 1.0, 2.0))
    with pytest.raises(ProbeDataError, match=r"</World/Probe>\.shexp:pLobe: must be \(kappa in \[0, 1\], e in \[0, 16\], beta in \[0, 1\)"):
        read_probe(prim)


def test_fallbacks_on_a_prim_and_where_the_apis_apply(tmp_path):
    stage, xform = new_xform(tmp_path)
    assert xform.ApplyAPI(names.LIGHT_PROBE_API)
    assert xform.GetAttribute(names.P_DEGREE).Get() == 4
    assert xform.GetAttribute(names.Q_DEGREE).Get() == 2
    assert tuple(xform.GetAttribute(names.ALPHA_RANGE).Get()) == (0.25, 1.0)
    assert len(xform.GetAttribute(names.P).Get()) == 0
    scope = stage.DefinePrim("/World/Scope", "Scope")
    assert not scope.CanApplyAPI(names.LIGHT_PROBE_API)  # probes need a transform
    cube = UsdGeom.Cube.Define(stage, "/World/Region").GetPrim()
    assert cube.CanApplyAPI(names.VOLUME_API)
    assert not xform.CanApplyAPI(names.VOLUME_API)  # a volume needs bounds
    assert cube.ApplyAPI(names.VOLUME_API)
    assert tuple(cube.GetAttribute(names.VOLUME_SPACING).Get()) == (1.0, 1.0, 1.0)
    assert cube.GetAttribute(names.VOLUME_MAX_PROBES).Get() == 4096


# -- round trip -------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["usda", "usdc"])
@pytest.mark.parametrize("degrees", [(4, 2, -1, 0), (2, 1, 0, 1), (6, 3, 2, 4)])
def test_round_trip_is_bit_identical(tmp_path, fmt, degrees):
    probe = random_probe(*degrees[:2], seed=sum(degrees), t_degree=degrees[2], lights=degrees[3])
    stage, prim = new_xform(tmp_path, f"probes.{fmt}")
    write_probe(probe, prim)
    stage, prim = reopen(stage)
    assert prim.HasAPI(names.LIGHT_PROBE_API)
    back = read_probe(prim)
    assert back.bit_equal(probe)
    assert back.p.dtype == np.float32 and back.p.tobytes() == probe.p.tobytes()
    assert (back.samples, back.seed, back.fit_error) == (probe.samples, probe.seed, probe.fit_error)
    assert back.color_space == "lin_rec709_scene"
    assert back.extra == probe.extra
    assert back.t_degree == probe.t_degree and back.attenuation == probe.attenuation
    assert back.lights.dtype == np.float32 and back.lights.shape == (degrees[3], 7)
    assert back.lights.tobytes() == probe.lights.tobytes()
    assert back.p_alpha.tobytes() == probe.p_alpha.tobytes() and back.q_alpha.tobytes() == probe.q_alpha.tobytes()
    assert (back.p_alpha_degrees, back.q_alpha_degree) == ((2, 1), 1) and back.p_alpha.shape == (13, 3)


def test_lights_are_three_attributes_on_disk_and_in_the_bake_layer(tmp_path):
    """Directions as vector3f[], powers as color3f[] in the coefficients' colour space, angles as float[];
    the Sdf writer agrees."""
    probe = random_probe(seed=9, lights=3)
    probe.color_space = "lin_ap1_scene"
    stage, prim = new_xform(tmp_path)
    write_probe(probe, prim)
    stage, prim = reopen(stage)
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "probes.usda"))
    directions = layer.GetAttributeAtPath(f"/World/Probe.{names.LIGHT_DIRECTIONS}")
    powers = layer.GetAttributeAtPath(f"/World/Probe.{names.LIGHT_POWERS}")
    angles = layer.GetAttributeAtPath(f"/World/Probe.{names.LIGHT_ANGLES}")
    assert (str(directions.typeName), str(powers.typeName), str(angles.typeName)) == ("vector3f[]", "color3f[]", "float[]")
    assert np.asarray(directions.default, np.float32).tobytes() == probe.lights[:, :3].tobytes()
    assert np.asarray(powers.default, np.float32).tobytes() == probe.lights[:, 3:6].tobytes()
    assert np.asarray(angles.default, np.float32).tobytes() == np.ascontiguousarray(probe.lights[:, 6]).tobytes()
    assert powers.GetInfo("colorSpace") == "lin_ap1_scene"
    back = read_probe(prim)
    assert back.bit_equal(probe) and back.color_space == "lin_ap1_scene"
    spec_layer = Sdf.Layer.CreateNew(str(tmp_path / "baked.usda"))
    author_spec(Sdf.CreatePrimInLayer(spec_layer, "/World/Probe"), probe)
    assert spec_layer.Save()
    from_spec, _ = read_spec(Sdf.Layer.FindOrOpen(str(tmp_path / "baked.usda")).GetPrimAtPath("/World/Probe"))
    assert from_spec.bit_equal(probe)


def test_unknown_fit_error_and_optional_attributes(tmp_path):
    probe = random_probe()
    probe.fit_error, probe.extra = float("nan"), {}
    stage, prim = new_xform(tmp_path)
    write_probe(probe, prim)
    assert prim.GetAttribute(names.FIT_ERROR).Get() == -1.0
    assert not prim.GetAttribute(names.CAPTURE).HasAuthoredValue()
    stage, prim = reopen(stage)
    back = read_probe(prim)
    assert math.isnan(back.fit_error) and back.extra == {}


def test_rewriting_a_probe_replaces_it(tmp_path):
    stage, prim = new_xform(tmp_path)
    write_probe(random_probe(seed=1), prim)
    second = random_probe(2, 1, seed=2)
    write_probe(second, prim)
    assert read_probe(prim).bit_equal(second)
    assert prim.GetAppliedSchemas().count(names.LIGHT_PROBE_API) == 1


# -- colour space -------------------------------------------------------------------
def test_colour_space_is_usd_metadata(tmp_path):
    probe = random_probe()
    probe.color_space = "lin_ap1_scene"
    stage, prim = new_xform(tmp_path)
    write_probe(probe, prim)
    for name in (names.P, names.Q):
        assert prim.GetAttribute(name).GetColorSpace() == "lin_ap1_scene"
    stage, prim = reopen(stage)
    assert read_probe(prim).color_space == "lin_ap1_scene"


def test_colour_space_from_colorspaceapi_and_default(tmp_path):
    stage, prim = new_xform(tmp_path)
    write_probe(random_probe(), prim)
    for name in (names.P, names.Q, names.T, names.LIGHT_POWERS):
        prim.GetAttribute(name).ClearMetadata("colorSpace")
    assert read_probe(prim).color_space == "lin_rec709_scene"  # nothing authored anywhere
    world = stage.GetPrimAtPath("/World")
    Usd.ColorSpaceAPI.Apply(world).CreateColorSpaceNameAttr("lin_ap1_scene")
    stage, prim = reopen(stage)
    assert read_probe(prim).color_space == "lin_ap1_scene"  # inherited from /World


def test_unknown_colour_space_is_refused(tmp_path):
    probe = random_probe()
    probe.color_space = "acescg-ish"
    _, prim = new_xform(tmp_path)
    with pytest.raises(ProbeDataError, match=r"</World/Probe>\.shexp:p.*acescg-ish"):
        write_probe(probe, prim)
    assert not prim.HasAPI(names.LIGHT_PROBE_API)  # nothing authored


@pytest.mark.parametrize(
    "field, value, attribute, message",
    [
        ("samples", -1, names.FIT_SAMPLES, r"-1 is outside \[0, "),
        ("seed", 2**64, names.FIT_SEED, "is outside"),
        ("fit_error", -0.5, names.FIT_ERROR, "finite and >= 0"),
        ("fit_error", float("inf"), names.FIT_ERROR, "finite and >= 0"),
        ("extra", {"influence_radius": float("nan")}, names.INFLUENCE_RADIUS, "finite and >= 0"),
        ("lights", [[0, 0, 1, 1, -1e-3, 1]], names.LIGHT_POWERS, r"light 0 has a negative power"),
        ("lights", [[0, 0, 1.01, 1, 1, 1]], names.LIGHT_DIRECTIONS, r"light 0 has length 1.01, expected a unit"),
        ("lights", [[0, 0, 1, 1, 1, 1], [0, np.nan, 1, 1, 1, 1]], names.LIGHT_DIRECTIONS, "non-finite.*light 1"),
    ],
)
def test_write_refuses_bad_values_and_leaves_the_prim_untouched(tmp_path, field, value, attribute, message):
    probe = random_probe()
    setattr(probe, field, value)
    _, prim = new_xform(tmp_path)
    with pytest.raises(ProbeDataError, match=message) as err:
        write_probe(probe, prim)
    assert f"</World/Probe>.{attribute}" in str(err.value)
    assert not prim.HasAPI(names.LIGHT_PROBE_API)
    assert not [a.GetName() for a in prim.GetAuthoredAttributes() if a.GetName().startswith("shexp:")]


def test_write_refuses_a_prim_without_a_transform(tmp_path):
    stage, _ = new_xform(tmp_path)
    scope = stage.DefinePrim("/World/Scope", "Scope")
    with pytest.raises(ProbeDataError, match=r"</World/Scope>.*Xformable"):
        write_probe(random_probe(), scope)


# -- read errors ------------------------------------------------------------------------
def _corrupt_p_length(prim):
    prim.GetAttribute(names.P).Set(prim.GetAttribute(names.P).Get()[:24])


def _corrupt_q_length(prim):
    prim.GetAttribute(names.Q_DEGREE).Set(3)


def _nan_in_p(prim):
    values = np.array(prim.GetAttribute(names.P).Get())
    values[7, 1] = np.nan
    prim.GetAttribute(names.P).Set(Vt.Vec3fArray.FromNumpy(values))


def _inf_in_q(prim):
    values = np.array(prim.GetAttribute(names.Q).Get())
    values[3, 0] = np.inf
    prim.GetAttribute(names.Q).Set(Vt.Vec3fArray.FromNumpy(values))


def _alpha(lo, hi):
    return lambda prim: prim.GetAttribute(names.ALPHA_RANGE).Set((lo, hi))


def _wrong_type(prim):
    """float[] where color3f[] belongs, as a tool without the schema might author it."""
    spec = prim.GetStage().GetEditTarget().GetPrimSpecForScenePath(prim.GetPath())
    del spec.properties[names.P]
    Sdf.AttributeSpec(spec, names.P, Sdf.ValueTypeNames.FloatArray).default = Vt.FloatArray(list(range(75)))


def _not_baked(prim):
    prim.RemoveProperty(names.P)  # schema fallback: []


def _negative_degree(prim):
    prim.GetAttribute(names.P_DEGREE).Set(-1)


def _corrupt_t_length(prim):
    prim.GetAttribute(names.T).Set(Vt.Vec3fArray(3))


def _bad_t_degree(prim):
    prim.GetAttribute(names.T_DEGREE).Set(-3)


def _negative_attenuation(prim):
    prim.GetAttribute(names.Q_ATTENUATION).Set(-0.25)


def _negative_radius(prim):
    prim.GetAttribute(names.INFLUENCE_RADIUS).Set(-2.0)


def _set_light(name, index, value):
    def corrupt(prim):
        values = np.array(prim.GetAttribute(name).Get())
        values[index] = value
        prim.GetAttribute(name).Set(Vt.Vec3fArray.FromNumpy(values.astype(np.float32)))

    return corrupt


def _light_count(prim):
    prim.GetAttribute(names.LIGHT_POWERS).Set(prim.GetAttribute(names.LIGHT_POWERS).Get()[:1])


def _light_colour_space(prim):
    prim.GetAttribute(names.LIGHT_POWERS).SetColorSpace("lin_ap1_scene")


@pytest.mark.parametrize(
    "corrupt, attribute, message",
    [
        (_corrupt_p_length, names.P, "has 24 entries, expected 25 for shexp:pDegree = 4"),
        (_corrupt_q_length, names.Q, "has 8 entries, expected 15 for shexp:qDegree = 3"),
        (_nan_in_p, names.P, "non-finite coefficient.*entry 7"),
        (_inf_in_q, names.Q, "non-finite coefficient.*entry 3"),
        (_alpha(0.5, 0.25), names.ALPHA_RANGE, r"0 < lo < hi <= 1, got \(0.5, 0.25\)"),
        (_alpha(0.0, 1.0), names.ALPHA_RANGE, "0 < lo < hi <= 1"),
        (_alpha(0.25, 1.5), names.ALPHA_RANGE, "0 < lo < hi <= 1"),
        (_alpha(float("nan"), 1.0), names.ALPHA_RANGE, "0 < lo < hi <= 1"),
        (_wrong_type, names.P, r"has type float\[\] in @.*probes.usda@, expected color3f\[\]"),
        (_not_baked, names.P, "has 0 entries.*not baked"),
        (_negative_degree, names.P_DEGREE, "must be in"),
        (_negative_radius, names.INFLUENCE_RADIUS, "finite and >= 0, got -2.0"),
        (_corrupt_t_length, names.T, "has 3 entries, expected 4 for shexp:tDegree = 1"),
        (_bad_t_degree, names.T_DEGREE, "must be -1 .no tail. or an SH degree"),
        (_negative_attenuation, names.Q_ATTENUATION, "finite and >= 0, got -0.25"),
        (_light_count, names.LIGHT_POWERS, "has 1 entries, shexp:lightDirections has 2"),
        (_set_light(names.LIGHT_DIRECTIONS, 1, (0.0, 0.0, 0.998)), names.LIGHT_DIRECTIONS, "light 1 has length 0.998"),
        (_set_light(names.LIGHT_DIRECTIONS, 0, (np.inf, 0.0, 0.0)), names.LIGHT_DIRECTIONS, "non-finite.*light 0"),
        (_set_light(names.LIGHT_POWERS, 1, (1.0, np.nan, 1.0)), names.LIGHT_POWERS, "non-finite.*light 1"),
        (_set_light(names.LIGHT_POWERS, 0, (1.0, 2.0, -0.5)), names.LIGHT_POWERS, "light 0 has a negative power"),
        (_light_colour_space, names.LIGHT_POWERS, "colour space 'lin_ap1_scene' differs from shexp:p's"),
    ],
)
def test_read_errors_name_the_prim_and_attribute(tmp_path, corrupt, attribute, message):
    stage, prim = new_xform(tmp_path)
    write_probe(random_probe(), prim)
    corrupt(prim)
    stage, prim = reopen(stage)
    with pytest.raises(ProbeDataError, match=message) as err:
        read_probe(prim)
    assert f"</World/Probe>.{attribute}" in str(err.value)
    assert isinstance(err.value, ValueError)


def test_read_refuses_a_prim_without_the_api(tmp_path):
    stage, prim = new_xform(tmp_path)
    with pytest.raises(ProbeDataError, match=r"</World/Probe>: ShExpLightProbeAPI is not applied"):
        read_probe(prim)
    with pytest.raises(ProbeDataError, match=r"invalid null prim"):
        read_probe(stage.GetPrimAtPath("/World/Missing"))


# -- registration ----------------------------------------------------------------------------
def test_plugins_module_imports_no_pxr():
    run = run_python(
        """
        import sys, usd_shexp, usd_shexp.plugins
        paths = usd_shexp.plugin_paths()
        assert not [m for m in sys.modules if m == "pxr" or m.startswith("pxr.")], "pxr was imported"
        print(paths)
        """
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == str([str(REPO / "plugins")])


REGISTERED = """
    from pxr import Usd
    d = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("ShExpLightProbeAPI")
    print("registered" if d is not None and "shexp:p" in d.GetPropertyNames() else "missing")
"""


@pytest.mark.parametrize(
    "before",
    [
        "",  # the usual order: register, then import pxr
        "import pxr.Usd",  # pxr imported, schema registry not built yet
    ],
)
def test_register_plugins_before_first_use(before):
    run = run_python(f"{before}\nfrom usd_shexp.plugins import register_plugins\nregister_plugins()\n" + textwrap.dedent(REGISTERED))
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["registered"]
    assert "Warning" not in run.stderr and "Error" not in run.stderr, run.stderr


def test_register_after_schema_registry_built_is_a_clear_error():
    run = run_python(
        """
        from pxr import Usd
        Usd.Stage.CreateInMemory().DefinePrim("/Probe", "Xform")  # builds the schema registry without usd-shexp
        from usd_shexp.plugins import register_plugins
        register_plugins()
        """
    )
    assert run.returncode != 0
    assert "PluginRegistrationError" in run.stderr
    assert "register_plugins() before the first use of pxr.Usd" in run.stderr
    assert "PXR_PLUGINPATH_NAME=" + str(REPO / "plugins") in run.stderr


def test_write_probe_without_registration_says_how_to_fix_it(tmp_path):
    run = run_python(
        f"""
        from pxr import Usd, UsdGeom
        stage = Usd.Stage.CreateNew({str(tmp_path / "late.usda")!r})
        prim = UsdGeom.Xform.Define(stage, "/Probe").GetPrim()
        import numpy as np
        from usd_shexp import ShExpProbe
        from usd_shexp.usd.probe_io import write_probe
        write_probe(ShExpProbe(p=np.zeros((25, 3)), q=np.zeros((8, 3))), prim)
        """
    )
    assert run.returncode != 0
    assert "PluginRegistrationError" in run.stderr and "register_plugins()" in run.stderr


def test_plugin_path_from_the_environment_is_enough(tmp_path):
    """What the README tells other hosts (usdview, usdchecker, DCCs) to do."""
    run = run_python(REGISTERED, {"PXR_PLUGINPATH_NAME": os.pathsep.join(plugin_paths())}, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["registered"]


def test_root_plugin_info_includes_sibling_plugins(tmp_path):
    """One folder on PXR_PLUGINPATH_NAME registers the schema and any plugin beside it.

    A validator or usdview plugin may keep its plugInfo.json directly in its
    folder or under ``resources/``; missing ones are fine.
    """
    root = tmp_path / "plugins"
    shutil.copytree(REPO / "plugins" / "usdShExp", root / "usdShExp")
    shutil.copy(REPO / "plugins" / "plugInfo.json", root)
    for rel, name in (("shexpDirect", "shexpDirect"), ("shexpNested/resources", "shexpNested")):
        (root / rel).mkdir(parents=True, exist_ok=True)
        info = {"Plugins": [{"Name": name, "Type": "resource", "Root": ".", "ResourcePath": ".", "Info": {}}]}
        (root / rel / "plugInfo.json").write_text(json.dumps(info))
    run = run_python(
        """
        from pxr import Plug
        print(sorted(p.name for p in Plug.Registry().GetAllPlugins() if p.name.startswith(("shexp", "usdShExp"))))
        """,
        {"PXR_PLUGINPATH_NAME": str(root)},
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == str(["shexpDirect", "shexpNested", "usdShExp"])
    assert run.stderr == ""


def test_stage_without_the_plugin_opens_and_reads_as_plain_attributes(tmp_path):
    probe = random_probe(seed=5)
    stage, prim = new_xform(tmp_path)
    write_probe(probe, prim)
    stage.Save()
    run = run_python(
        f"""
        import json, numpy as np
        from pxr import Usd
        stage = Usd.Stage.Open({str(tmp_path / "probes.usda")!r})
        prim = stage.GetPrimAtPath("/World/Probe")
        out = {{
            "registered": Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("ShExpLightProbeAPI") is not None,
            "listed": list(prim.GetPrimTypeInfo().GetAppliedAPISchemas()),
            "p": np.asarray(prim.GetAttribute("shexp:p").Get(), dtype=np.float32).tobytes().hex(),
            "q": np.asarray(prim.GetAttribute("shexp:q").Get(), dtype=np.float32).tobytes().hex(),
            "pDegree": prim.GetAttribute("shexp:pDegree").Get(),
            "alphaRange": list(prim.GetAttribute("shexp:alphaRange").Get()),
            "colorSpace": prim.GetAttribute("shexp:p").GetColorSpace(),
        }}
        from usd_shexp.usd.probe_io import read_probe  # the reader needs no plugin either
        out["read_p"] = read_probe(prim).p.tobytes().hex()
        out["read_lights"] = read_probe(prim).lights.tobytes().hex()
        print(json.dumps(out))
        """
    )
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    assert out["registered"] is False
    assert out["listed"] == ["ShExpLightProbeAPI"]
    assert out["p"] == probe.p.tobytes().hex() == out["read_p"]
    assert out["read_lights"] == probe.lights.tobytes().hex() and len(probe.lights) == 2
    assert out["q"] == probe.q.tobytes().hex()
    assert out["pDegree"] == 4
    assert tuple(out["alphaRange"]) == probe.alpha_range
    assert out["colorSpace"] == "lin_rec709_scene"


def test_registration_is_idempotent_and_exports_the_path():
    assert register_plugins() == plugin_paths()
    assert os.environ["PXR_PLUGINPATH_NAME"].split(os.pathsep).count(plugin_paths()[0]) == 1
    assert Plug.Registry().GetPluginWithName("usdShExp") is not None


def test_missing_plugins_are_reported(monkeypatch, tmp_path):
    import usd_shexp.plugins as plugins

    monkeypatch.setattr(plugins, "_PACKAGE_DIR", tmp_path / "usd_shexp")
    with pytest.raises(PluginRegistrationError, match="reinstall"):
        plugins.plugin_root()


def test_the_codecs_attribute_names_and_model_fallbacks_are_the_schemas():
    """probe_io is the one module naming the attributes: every name is the schema's, every fallback its fallback."""
    light = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(names.LIGHT_PROBE_API)
    volume = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(names.VOLUME_API)
    declared = {value for key, value in vars(names).items() if key.isupper() and isinstance(value, str)
                and value.startswith("shexp:")}
    schema = set(light.GetPropertyNames()) | set(volume.GetPropertyNames())
    assert declared == schema, f"codec only: {sorted(declared - schema)}; schema only: {sorted(schema - declared)}"
    for name, fallback in MODEL_FALLBACKS.items():
        assert light.GetAttributeDefinition(name).GetFallbackValue() == pytest.approx(fallback), name
