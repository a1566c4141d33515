"""Preview strips, probe inspection, ``usd-shexp preview`` and the usdview plugin.

The library is tested for real: PNGs written and read back through
OpenImageIO, pixels against ``ShExpProbe.evaluate`` and the exact reference
on independently computed sphere normals, real stages on disk.  usd-core
ships no usdview, so the plugin's registration is tested against a
STAND-IN for ``pxr.Usdviewq.plugin`` (PluginContainer, the plugin registry
and the menu builder; see ``_STANDIN``), while discovery goes through the
real ``Plug`` registry exactly as usdview's ``loadPlugins`` does it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Sdf, Usd, UsdGeom, Vt

from usd_shexp.qa import preview
from usd_shexp.qa.canvas import overlaps
from usd_shexp.cli import main
from usd_shexp.envmap.environment import Environment
from usd_shexp.model.probe import ShExpProbe
from usd_shexp.qa.protocol import MATERIALS, reference_environment
from usd_shexp.baselines.reference import reflectance
from usd_shexp.usd import inspect
from usd_shexp.usd.probe_io import P, write_probe

RES = 16
ALPHAS = (0.25, 0.64, 1.0)


def make_probe(seed: int, fit_error: float = float("nan")) -> ShExpProbe:
    """A deterministic probe with visible structure (not a fit: any coefficients do here)."""
    rng = np.random.default_rng(seed)
    p = np.zeros((25, 3), np.float32)
    p[0] = 1.5
    p[1:9] = rng.normal(0.0, 0.4, (8, 3))
    q = rng.normal(0.0, 0.1, (8, 3)).astype(np.float32)
    return ShExpProbe(p, q, samples=512, seed=seed, fit_error=fit_error)


def sky(height: int = 8) -> Environment:
    """A small lat-long: bright upper hemisphere with a warm spot, dim ground."""
    lat = (0.5 - (np.arange(height) + 0.5) / height) * np.pi
    data = np.empty((height, 2 * height, 3), np.float32)
    data[:] = np.where(lat[:, None, None] > 0, [[[1.0, 1.2, 1.5]]], [[[0.2, 0.15, 0.1]]])
    data[1, 3] = (20.0, 12.0, 4.0)
    return Environment.from_latlong(data)


def front_view(res: int):
    """Sphere normals of the documented ``+z`` view, derived here independently of qa/protocol.py."""
    c = (np.arange(res) + 0.5) / res * 2.0 - 1.0
    row, col = np.meshgrid(np.arange(res), np.arange(res), indexing="ij")
    x, y = c[col], -c[row]
    inside = x * x + y * y < 1.0
    n = np.stack([x[inside], y[inside], np.sqrt(1.0 - x[inside] ** 2 - y[inside] ** 2)], axis=-1)
    return inside, n, np.broadcast_to([0.0, 0.0, 1.0], n.shape)


def srgb(x):
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def read_png(path) -> np.ndarray:
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    spec = inp.spec()
    assert (spec.nchannels, spec.format) == (3, oiio.TypeDesc(oiio.UINT8))
    pixels = inp.read_image(0, 0, 0, 3, oiio.UINT8)
    inp.close()
    return np.asarray(pixels).reshape(spec.height, spec.width, 3)


def tile(image, t):
    return image[t["y"] : t["y"] + t["size"], t["x"] : t["x"] + t["size"]]


def assert_readable(legend: dict) -> None:
    """Every label and tile inside the image, and no two of them overlapping (boxes x0, y0, x1, y1)."""
    boxes = [label["box"] for label in legend["labels"]]
    boxes += [[t["x"], t["y"], t["x"] + t["size"], t["y"] + t["size"]] for t in legend["tiles"]]
    assert boxes and all(0 <= b[0] < b[2] <= legend["width"] and 0 <= b[1] < b[3] <= legend["height"] for b in boxes)
    clashes = overlaps(boxes)
    names = [label["text"] for label in legend["labels"]] + ["tile"] * len(legend["tiles"])
    assert clashes == [], [(names[i], boxes[i], names[j], boxes[j]) for i, j in clashes[:5]]


# -- pxr-free library ----------------------------------------------------------------
def test_tonemap_is_exposure_clamp_and_the_srgb_formula():
    x = np.linspace(0.0, 2.0, 401)[:, None].repeat(3, axis=1)
    for ev in (-1.0, 0.0, 1.5):
        want = srgb(np.clip(x * 2.0**ev, 0.0, 1.0))
        np.testing.assert_allclose(preview.tonemap(x, ev), want, atol=2e-5)
    assert preview.quantize(np.array([0.0, 0.5 / 255, 0.6 / 255, 1.0])).tolist() == [0, 0, 1, 255]


def test_png_layout_and_pixels_match_evaluate(tmp_path):
    probes = [make_probe(1), make_probe(2)]
    renders = [preview.render_probe(p, f"/World/p{i}", alphas=ALPHAS, resolution=RES) for i, p in enumerate(probes)]
    pv = preview.compose(renders)
    out = preview.write_png(pv, tmp_path / "strips.png")
    image = read_png(out)
    legend = json.loads(preview.legend_path(out).read_text())

    # Layout: one SHE row per material, no reference without a capture; labels that never overlap.
    assert (legend["height"], legend["width"]) == image.shape[:2]
    assert len(legend["tiles"]) == 2 * len(MATERIALS) * len(ALPHAS)
    assert {t["method"] for t in legend["tiles"]} == {"she"}
    assert legend["text_rendered"] is True
    assert_readable(legend)
    assert {"0.25", "0.64", "1.00", "dielectric", "gold", "SHE"} <= {label["text"] for label in legend["labels"]}
    # Labels are drawn in the label column (not only canvas colour there).
    canvas = preview.quantize(np.array(preview.CANVAS))  # the canvas colour is a display value
    label_column = image[:, : min(t["x"] for t in legend["tiles"]) - 4]
    assert np.any(np.abs(label_column.astype(int) - canvas.astype(int)).sum(-1) > 100)

    inside, n, v = front_view(RES)
    for t in legend["tiles"]:
        probe = probes[t["probe"]]
        f0 = np.array(MATERIALS[t["material"]])
        ev = legend["probes"][t["probe"]]["exposure"][t["material"]]
        want = srgb(np.clip(probe.evaluate(n, v, t["alpha"], f0=f0) * 2.0**ev, 0.0, 1.0)) * 255.0
        got = tile(image, t)
        assert np.max(np.abs(got[inside].astype(float) - want)) <= 0.51 + 255 * 2e-5
        assert np.all(got[~inside] == canvas)  # outside the sphere: canvas colour


def test_auto_exposure_maps_mean_she_luminance_to_the_key():
    render = preview.render_probe(make_probe(3), alphas=ALPHAS, resolution=RES)
    _, n, v = front_view(RES)
    for mat, f0 in MATERIALS.items():
        values = np.concatenate([make_probe(3).evaluate(n, v, a, f0=np.array(f0)) for a in ALPHAS])
        mean = np.mean(values @ np.array([0.2126, 0.7152, 0.0722]))
        assert preview.auto_exposure(render, mat) == pytest.approx(np.log2(0.18 / mean), rel=1e-9)


def test_reference_rows_and_error_numbers():
    env = sky()
    probe = make_probe(4)
    alphas = (0.36, 1.0)
    render = preview.render_probe(probe, "/p", env, alphas=alphas, resolution=RES, splitsum=False)
    assert render.methods == ["she", "reference"]
    inside, n, v = front_view(RES)
    ref_env = reference_environment(env)
    mats = list(MATERIALS)
    f0 = np.repeat(np.array([MATERIALS[m] for m in mats]), len(n), axis=0)  # both materials in one call
    rows = preview.error_rows(render)
    assert [(r["material"], r["alpha"]) for r in rows] == [(m, a) for m in mats for a in alphas]
    for i, a in enumerate(alphas):
        truth = reflectance(ref_env, np.tile(n, (len(mats), 1)), np.tile(v, (len(mats), 1)), a, f0=f0)
        for k, mat in enumerate(mats):
            want = truth[k * len(n) : (k + 1) * len(n)]
            np.testing.assert_allclose(render.images[("reference", mat)][i][inside], want, rtol=1e-9)
            she = probe.evaluate(n, v, a, f0=np.array(MATERIALS[mat]))
            row = rows[k * len(alphas) + i]
            assert row["mse_she"] == pytest.approx(np.mean((she - want) ** 2), rel=1e-9)
            assert row["mse_splitsum"] is None and row["ratio"] is None
    assert "dielectric" in preview.format_error_table([render])


def test_splitsum_rows_and_ratio():
    try:
        from usd_shexp.baselines.splitsum import SplitSum
    except ModuleNotFoundError:
        pytest.skip("usd_shexp.baselines.splitsum is not built yet")
    env = sky()
    baseline = SplitSum.from_environment(env, face_size=8, samples=32)
    render = preview.render_probe(make_probe(5), "/p", env, alphas=(0.5,), resolution=RES, splitsum=baseline)
    assert render.methods == ["she", "reference", "splitsum"]
    _, n, v = front_view(RES)
    truth = reflectance(reference_environment(env), n, v, 0.5, f0=0.04)
    ss = baseline.evaluate(n, v, 0.5, f0=np.array(MATERIALS["dielectric"]))
    row = preview.error_rows(render)[0]
    assert row["mse_splitsum"] == pytest.approx(np.mean((ss - truth) ** 2), rel=1e-6)
    assert row["ratio"] == pytest.approx(row["mse_she"] / row["mse_splitsum"])
    pv = preview.compose([render])
    assert len(pv.tiles) == 3 * len(MATERIALS)
    # The rows evaluate every alpha in one call: the pixels are those of one call per alpha, bit for bit.
    inside = front_view(RES)[0]
    two = preview.render_probe(make_probe(5), "/p", env, alphas=(0.5, 0.8), resolution=RES, splitsum=baseline)
    for i, a in enumerate((0.5, 0.8)):
        for mat, f0 in MATERIALS.items():
            want = baseline.evaluate(n, v, a, f0=np.array(f0))
            assert np.array_equal(two.images[("splitsum", mat)][i][inside], want)
            assert np.array_equal(two.images[("she", mat)][i][inside], make_probe(5).evaluate(n, v, a, f0=np.array(f0)))


def test_bad_arguments_are_clear():
    with pytest.raises(ValueError, match="view must be one of"):
        preview.render_probe(make_probe(1), view="sideways")
    with pytest.raises(ValueError, match=r"\.png"):
        preview.write_png(preview.compose([preview.render_probe(make_probe(1), resolution=8)]), "out.jpg")


# -- USD: stages on disk -------------------------------------------------------------
@pytest.fixture(scope="module")
def probe_stage(tmp_path_factory):
    """Three good probes (one with a capture), one broken one, under /World/Probes; a mesh elsewhere."""
    root = tmp_path_factory.mktemp("stage")
    sky().save(root / "sky.exr", dtype="float")
    stage = Usd.Stage.CreateNew(str(root / "probes.usda"))
    UsdGeom.Xform.Define(stage, "/World")
    UsdGeom.Mesh.Define(stage, "/World/Ground")
    for name, seed, err in (("a", 1, 0.02), ("b", 2, 0.04), ("c", 3, float("nan"))):
        write_probe(make_probe(seed, err), UsdGeom.Xform.Define(stage, f"/World/Probes/{name}").GetPrim())
    cap = stage.GetPrimAtPath("/World/Probes/a")
    cap.CreateAttribute("shexp:capture", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./sky.exr"))
    broken = UsdGeom.Xform.Define(stage, "/World/Probes/broken").GetPrim()
    write_probe(make_probe(9), broken)
    broken.GetAttribute(P).Set(Vt.Vec3fArray.FromNumpy(np.zeros((9, 3), np.float32)))
    stage.GetRootLayer().Save()
    return root / "probes.usda"


def test_find_select_and_statistics(probe_stage):
    stage = Usd.Stage.Open(str(probe_stage))
    probes = [str(p.GetPath()) for p in inspect.find_probe_prims(stage)]
    assert probes == ["/World/Probes/a", "/World/Probes/b", "/World/Probes/c", "/World/Probes/broken"]
    picked = inspect.probes_in_selection([stage.GetPrimAtPath("/World/Probes/b"), stage.GetPrimAtPath("/World")])
    assert [str(p.GetPath()) for p in picked] == ["/World/Probes/b", "/World/Probes/a", "/World/Probes/c",
                                                  "/World/Probes/broken"]
    assert inspect.probes_in_selection([stage.GetPrimAtPath("/World/Ground")]) == []

    stats = inspect.probe_statistics(inspect.find_probe_prims(stage))
    assert (stats["count"], stats["readable"], stats["with_capture"]) == (4, 3, 1)
    assert stats["degrees"] == {"P4/Q2": 3}
    assert stats["bytes"] == {"float32": 3 * 396, "float16": 3 * 198}
    assert stats["fit_error"] == {"min": 0.02, "median": 0.03, "max": 0.04, "unknown": 1}
    assert [u["path"] for u in stats["unreadable"]] == ["/World/Probes/broken"]
    assert "shexp:p" in stats["unreadable"][0]["reason"]
    text = inspect.format_statistics(stats)
    assert "1188 bytes as float32" in text and "P4/Q2 x 3" in text

    findings = inspect.validate_prims([stage.GetPrimAtPath("/World")])
    assert [(f.name, f.prim) for f in findings if f.severity == "error"] == [
        ("ShExpCoefficientCount", "/World/Probes/broken")
    ]


def test_unresolvable_capture_falls_back_to_she_only(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    prim = UsdGeom.Xform.Define(stage, "/P").GetPrim()
    probe = make_probe(6)
    probe.extra["capture"] = "./missing.exr"
    write_probe(probe, prim)
    renders, bad = inspect.render_prims([prim], alphas=(0.5,), resolution=8)
    assert [r.methods for r in renders] == [["she"]]
    assert len(bad) == 1 and "missing.exr" in str(bad[0]) and "does not resolve" in str(bad[0])


def test_cli_preview_writes_png_and_legend(probe_stage, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("USD_SHEXP_CACHE_DIR", str(tmp_path / "cache"))
    before = probe_stage.read_bytes()
    out = tmp_path / "preview.png"
    argv = ["preview", str(probe_stage), "-o", str(out), "--resolution", str(RES), "--alpha", "0.5",
            "--alpha", "1.0", "--no-reference", "--json"]
    assert main(argv) == 1  # the broken probe fails; the others are previewed
    captured = capsys.readouterr()
    legend = json.loads(captured.out)
    assert [p["name"] for p in legend["probes"]] == ["/World/Probes/a", "/World/Probes/b", "/World/Probes/c"]
    assert [f["path"] for f in legend["failed"]] == ["/World/Probes/broken"]
    assert "/World/Probes/broken" in captured.err
    assert read_png(out).shape[:2] == (legend["height"], legend["width"])
    assert json.loads(preview.legend_path(out).read_text())["tiles"] == legend["tiles"]
    assert probe_stage.read_bytes() == before  # the source layer is never modified
    assert not (tmp_path / "cache").exists()  # no capture, nothing cached

    # One prim, with its capture: reference and split-sum rows, error numbers against an independent
    # computation on the documented +z view (reference quadrature, split-sum chain, SHE).
    from usd_shexp.baselines.splitsum import SplitSum

    argv = ["preview", str(probe_stage), "--prim", "/World/Probes/a", "-o", str(out), "--resolution", "12",
            "--alpha", "0.5", "--material", "gold", "--splitsum-face", "8", "--splitsum-samples", "16", "--json"]
    assert main(argv) == 0
    legend = json.loads(capsys.readouterr().out)
    assert legend["probes"][0]["methods"] == ["she", "reference", "splitsum"]
    _, n, v = front_view(12)
    gold = np.array(MATERIALS["gold"])
    truth = reflectance(reference_environment(sky()), n, v, 0.5, f0=gold)
    she = np.mean((make_probe(1).evaluate(n, v, 0.5, f0=gold) - truth) ** 2)
    split = np.mean((SplitSum.from_environment(sky(), face_size=8, samples=16).evaluate(n, v, 0.5, f0=gold) - truth) ** 2)
    (row,) = legend["probes"][0]["errors"]
    assert (row["material"], row["alpha"]) == ("gold", 0.5)
    assert row["mse_she"] == pytest.approx(she, rel=1e-5)
    assert row["mse_splitsum"] == pytest.approx(split, rel=1e-5)
    assert row["ratio"] == pytest.approx(she / split, rel=2e-5)
    assert 1e-6 < split < 1e3 and row["ratio"] != 1.0

    # The per-capture work went to the cache (reference terms, split-sum levels); a second run reads
    # it and prints the same numbers; --no-cache neither reads nor writes it.
    entries = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert len(entries) == 2 and all(e.endswith(".npz") for e in entries)
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["probes"][0]["errors"] == legend["probes"][0]["errors"]
    monkeypatch.setenv("USD_SHEXP_CACHE_DIR", str(tmp_path / "other"))
    assert main(argv + ["--no-cache"]) == 0
    assert json.loads(capsys.readouterr().out)["probes"][0]["errors"] == legend["probes"][0]["errors"]
    assert not (tmp_path / "other").exists()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--prim", "/World/Nope"], "no such prim"),
        (["--prim", "/World/Ground"], "neither a probe"),
        (["--resolution", "2"], "--resolution"),
    ],
)
def test_cli_usage_errors(probe_stage, tmp_path, capsys, extra, message):
    assert main(["preview", str(probe_stage), "-o", str(tmp_path / "x.png")] + extra) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_cli_missing_stage(tmp_path, capsys):
    assert main(["preview", str(tmp_path / "missing.usda"), "-o", str(tmp_path / "x.png")]) == 2
    assert "no such stage file" in capsys.readouterr().err


# -- usdview plugin --------------------------------------------------------------------
def test_plugin_reports(probe_stage):
    from usd_shexp.usd import usdview_plugin as plugin

    stage = Usd.Stage.Open(str(probe_stage))
    assert "3 readable" in plugin.statistics_report(stage)
    assert "ShExpCoefficientCount" in plugin.validation_report([stage.GetPrimAtPath("/World/Probes/broken")])
    assert "No findings" in plugin.validation_report([stage.GetPrimAtPath("/World/Probes/b")])
    image, text = plugin.preview_report([stage.GetPrimAtPath("/World/Ground")])
    assert image is None and "No probes" in text
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pv, text = plugin.preview_report([stage.GetPrimAtPath("/World/Probes/b")])
    assert pv.image.dtype == np.uint8 and pv.image.ndim == 3 and "no capture" in text


# STAND-IN, not usdview: a minimal pxr.Usdviewq.plugin with the interfaces usdview's
# plugin.py gives containers (PluginContainer as a defined Tf.Type; PluginRegistry's
# registerCommandPlugin/getCommandPlugin; PluginUIBuilder.findOrCreateMenu; PluginMenu's
# addItem/addSeparator) and a UsdviewApi with the selection calls the plugin uses.
_STANDIN = r'''
import json, sys, types
import pxr
from pxr import Tf

class PluginContainer(object):
    pass
PluginContainer.__module__ = "pxr.Usdviewq.plugin"
standin = types.ModuleType("pxr.Usdviewq.plugin")
standin.PluginContainer = PluginContainer
standin.PluginContainerTfType = Tf.Type.Define(PluginContainer)
package = types.ModuleType("pxr.Usdviewq")
package.plugin = standin
sys.modules["pxr.Usdviewq"], sys.modules["pxr.Usdviewq.plugin"] = package, standin
pxr.Usdviewq = package

class Command:
    def __init__(self, name, displayName, callback, description, api):
        self.name, self.displayName, self.description = name, displayName, description
        self._callback, self._api = callback, api
    def run(self):
        return self._callback(self._api)

class Registry:
    def __init__(self, api):
        self.api, self.commands = api, {}
    def registerCommandPlugin(self, name, displayName, callback, description=""):
        assert name not in self.commands, name
        self.commands[name] = Command(name, displayName, callback, description, self.api)
        return self.commands[name]
    def getCommandPlugin(self, name):
        return self.commands.get(name)

class Menu:
    def __init__(self):
        self.items = []
    def addItem(self, command, shortcut=None):
        self.items.append(command.displayName)
    def addSeparator(self):
        self.items.append("---")

class UIBuilder:
    def __init__(self):
        self.menus = {}
    def findOrCreateMenu(self, name):
        return self.menus.setdefault(name, Menu())

class Api:
    def __init__(self, stage):
        self.stage, self.selected, self.status = stage, [], []
        self.dataModel = types.SimpleNamespace()
    def ClearPrimSelection(self):
        self.selected = []
    def AddPrimToSelection(self, prim):
        self.selected.append(str(prim.GetPath()))
    def PrintStatus(self, msg):
        self.status.append(msg)

from usd_shexp.plugins import register_plugins
register_plugins()
from pxr import Plug, Usd

# usdview's loadPlugins: derived types of PluginContainer -> their plugin -> Load -> pythonClass().
found = []
for t in Plug.Registry.GetAllDerivedTypes(standin.PluginContainerTfType):
    plugin = Plug.Registry().GetPluginForType(t)
    if plugin is None or not plugin.name.startswith("usd_shexp"):
        continue
    heavy_before = sorted(m for m in ("OpenImageIO", "PyOpenColorIO", "scipy", "trimesh") if m in sys.modules)
    plugin.Load()
    found.append((t.typeName, plugin.name, plugin.isPythonModule, t.pythonClass is not None))
    container = t.pythonClass()
api = Api(Usd.Stage.Open(sys.argv[1]))
heavy = sorted(m for m in ("OpenImageIO", "PyOpenColorIO", "scipy", "trimesh", "usd_shexp.qa.preview",
                           "usd_shexp.usd.inspect", "usd_shexp.usd.validators") if m in sys.modules)
registry, ui = Registry(api), UIBuilder()
container.registerPlugins(registry, api)
container.configureView(registry, ui)
count = registry.getCommandPlugin("ShExpProbes.selectAll").run()
print(json.dumps({"found": found, "heavy": heavy, "commands": sorted(registry.commands),
                  "menus": {k: m.items for k, m in ui.menus.items()}, "selected": api.selected,
                  "count": count, "status": api.status}))
'''


def test_plugin_registers_with_usdview_standin(probe_stage):
    env = dict(os.environ)
    env.pop("PXR_PLUGINPATH_NAME", None)
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(_STANDIN), str(probe_stage)], capture_output=True,
                          text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["found"] == [
        ["usd_shexp.usd.usdview_plugin.ShExpProbesContainer", "usd_shexp.usd.usdview_plugin", True, True]
    ]
    assert result["heavy"] == []  # nothing heavy is imported at usdview start-up
    assert result["commands"] == ["ShExpProbes.preview", "ShExpProbes.selectAll", "ShExpProbes.statistics",
                                  "ShExpProbes.validate"]
    assert result["menus"] == {"SHE Probes": ["Preview selected probes", "Validate selected probes", "---",
                                              "Select all probes", "Probe statistics"]}
    assert result["count"] == 4
    assert result["selected"] == ["/World/Probes/a", "/World/Probes/b", "/World/Probes/c", "/World/Probes/broken"]
    assert result["status"] == ["SHE Probes: selected 4 probes"]


def _spots(count: int):
    """``count`` small lat-long captures that differ in one texel, and a copy of the first."""
    envs = []
    for i in range(count):
        data = sky().data.copy()
        data[5, i] = (4.0, 3.0, 2.0)
        envs.append(Environment.from_latlong(data))
    return envs + [Environment.from_latlong(envs[0].data.copy())]


def _precompute_then_render(envs, jobs):
    from usd_shexp.envmap.capture_cache import ArrayCache
    from usd_shexp.qa.preview_captures import precompute

    cache = ArrayCache(None)
    opts = dict(alphas=(0.5,), resolution=12, splitsum_face=8, splitsum_samples=16)
    done = precompute(envs, cache, preview.view_samples(12), "+z", (0.5,), face=8, samples=16, jobs=jobs)
    misses = cache.misses
    renders = [preview.render_probe(make_probe(1), "/p", env, cache=cache, **opts) for env in envs]
    assert cache.misses == misses  # every capture's work was there
    fresh = [preview.render_probe(make_probe(1), "/p", env, **opts) for env in envs]
    for r, f in zip(renders, fresh):
        assert preview.error_rows(r) == preview.error_rows(f)
        for key in f.images:
            assert np.array_equal(r.images[key], f.images[key])
    return done


def test_precompute_fills_the_cache_once_per_distinct_capture():
    from usd_shexp import task_pool

    assert _precompute_then_render(_spots(2), jobs=2) == 2  # 3 captures, 2 distinct; few: in this process
    assert [task_pool.pool_size(n, 2) for n in (1, 4, 5, 40)] == [1, 1, 2, 2]


@pytest.mark.slow
def test_precompute_of_many_captures_in_one_batch_gives_the_same_pixels():
    assert _precompute_then_render(_spots(5), jobs=2) == 5  # 5 distinct captures' reference terms in one batch


def test_probe_lights_in_statistics_legend_and_plugin_report(tmp_path):
    """A probe's lights: counted by the statistics (and usdview's report), listed exactly in the preview legend."""
    from usd_shexp.usd.usdview_plugin import statistics_report

    stage = Usd.Stage.CreateNew(str(tmp_path / "lit.usda"))
    lights = np.array([[0, 1, 0, 3e4, 2.5e4, 2e4, 0.53], [0.6, 0, 0.8, 1.5, 1.25, 1, 12.0], [0, 0, -1, 0.1, 0.2, 0.3, 0]], np.float32)
    lit = make_probe(4)
    lit.lights = lights
    write_probe(lit, UsdGeom.Xform.Define(stage, "/World/Lit").GetPrim())
    write_probe(make_probe(5), UsdGeom.Xform.Define(stage, "/World/Plain").GetPrim())
    stage.GetRootLayer().Save()
    prims = inspect.find_probe_prims(stage)
    stats = inspect.probe_statistics(prims)
    assert stats["lights"] == {"total": 3, "probes": 1, "max": 3}
    assert "probe lights: 3 on 1 probes (at most 3 on one)" in inspect.format_statistics(stats)
    assert "probe lights: 3 on 1 probes" in statistics_report(stage)
    renders, bad = inspect.render_prims(prims, reference=False, resolution=RES, alphas=ALPHAS)
    legend = preview.compose(renders).legend()
    assert bad == [] and [p["name"] for p in legend["probes"]] == ["/World/Lit", "/World/Plain"]
    assert np.asarray(legend["probes"][0]["lights"], np.float32).tobytes() == lights.tobytes()
    assert legend["probes"][1]["lights"] == []
