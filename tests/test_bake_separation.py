"""``bake --separate-lights``: real stages on disk, real EXR captures, Embree ray casts.

A sky with a sun disc of known direction, size and radiance: a bake with
``dome-peak`` records the sun in the layer and its --json, and the written
captures lack exactly the sun's excess; ``distant`` leaves a DistantLight's
splat out of a ray-cast capture while the lit surfaces stay as they were.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from usd_shexp.plugins import register_plugins

register_plugins()

from pxr import Gf, Sdf, UsdLux  # noqa: E402

from usd_shexp.envmap import latlong  # noqa: E402
from usd_shexp.cli import main  # noqa: E402
from usd_shexp.envmap.environment import Environment  # noqa: E402
from usd_shexp.fitting.light_separation import LUMINANCE  # noqa: E402
from usd_shexp.usd.bake import BakeOptions, bake_stage  # noqa: E402

from test_bake import SMALL, add_box, add_dome, add_probe, new_stage  # noqa: E402

SUN = np.array([0.5, 0.6, 0.62]) / np.linalg.norm([0.5, 0.6, 0.62])
SUN_HALF = np.radians(4.0)
SUN_RADIANCE = np.array([3000.0, 2700.0, 2200.0])


def write_sunny_sky(path: str, height: int = 64) -> Environment:
    """A smooth sky plus a uniform sun disc (area-averaged over 4 x 4 sub-texels)."""
    k = 4
    d = latlong.texel_directions(height * k, 2 * height * k)
    w = latlong.texel_solid_angles(height * k, 2 * height * k)
    cover = ((d @ SUN >= np.cos(SUN_HALF)) * w).reshape(height, k, 2 * height, k).sum((1, 3))
    cover /= w.reshape(height, k, 2 * height, k).sum((1, 3))
    c = latlong.texel_directions(height, 2 * height)
    sky = np.stack([0.6 + 0.3 * c[..., 1], 0.7 + 0.2 * c[..., 0], 0.9 + 0.1 * c[..., 1]], -1)
    env = Environment.from_latlong(sky + cover[..., None] * SUN_RADIANCE)
    env.save(path, dtype="float")
    return Environment.load(path)


def _power(env: Environment) -> np.ndarray:
    return env.solid_angles() @ env.radiance().astype(np.float64)


def _dome_stage(tmp_path) -> str:
    os.makedirs(tmp_path / "src", exist_ok=True)
    write_sunny_sky(str(tmp_path / "src" / "sky.exr"))
    stage = new_stage(str(tmp_path / "src" / "dome.usda"))
    add_dome(stage, "./sky.exr")
    add_probe(stage, "/World/P0", (0, 1, 0))
    stage.GetRootLayer().Save()
    return str(tmp_path / "src" / "dome.usda")


def test_dome_peak_is_recorded_and_the_capture_lacks_its_excess(tmp_path, capsys):
    src = _dome_stage(tmp_path)
    sky = Environment.load(str(tmp_path / "src" / "sky.exr"))
    opts = {**SMALL, "capture_size": 32}
    plain = bake_stage(src, str(tmp_path / "a" / "p.usda"), BakeOptions(**opts))
    code = main(["bake", src, "-o", str(tmp_path / "b" / "p.usda"), "--separate-lights", "dome-peak", "--capture-size",
                 "32", "--supersample", "1", "--fit-samples", "256", "--target-face", "8", "-j", "0", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and plain.exit_code == 0 and plain.separated == {}
    rec = out["separatedLights"]["/World/Sky"]
    assert rec["kind"] == "dome-peak" and rec["source"] == "/World/Sky"
    assert np.degrees(np.arccos(min(1.0, np.dot(rec["direction"], SUN)))) < 0.5
    assert abs(rec["angle"] - 8.0) < 1.5  # a 64-row texture: 2.8 degree texels
    total = _power(sky)
    # the excess over 20 x the mean luminance of the texels near the sun, and about the sun's own power
    lum = sky.radiance().astype(np.float64) @ LUMINANCE
    level = 20.0 * np.dot(total, LUMINANCE) / (4 * np.pi)
    over = (lum > level) & (sky.texel_directions() @ SUN > np.cos(np.radians(12)))
    excess = (sky.radiance()[over] * (1 - level / lum[over])[:, None] * sky.solid_angles()[over, None]).sum(0)
    np.testing.assert_allclose(rec["power"], excess, rtol=1e-6)
    np.testing.assert_allclose(rec["power"], SUN_RADIANCE * 2 * np.pi * (1 - np.cos(SUN_HALF)), rtol=0.1)
    assert abs(rec["powerShare"] - np.dot(rec["power"], LUMINANCE) / np.dot(total, LUMINANCE)) < 1e-9
    # the layer says the same (USD types), and the beauty render is untouched: no light was added
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "b" / "p.usda"))
    entry = layer.customLayerData["usdShExp"]["separatedLights"]["/World/Sky"]
    assert entry["kind"] == "dome-peak" and isinstance(entry["direction"], Gf.Vec3d)
    np.testing.assert_allclose(tuple(entry["power"]), rec["power"])
    assert layer.customLayerData["usdShExp"]["settings"]["separate_lights"] == "dome-peak"
    assert light_prims(str(tmp_path / "b" / "p.usda")) == ["/World/Sky"]
    # the captures: the separated one lacks the excess, the rest of the sky is untouched
    cap_a = Environment.load(str(tmp_path / "a" / "p_captures" / "dome-environment.exr"))
    cap_b = Environment.load(str(tmp_path / "b" / "p_captures" / "dome-environment.exr"))
    np.testing.assert_allclose(_power(cap_a) - _power(cap_b), rec["power"], rtol=0.01)
    far = cap_a.texel_directions() @ SUN < np.cos(np.radians(20))
    np.testing.assert_array_equal(cap_a.radiance()[far], cap_b.radiance()[far])
    assert np.max(cap_b.radiance() @ LUMINANCE) < 25 * np.dot(total, LUMINANCE) / (4 * np.pi)


def light_prims(path: str) -> list[str]:
    """Paths of the lights of the composed stage ``path``."""
    from pxr import Usd

    stage = Usd.Stage.Open(path)
    return [str(p.GetPath()) for p in stage.Traverse() if p.HasAPI(UsdLux.LightAPI)]


@pytest.mark.slow
def test_raycast_keeps_separated_lights_out_of_the_capture_and_on_the_surfaces(tmp_path):
    os.makedirs(tmp_path / "src", exist_ok=True)
    write_sunny_sky(str(tmp_path / "src" / "sky.exr"), height=32)
    stage = new_stage(str(tmp_path / "src" / "scene.usda"))
    add_dome(stage, "./sky.exr")
    add_box(stage, "/World/Ground", (0, -1, 0), 1.0)
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(5.0)
    sun.CreateAngleAttr(0.53)
    sun.CreateNormalizeAttr(True)  # E_n = intensity (UsdLux)
    sun.AddRotateXOp().Set(-60.0)  # +Z tilted up: the light comes from above
    add_probe(stage, "/World/P", (0, 1.5, 0))
    stage.GetRootLayer().Save()
    src = str(tmp_path / "src" / "scene.usda")
    opts = {**SMALL, "capture_size": 16, "bounces": 0}
    plain = bake_stage(src, str(tmp_path / "a" / "p.usda"), BakeOptions(**opts))
    sep = bake_stage(src, str(tmp_path / "b" / "p.usda"), BakeOptions(**opts, separate_lights="all"))
    assert plain.exit_code == sep.exit_code == 0
    assert set(sep.separated) == {"/World/Sky", "/World/Sun"}
    distant = sep.separated["/World/Sun"]
    assert distant["kind"] == "distant" and "powerShare" not in distant
    np.testing.assert_allclose(distant["illuminance"], [5.0, 5.0, 5.0], rtol=1e-9)
    to_light = np.array([0.0, np.sin(np.radians(60)), np.cos(np.radians(60))])
    np.testing.assert_allclose(distant["direction"], to_light, atol=1e-9)
    a = Environment.load(str(tmp_path / "a" / "p_captures" / "World" / "P.exr"))
    b = Environment.load(str(tmp_path / "b" / "p_captures" / "World" / "P.exr"))
    dirs = a.texel_directions()
    down = dirs[:, 1] < -0.8  # texels that see the lit box top: lighting unchanged
    np.testing.assert_array_equal(a.radiance()[down], b.radiance()[down])
    assert np.all(a.radiance()[down] > 0)
    # what is missing from the capture: the sun's splat (E_n) and the dome's excess, both near their directions
    diff = (a.radiance().astype(np.float64) - b.radiance()) * a.solid_angles()[:, None]
    near = (dirs @ to_light > np.cos(np.radians(10))) | (dirs @ SUN > np.cos(np.radians(20)))
    np.testing.assert_allclose(diff[near].sum(0), np.add(distant["power"], sep.separated["/World/Sky"]["power"]),
                               rtol=0.02)
    assert np.max(np.abs(diff[~near])) < 1e-6 * np.max(np.abs(diff))


def test_image_captures_are_separated_per_probe(tmp_path):
    os.makedirs(tmp_path / "src", exist_ok=True)
    write_sunny_sky(str(tmp_path / "src" / "capture.exr"), height=32)
    stage = new_stage(str(tmp_path / "src" / "file.usda"))
    add_probe(stage, "/World/A", (0, 1, 0), capture="./capture.exr")
    add_probe(stage, "/World/B", (3, 1, 0), capture="./capture.exr")
    stage.GetRootLayer().Save()
    src = str(tmp_path / "src" / "file.usda")
    report = bake_stage(src, str(tmp_path / "o" / "p.usda"),
                        BakeOptions(**{**SMALL, "capture_size": 16}, separate_lights="dome-peak"))
    assert report.exit_code == 0 and [p.mode for p in report.probes] == ["file", "file"]
    (source, rec), = report.separated.items()
    assert source.endswith("capture.exr") and rec["probes"] == ["/World/A", "/World/B"]
    original = Environment.load(str(tmp_path / "src" / "capture.exr"))
    cap = Environment.load(str(tmp_path / "o" / "p_captures" / "World" / "A.exr"))
    np.testing.assert_allclose(_power(original) - _power(cap), rec["power"], rtol=0.01)


def test_bad_separate_lights_value_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bake", _dome_stage(tmp_path), "-o", str(tmp_path / "o.usda"), "--separate-lights", "sun"])
    assert exc.value.code == 2 and "--separate-lights" in capsys.readouterr().err


def test_validate_reads_the_separation_record(tmp_path):
    from pxr import Usd

    from usd_shexp.usd.bake.separate import read_separated
    from usd_shexp.usd.validate.run import validate_stage
    from usd_shexp.usd.validate.report import format_summary

    src = _dome_stage(tmp_path)
    out = str(tmp_path / "o" / "p.usda")
    bake = bake_stage(src, out, BakeOptions(**{**SMALL, "capture_size": 16}, separate_lights="dome-peak"))
    report = validate_stage(out, resolution=8, jobs=0)
    lights = report.qa_settings["separated_lights"]
    assert set(lights) == {"/World/Sky"} and lights["/World/Sky"]["kind"] == "dome-peak"
    np.testing.assert_allclose(lights["/World/Sky"]["power"], bake.separated["/World/Sky"]["power"])
    assert "same light separation" in format_summary(report)
    assert json.loads(json.dumps(report.to_dict()))["qa_settings"]["separated_lights"] == lights
    plain = bake_stage(src, str(tmp_path / "n" / "p.usda"), BakeOptions(**{**SMALL, "capture_size": 16}))
    assert plain.exit_code == 0 and read_separated(Usd.Stage.Open(str(tmp_path / "n" / "p.usda"))) == {}
