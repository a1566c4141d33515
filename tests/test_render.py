"""``usd-shexp render``: real stages on disk, real llvmpipe GL, real Embree captures, real EXR files.

The frames are checked against independent numbers: ``ShExpProbe.evaluate``
of the probe written on the stage (and of the blend docs/engine.md
describes, computed here from its formulas), ``SplitSum.evaluate`` of a
chain prefiltered here, and a capture at the pixel's point integrated by
``reflectance``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

from engine_fixtures import random_probe
from envs import sun_and_sky
from usd_shexp.baselines.reference import reflectance
from usd_shexp.baselines.splitsum import SplitSum
from usd_shexp.capture.raycast import CaptureRenderer
from usd_shexp.cli import main
from usd_shexp.envmap.environment import CUBE, Environment
from usd_shexp.model.probe import ShExpProbe
from usd_shexp.render.cube_chains import FACE, SAMPLES, chain_source
from usd_shexp.render.reference_pixels import OFFSET, ReferenceSettings
from usd_shexp.usd.probe_io import write_probe
from usd_shexp.usd.render_stage import RenderError, render_stage
from usd_shexp.usd.scene.scene_reader import read_scene

REPO = Path(__file__).resolve().parents[1]
SMALL = ReferenceSettings(face_size=16, supersample=1, jobs=2)
#: float32 records through the decoder (docs/engine.md's budget), and split-sum's RGBA16F chain read by GL's
#: trilinear filter (half-float texels, 8-bit filter weights) against the float32 numpy chain
SHE_BUDGET, SPLITSUM_BUDGET = 1e-3, 2e-3


@pytest.fixture(scope="module", autouse=True)
def egl():
    from usd_shexp.render.gl import GLUnavailable, create_context

    try:
        create_context().release()
    except GLUnavailable as exc:
        pytest.fail(f"{exc}: the render tests need a headless EGL context", pytrace=False)


def _material(stage, path, roughness, metallic, colour):
    mat = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, path + "/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*colour))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(roughness)
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(metallic)
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat


def _quad(stage, path, x0, x1, y0, y1, material):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([(x0, y0, 0), (x1, y0, 0), (x1, y1, 0), (x0, y1, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)


def _probe(stage, folder, path, position, probe, env, radius=None):
    xf = UsdGeom.Xform.Define(stage, path)
    xf.AddTranslateOp().Set(Gf.Vec3d(*position))
    name = path.rsplit("/", 1)[1] + ".exr"
    env.save(os.path.join(folder, name), dtype="half")
    probe.extra["capture"] = f"./{name}"
    if radius is not None:
        probe.extra["influence_radius"] = radius
    write_probe(probe, xf.GetPrim())


def probe_stage(folder, probes, quad, camera=(0.0, 0.0, 3.0), focal=50.0, look_away=False, roughness=0.7,
                metallic=0.0, colour=(0.9, 0.6, 0.3)) -> str:
    """A Y-up metre stage: a quad facing +Z, a box beside it, a grey dome and a sun, a camera on +Z looking
    down -Z (or away from everything), the authored ``probes`` ``[(path, position, probe, capture env, radius)]``."""
    path = os.path.join(folder, "scene.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.Xform.Define(stage, "/World")
    _quad(stage, "/World/Quad", *quad, _material(stage, "/World/Looks/Quad", roughness, metallic, colour))
    box = UsdGeom.Cube.Define(stage, "/World/Box")
    box.CreateSizeAttr(0.4)
    box.AddTranslateOp().Set(Gf.Vec3d(quad[1] + 0.5, 0.0, 0.3))
    UsdShade.MaterialBindingAPI.Apply(box.GetPrim()).Bind(_material(stage, "/World/Looks/Box", 0.5, 0.0, (0.2, 0.5, 0.8)))
    dome = UsdLux.DomeLight.Define(stage, "/World/Sky")
    dome.CreateColorAttr(Gf.Vec3f(0.6, 0.7, 0.9))
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(3.0)
    sun.AddRotateXYZOp().Set(Gf.Vec3f(-40.0, 30.0, 0.0))
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.CreateFocalLengthAttr(focal)
    cam.AddTranslateOp().Set(Gf.Vec3d(*camera))
    if look_away:
        cam.AddRotateYOp().Set(180.0)
    for args in probes:
        _probe(stage, folder, *args)
    stage.GetRootLayer().Save()
    return path


def tinted(env: Environment, tint) -> Environment:
    return Environment(np.roll(env.data, 1, axis=0) * np.asarray(tint, np.float32), CUBE)


def test_single_probe_pixels_are_the_probe_evaluated(tmp_path):
    """One probe at the quad's centre, nothing near: every SHE pixel is ShExpProbe.evaluate at its n, v, alpha;
    every split-sum pixel is SplitSum.evaluate of the probe's capture; the pixels see the quad as drawn."""
    probe = random_probe(np.random.default_rng(5))
    env = sun_and_sky(16)
    stage = probe_stage(str(tmp_path), [("/World/Probe", (0.0, 0.0, 0.0), probe, env, None)], (-0.5, 0.5, -0.5, 0.5))
    result = render_stage(stage, str(tmp_path / "out"), size=(48, 36), reference_samples=40, dtype="float32",
                          reference=SMALL)
    s = result.samples
    on_quad = s["material"] == 1  # scene material 1: the quad's
    assert on_quad.sum() > 10
    x, n, v = s["position"][on_quad], s["normal"][on_quad], s["view"][on_quad]
    assert np.abs(x[:, 2]).max() < 1e-5 and np.abs(x[:, :2]).max() <= 0.5 + 1e-5
    np.testing.assert_allclose(n, np.tile([0.0, 0.0, 1.0], (len(n), 1)), atol=1e-6)
    want_v = np.array([0.0, 0.0, 3.0]) - x
    np.testing.assert_allclose(v, want_v / np.linalg.norm(want_v, axis=1, keepdims=True), atol=1e-6)
    alpha, f0 = s["alpha"][on_quad], s["f0"][on_quad]
    np.testing.assert_allclose(alpha, 0.49, rtol=1e-6)  # roughness 0.7
    np.testing.assert_allclose(f0, 0.04, rtol=1e-6)  # metallic 0, ior 1.5
    want = probe.evaluate(n, v, alpha, f0)
    err = np.abs(s["she"][on_quad] - want) / np.abs(want)
    print(f"SHE pixel vs evaluate: max relative {err.max():.3g}")
    assert err.max() < SHE_BUDGET
    chain = SplitSum.from_environment(chain_source(env, FACE), FACE, SAMPLES, alphas=[0.49])
    want_ss = chain.evaluate(n, v, alpha, f0)
    err_ss = np.abs(s["splitsum"][on_quad] - want_ss) / np.abs(want_ss)
    print(f"split-sum pixel vs SplitSum.evaluate: max relative {err_ss.max():.3g}")
    assert err_ss.max() < SPLITSUM_BUDGET
    # the nearest probe is at distance |x|: pixels at the quad's centre count as "at a probe"
    np.testing.assert_allclose(s["probe_distance"], np.linalg.norm(s["position"], axis=1), rtol=1e-6)
    files = sorted(os.listdir(tmp_path / "out"))
    assert files == sorted([f"{f}.{e}" for f in ("she", "splitsum", "reference", "error_she", "error_splitsum")
                            for e in ("exr", "png")] + ["render.json", "samples.npz"])


def test_reference_pixel_is_the_quadrature_of_a_capture_there(tmp_path):
    """A reference pixel is the GGX quadrature of a capture taken at that pixel's own surface point."""
    probe = random_probe(np.random.default_rng(6))
    stage = probe_stage(str(tmp_path), [("/World/Probe", (0.0, 0.0, 1.0), probe, sun_and_sky(16), None)],
                        (-0.5, 0.5, -0.5, 0.5), focal=20.0, metallic=1.0)
    result = render_stage(stage, None, size=(40, 30), reference_samples=60, reference=SMALL)
    s = result.samples
    scene = read_scene(Usd.Stage.Open(stage))
    renderer = CaptureRenderer(scene)
    boxes = np.flatnonzero(s["material"] == 2)
    assert len(boxes) and (s["material"] == 1).sum(), "both materials (alpha 0.49 and 0.25) in the sample"
    for i in sorted(set(range(0, len(s["pixel"]), 6)) | set(boxes[:3].tolist())):
        point = s["position"][i] + OFFSET * renderer.scale * s["normal"][i]
        env = Environment(renderer.capture(point, SMALL.face_size, 1, SMALL.supersample), CUBE)
        want = reflectance(env, s["normal"][i:i + 1], s["view"][i:i + 1], s["alpha"][i], s["f0"][i])[0]
        np.testing.assert_allclose(s["reference"][i], want, rtol=1e-9)
    gold = s["material"] == 1  # metallic 1: F0 is the base colour
    np.testing.assert_allclose(s["f0"][gold], np.tile([0.9, 0.6, 0.3], (gold.sum(), 1)), rtol=1e-6)
    assert result.statistics["reference_pixels"] == 60 and result.statistics["she"] > 0


def test_two_probes_blend_as_the_docs_describe(tmp_path):
    """Two authored probes: SHE is the probe of the influence-weighted coefficients (log space), split-sum the
    same weights' linear blend of the two chains (docs/engine.md, "Influence and blending")."""
    rng = np.random.default_rng(7)
    a, b = random_probe(rng), random_probe(rng)
    b.p[0] += 4.0  # B about 3 times as bright as A: a geometric blend is far from a linear one
    env_a, env_b = sun_and_sky(16), tinted(sun_and_sky(16), (0.4, 0.8, 1.6))
    pa, pb, radius = np.array([-0.8, 0.0, 0.2]), np.array([0.8, 0.0, 0.2]), 1.4
    stage = probe_stage(str(tmp_path), [("/World/A", pa, a, env_a, radius), ("/World/B", pb, b, env_b, radius)],
                        (-1.5, 1.5, -0.4, 0.4), camera=(0.0, 0.0, 3.0), focal=18.0)
    result = render_stage(stage, None, size=(64, 32), reference_samples=300, dtype="float32", reference=SMALL)
    s = result.samples
    sel = s["material"] == 1
    x, n, v, alpha, f0 = (s[k][sel] for k in ("position", "normal", "view", "alpha", "f0"))
    w = np.stack([np.clip(1 - np.sum((x - p) ** 2, axis=1) / radius**2, 0, None) ** 2 for p in (pa, pb)], axis=1)
    nearest = np.argmin([np.linalg.norm(x - p, axis=1) for p in (pa, pb)], axis=0)
    none = w.sum(axis=1) == 0
    w[none, nearest[none]] = 1.0
    w /= w.sum(axis=1, keepdims=True)
    both = (w.min(axis=1) > 0.2)
    assert both.sum() > 20, "the frame should hold real blends"
    want = np.empty((len(x), 3))
    for i in range(len(x)):
        blended = ShExpProbe(p=w[i, 0] * a.p + w[i, 1] * b.p, q=w[i, 0] * a.q + w[i, 1] * b.q,
                             p_degree=a.p_degree, q_degree=a.q_degree)
        want[i] = blended.evaluate(n[i:i + 1], v[i:i + 1], alpha[i], f0[i])[0]
    err = np.abs(s["she"][sel] - want) / np.abs(want)
    print(f"two-probe SHE blend: max relative {err.max():.3g} over {len(x)} pixels ({both.sum()} blends)")
    assert err.max() < SHE_BUDGET
    linear = w[:, :1] * a.evaluate(n, v, alpha, f0) + w[:, 1:] * b.evaluate(n, v, alpha, f0)
    assert (np.abs(linear - want) / want)[both].max() > 20 * SHE_BUDGET  # the test tells log space from linear
    chains = [SplitSum.from_environment(chain_source(e, FACE), FACE, SAMPLES, alphas=[0.49]) for e in (env_a, env_b)]
    want_ss = w[:, :1] * chains[0].evaluate(n, v, alpha, f0) + w[:, 1:] * chains[1].evaluate(n, v, alpha, f0)
    err_ss = np.abs(s["splitsum"][sel] - want_ss) / want_ss
    print(f"two-probe split-sum blend: max relative {err_ss.max():.3g}")
    assert err_ss.max() < SPLITSUM_BUDGET


def _bad(args, capsys, output):
    assert main(["render", *args, "-o", str(output)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("usd-shexp render: error:")
    assert not output.exists() and not [p for p in output.parent.iterdir() if p.name.startswith(f".{output.name}")]
    return err


def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys):
    probe = random_probe(np.random.default_rng(8))
    stage = probe_stage(str(tmp_path), [("/World/Probe", (0.0, 0.0, 1.0), probe, sun_and_sky(8), None)],
                        (-0.5, 0.5, -0.5, 0.5))
    err = _bad([stage, "--camera", "/World/Sky"], capsys, tmp_path / "o1")
    assert "/World/Sky is a DomeLight, not a UsdGeomCamera" in err
    assert "/World/Nope: no such prim" in _bad([stage, "--camera", "/World/Nope"], capsys, tmp_path / "o2")
    (tmp_path / "away").mkdir()
    away = probe_stage(str(tmp_path / "away"), [("/World/Probe", (0, 0, 1), probe, sun_and_sky(8), None)],
                       (-0.5, 0.5, -0.5, 0.5), look_away=True)
    assert "camera /World/Camera sees no geometry" in _bad([away, "--size", "32", "24"], capsys, tmp_path / "o3")
    courtyard = str(REPO / "samples" / "courtyard" / "courtyard.usda")
    assert "no baked probes" in _bad([courtyard], capsys, tmp_path / "o4")


def test_no_egl_context_is_one_line(tmp_path):
    """EGL with no vendor library (glvnd finds no driver): exit 2, one line, nothing written."""
    probe = random_probe(np.random.default_rng(9))
    stage = probe_stage(str(tmp_path), [("/World/Probe", (0.0, 0.0, 1.0), probe, sun_and_sky(8), None)],
                        (-0.5, 0.5, -0.5, 0.5))
    env = {**os.environ, "__EGL_VENDOR_LIBRARY_FILENAMES": str(tmp_path / "none.json"),
           "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "usd_shexp", "render", stage, "-o", str(out)], env=env,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "no headless EGL OpenGL 4.3 context" in lines[0]
    assert not out.exists()


def test_api_refuses_what_the_cli_refuses(tmp_path):
    with pytest.raises(RenderError, match="no such stage file"):
        render_stage(str(tmp_path / "missing.usda"), None)


@pytest.mark.slow
def test_shipped_sample_renders(tmp_path):
    """The shipped courtyard, baked small, renders from its camera with every output file."""
    from usd_shexp.usd.bake import BakeOptions, bake_stage

    layer = str(tmp_path / "baked" / "courtyard_probes.usda")
    baked = bake_stage(str(REPO / "samples" / "courtyard" / "courtyard.usda"), layer,
                       BakeOptions(capture_size=16, supersample=1, fit_samples=256, target_face=8, jobs=0))
    assert baked.exit_code == 0
    out = tmp_path / "frame"
    assert main(["render", layer, "-o", str(out), "--size", "96", "54", "--reference-samples", "64",
                 "--reference-face", "16", "--json"]) == 0
    s = __import__("json").loads((out / "render.json").read_text())
    assert s["camera"] == "/World/Cameras/Main" and s["statistics"]["reference_pixels"] == 64
    assert s["statistics"]["she"] > 0 and s["statistics"]["splitsum"] > 0


@pytest.mark.slow
def test_validate_report_shows_the_cameras_frames(tmp_path):
    """validate --report renders the stage's camera (SHE, split-sum, reference, both errors) into its Frames
    section; report.json carries the frame's statistics."""
    import json

    probe = random_probe(np.random.default_rng(5))
    stage = probe_stage(str(tmp_path), [("/World/Probe", (0.0, 0.0, 0.0), probe, sun_and_sky(16), None)],
                        (-0.5, 0.5, -0.5, 0.5))
    qa = tmp_path / "qa"
    code = main(["validate", stage, "--report", str(qa), "--report-size", "12", "--qa-resolution", "8",
                 "--report-frame-size", "48", "27", "--json"])
    assert code in (0, 1)  # a random probe may fail the QA gate: the frames are what is checked here
    (frame,) = json.loads((qa / "report.json").read_text())["frames"]
    assert frame["camera"] == "/World/Camera" and frame["statistics"]["pixels"] > 0
    assert frame["statistics"]["she"] > 0 and frame["statistics"]["splitsum"] > 0
    extra = sorted(os.listdir(qa / "images" / "extra"))
    assert [name.split("_", 1)[1] for name in extra] == [f"{n}.png" for n in
                                                           ("she", "splitsum", "reference", "error_she", "error_splitsum")]
    page = (qa / "index.html").read_text()
    assert "<h2>Frames</h2>" in page and page.count('src="images/extra/') == 5
    assert main(["validate", stage, "--report", str(tmp_path / "qa0"), "--report-size", "12", "--qa-resolution", "8",
                 "--report-frames", "0"]) in (0, 1)
    assert not (tmp_path / "qa0" / "images" / "extra").exists()


@pytest.mark.parametrize("dtype, median, volumes", [("float32", 1e-5, 1), ("float16", 3e-4, 1), ("float32", 1e-5, 2)])
def test_volume_only_pixels_take_the_volume_texture_and_match_the_buffer_path(tmp_path, dtype, median, volumes):
    """The SHE pass shades the pixels whose blend is the volume's alone through the exported volume texture
    (docs/engine.md's engine path) and every other pixel through the buffer: the frame matches an all-buffer
    frame (float16: the texture's float16 light powers against the buffer's float32 rows), and differs
    from it only where numpy's composition of the blend says the volume alone shades the point.
    Two volumes: a copy of the first 9 units along -x, so each draw takes its own volume's pixels.  The tail
    (at most 1.0e-3 in 1,366 pixels) is where the sampler's and the buffer's blend arithmetic differ in the
    last bits between random neighbouring probes."""
    from engine_fixtures import probe_stage
    from usd_shexp.render.camera import Camera, look_at
    from usd_shexp.render.gl import create_context
    from usd_shexp.render.raster import GBuffer
    from usd_shexp.render.shading import Bundle, Shading
    from usd_shexp.usd.export_stage import export_stage

    probe_stage(str(tmp_path / "scene.usda"), seed=3, q_degree=3, t_degree=2, attenuation=(0.3, 0.1, 0.0),
                p_alpha_degrees=(2, 1), q_alpha_degree=1, lights=2, angle=(1.0, 10.0))
    if volumes == 2:
        layer = Sdf.Layer.FindOrOpen(str(tmp_path / "scene.usda"))
        assert Sdf.CopySpec(layer, "/World/Volume", layer, "/World/VolumeFar")
        stage = Usd.Stage.Open(layer)
        shift = stage.GetPrimAtPath("/World/VolumeFar").GetAttribute("xformOp:translate")
        shift.Set(shift.Get() - Gf.Vec3d(9, 0, 0))
        layer.Save()
    export_stage(str(tmp_path / "scene.usda"), str(tmp_path / "out"), dtype=dtype)
    bundle = Bundle(str(tmp_path / "out"))
    assert list(bundle.textures) == list(range(volumes))
    rng = np.random.default_rng(8)
    w, h = 48, 32
    vol = bundle.manifest["volumes"][0]
    lo, hi = np.asarray(vol["origin"]), np.asarray(vol["origin"]) + np.asarray(vol["spacing"]) * (np.asarray(vol["dims"]) - 1)
    x = rng.uniform(lo - (4.0 + 9.0 * (volumes - 1), 1.0, 1.0), hi + 0.5, (h, w, 3))  # the grids, away from ProbeB
    normal = rng.normal(size=(h, w, 3))
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    covered = rng.uniform(size=(h, w)) < 0.9
    position = np.concatenate([x, covered[..., None]], -1).astype(np.float32)
    normal4 = np.concatenate([normal, rng.integers(0, 2, (h, w, 1))], -1).astype(np.float32)
    ctx = create_context()
    textures = [ctx.texture((w, h), 4, np.ascontiguousarray(a[::-1]).tobytes(), dtype="f4") for a in (position, normal4)]
    gbuffer = GBuffer(textures[0], textures[1], position, normal4)
    camera = Camera(look_at(hi + 3.0, lo, (0, 1, 0)), np.eye(4), (w, h), "test")
    materials = np.array([[0.04, 0.04, 0.04, 0.2], [1.0, 0.78, 0.34, 0.6]], np.float32)
    frames = []
    for use_textures in (True, False):
        shading = Shading(ctx, bundle, materials, volume_textures=use_textures)
        frames.append(shading.she(gbuffer, camera)[0])
        shading.release()
    gbuffer.release()
    ctx.release()
    got, want = frames
    assert np.all(np.isfinite(got)) and np.all(got[~covered] == 0) and np.all(want[~covered] == 0)
    err = np.abs(got - want).max(-1) / np.maximum(np.abs(want).max(-1), 1e-6)
    # numpy's composition: no authored probe's influence sphere holds x (the volume's cells all hold probes
    # but one, so a corner of every cell does)
    authored = [r for r in bundle.manifest["records"] if r.get("volume") is None]
    assert len(authored) == 2
    inside = np.zeros((h, w), bool)
    for r in authored:
        inside |= np.linalg.norm(x - np.asarray(r["position"]), axis=-1) < r["influenceRadius"]
    volume_only = covered & ~inside
    assert 0.25 < volume_only.mean() < 0.85
    assert err[covered].max() < 3e-3 and np.median(err[volume_only]) < median and np.percentile(err[covered], 99) < 10 * median
    assert np.all(err[covered & inside] < 1e-6)  # the buffer path in both frames
    assert np.mean(err[volume_only] > 0) > 0.5  # the texture path: the sampler's arithmetic, not the buffer's
