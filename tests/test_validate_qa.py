"""``usd-shexp validate``'s two comparisons for probes with disc lights: same lights and end to end.

A real bake on disk (a dome whose texture is a smooth sky plus an 8-degree
sun, face-32 OpenEXR captures): with probe lights (the default fit) the sun
becomes the probe's disc light; with ``probe_lights=0`` it stays in the
coefficients.  The numbers quoted were measured at the small QA settings
below (spheres 8 px, a face-16 split-sum of 64 samples).
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, Vt

from test_bake import SMALL, add_dome, add_probe, new_stage
from test_bake_separation import write_sunny_sky
from test_validate_cli import add_probe as add_baked_probe
from test_validate_cli import new_stage as api_stage
from test_validators import good_probe
from usd_shexp.qa import protocol as qa
from usd_shexp.cli import main
from usd_shexp.envmap.environment import Environment
from usd_shexp.fitting.fit import FitSettings
from usd_shexp.fitting.light_separation import extract_lights
from usd_shexp.baselines.splitsum import SplitSum
from usd_shexp.usd.bake import BakeOptions, bake_stage
from usd_shexp.qa.thresholds import DEFAULT_MAX_MSE_RATIOS
from usd_shexp.usd.probe_io import P, read_probe
from usd_shexp.usd.validate.report import NO_LIGHTS
from usd_shexp.usd.validate.run import BLACK_CAPTURE

QA_ARGS = ["--qa-resolution", "8", "--splitsum-face", "16", "--splitsum-samples", "64", "--jobs", "0"]
SAME = "splitsum_same_lights"


def validate(*args) -> tuple[int, dict, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["validate", *map(str, args), *QA_ARGS, "--json"])
    return code, json.loads(out.getvalue()), err.getvalue()


@pytest.fixture(scope="module")
def baked(tmp_path_factory) -> dict[str, Path]:
    """The sunny dome stage baked twice: ``lit`` (default fit, probe lights) and ``unlit`` (probe_lights=0)."""
    root = tmp_path_factory.mktemp("validate_qa")
    (root / "src").mkdir()
    write_sunny_sky(str(root / "src" / "sky.exr"))
    stage = new_stage(str(root / "src" / "dome.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    add_dome(stage, "./sky.exr")
    add_probe(stage, "/World/P0", (0, 1, 0))
    stage.GetRootLayer().Save()
    out = {}
    for name, lights in (("lit", None), ("unlit", 0)):
        out[name] = root / name / "p.usda"
        report = bake_stage(str(root / "src" / "dome.usda"), str(out[name]),
                            BakeOptions(**{**SMALL, "capture_size": 32}, probe_lights=lights))
        assert report.exit_code == 0
    return out


@pytest.fixture(scope="module")
def lit_run(baked, tmp_path_factory):
    report = tmp_path_factory.mktemp("lit_report")
    return (*validate(baked["lit"], "--report", report, "--report-size", "12"), report)


def test_with_lights_both_comparisons_are_reported_and_same_lights_is_near_1(lit_run):
    code, data, err, _ = lit_run
    assert code == 0, err
    (item,) = [p for p in data["qa"] if p["mse"]]
    assert item["lights"] == 1 and item["lights_reproduced"] is True  # the sun, found again by the layer's settings
    assert "threshold 1.5, radius 8 deg, the layer's fit settings" in item["same_lights"]
    assert set(item["mse"]["mse"]) == {"she", "splitsum", SAME}
    same, e2e = np.array(data["aggregate_same_lights"]["ratio"]), np.array(data["aggregate"]["ratio"])
    assert data["aggregate"] == item["summary"] and data["aggregate_same_lights"] == item["summary_same_lights"]
    # measured: same lights 1.72 .75 .28 .14 .11 .16; end to end .00029 .00029 .00016 .0001 .00009 .00015
    # (8-pixel spheres, a face-16 chain of 64 samples: the sun, a 4-degree disc, is drawn as one by both)
    assert 0.8 < same[0] < 2.5 and np.all((0.05 < same) & (same < 2.5)), (same, e2e)
    assert np.all(e2e < 0.002) and np.all(same / e2e > 50), (same, e2e)
    # the split-sum's error is the sun's: with the sun drawn as a light it drops by two orders (measured 120x)
    mse = item["mse"]["mse"]
    assert mse["splitsum"]["gold"][0] > 50 * mse[SAME]["gold"][0]
    assert "same lights (split-sum of the capture with the same peaks split off" in err
    assert "end to end (split-sum of the full capture)" in err and "the gate reads this" in err


def test_same_lights_numbers_are_the_protocols(baked, lit_run):
    """By hand: the capture's peaks split off, a face-16 chain of the residual plus the probe's lights, against
    the reference of the full capture -- the validator's numbers to rounding."""
    _, data, _, _ = lit_run
    (item,) = [p for p in data["qa"] if p["mse"]]
    stage = Usd.Stage.Open(str(baked["lit"]))
    probe = read_probe(stage.GetPrimAtPath(item["path"]))
    env = Environment.load(item["capture"])
    d = FitSettings()
    residual, lights = extract_lights(env, d.lights, d.light_threshold, d.light_radius, d.light_min_share)
    np.testing.assert_array_equal(lights, probe.lights)
    views = qa.sphere_views(8)
    want = qa.compare(env, {"same": SplitSum.from_environment(residual, face_size=16, samples=64),
                            "plain": SplitSum.from_environment(env, face_size=16, samples=64)},
                      views=views, lighting={"same": qa.point_light_terms(probe.lights, views)})
    for mat in qa.MATERIALS:
        np.testing.assert_allclose(item["mse"]["mse"][SAME][mat], want.mse["same"][mat], rtol=1e-10)
        np.testing.assert_allclose(item["mse"]["mse"]["splitsum"][mat], want.mse["plain"][mat], rtol=1e-10)


def damaged(source: Path, out: Path, sigma: float = 0.3, seed: int = 1) -> Path:
    """A layer over ``source`` whose probes' ``shexp:p`` carry Gaussian noise of ``sigma`` on every band above
    the DC term: finite, in range, lights untouched (every check passes), a badly fitted SHE part."""
    src = Sdf.Layer.FindOrOpen(str(source))
    layer = Sdf.Layer.CreateNew(str(out))
    layer.subLayerPaths.append(str(source))
    layer.defaultPrim = src.defaultPrim
    layer.pseudoRoot.SetInfo("upAxis", src.pseudoRoot.GetInfo("upAxis"))
    layer.pseudoRoot.SetInfo("metersPerUnit", src.pseudoRoot.GetInfo("metersPerUnit"))
    layer.Save()
    stage = Usd.Stage.Open(str(out))
    rng = np.random.default_rng(seed)
    for prim in stage.Traverse():
        if prim.GetAttribute(P) and prim.GetAttribute(P).Get():
            p = read_probe(prim).p.copy()
            p[1:] += sigma * rng.standard_normal(p[1:].shape)
            prim.GetAttribute(P).Set(Vt.Vec3fArray.FromNumpy(p))
    stage.Save()
    return out


@pytest.mark.slow
def test_gate_reads_the_same_lights_ratio_and_fails_a_damaged_fit(baked, tmp_path):
    """At the default QA settings (those the ceilings were measured at): the bake passes; its coefficients with
    noise of 0.3 on the bands above DC fail at alpha 0.25 ... 0.81, while their end-to-end ratio stays under
    0.002 -- the old gate (end to end, 4) passed them.  Measured (mean over probes): same lights 1.01 0.56 0.30
    0.16 0.11 0.099 good, 1.76 2.26 1.72 1.11 0.72 0.51 damaged (ceilings 2 1.2 0.7 0.5 0.6 0.7)."""
    def run(path):
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["validate", str(path), "--jobs", "0", "--json"])
        return code, json.loads(out.getvalue()), err.getvalue()

    code, good, err = run(baked["lit"])
    assert (code, good["threshold_failures"]) == (0, []), err
    ceilings = good["thresholds"]["ceilings"]["lights"]
    assert ceilings == [DEFAULT_MAX_MSE_RATIOS[a] for a in qa.QA_ALPHAS] and good["thresholds"]["max_mse_ratio"] is None
    assert np.all(np.array(good["aggregate_same_lights"]["ratio"]) < np.array(ceilings))
    assert "QA gate: each probe's same-lights MSE ratio at most 0.25:2" in err

    code, bad, err = run(damaged(baked["lit"], tmp_path / "damaged.usda"))
    assert code == 1 and bad["counts"]["error"] == 0  # nothing but the gate says so
    same, e2e = np.array(bad["aggregate_same_lights"]["ratio"]), np.array(bad["aggregate"]["ratio"])
    # end to end it still wins by 100x; with the same lights even the mean over probes passes the ceilings
    assert np.all(e2e < 0.01) and np.sum(same > np.array(ceilings)) >= 3, (same, e2e)
    failed = [m for m in bad["threshold_failures"] if m.startswith("alpha ")]
    assert len(failed) >= 3 and all(": MSE ratio SHE / split-sum with the same lights" in m for m in failed), failed
    assert {m.split(":")[0] for m in failed} >= {"alpha 0.49", "alpha 0.64"}
    assert "QA threshold failed: alpha " in err


def test_one_ceiling_for_every_alpha_when_given(baked):
    """--max-mse-ratio R: one ceiling, per probe, on the same-lights ratio (0.92 at alpha 0.25 here): 0.5 fails
    it where the end-to-end ratio (0.0003) would have passed."""
    code, data, err = validate(baked["lit"], "--max-mse-ratio", "0.5")
    assert data["aggregate_same_lights"]["ratio"][0] > 0.5 > data["aggregate"]["ratio"][0]
    assert code == 1 and data["thresholds"]["ceilings"]["lights"] == [0.5] * 6
    assert data["threshold_failures"][0].startswith("alpha 0.25: </World/P0>: MSE ratio SHE / split-sum with the "
                                                    "same lights") and "exceeds 0.5" in data["threshold_failures"][0]


def test_without_lights_the_two_comparisons_are_one(baked):
    code, data, err = validate(baked["unlit"], "--max-mse-ratio", "1e9")
    assert code == 0, err
    (item,) = [p for p in data["qa"] if p["mse"]]
    assert (item["lights"], item["same_lights"], item["lights_reproduced"]) == (0, NO_LIGHTS, None)
    assert item["mse"]["mse"][SAME] == item["mse"]["mse"]["splitsum"]
    assert item["summary_same_lights"] == item["summary"] and data["aggregate_same_lights"] == data["aggregate"]
    assert data["qa_settings"]["tasks"] == 2  # a reference and one chain: nothing computed twice
    # the sun left in the coefficients of this small fit (256 samples): measured 3.28 at alpha 0.25 (1.83 before
    # P's lobe, which helps real captures without lights: 0.888 -> 0.728 on ../shared/hdri) against the lit
    # probe's 0.00029 end to end
    assert 1.2 < data["aggregate"]["ratio"][0] < 5.0
    assert "(no probe lights: same lights = end to end)" in err


def test_html_report_shows_both_comparisons(lit_run):
    _, data, _, report = lit_run
    index = (report / "index.html").read_text()
    assert "MSE ratio, same lights" in index and "MSE ratio, end to end" in index
    assert "MSE ratio SHE / split-sum, same lights" in index  # the probe's own table
    assert json.loads((report / "report.json").read_text()) == data


def test_split_settings_come_from_the_layer(baked, lit_run, tmp_path):
    """A layer whose fit record says threshold 1e6 does not reproduce the sun (and says so); a probe with no
    record at all is split with the defaults, which are the bake's."""
    layer = Sdf.Layer.FindOrOpen(str(baked["lit"]))
    edited = baked["lit"].with_name("edited.usda")
    layer.Export(str(edited))
    copy = Sdf.Layer.FindOrOpen(str(edited))
    custom = dict(copy.customLayerData)
    custom["usdShExp"] = {**dict(custom["usdShExp"]), "fit": {**dict(custom["usdShExp"]["fit"]), "light_threshold": 1e6}}
    copy.customLayerData = custom
    copy.Save()
    code, data, err = validate(edited)
    (item,) = [p for p in data["qa"] if p["mse"]]
    assert item["lights_reproduced"] is False and "threshold 1e+06" in item["same_lights"]
    assert "redoing the split does not give the disc lights of 1 probe(s)" in err

    source = Usd.Stage.Open(str(baked["lit"]))
    probe = read_probe(source.GetPrimAtPath(item["path"]))
    stage = api_stage(tmp_path / "api.usda")
    add_baked_probe(stage, "/World/P0", probe, item["capture"])
    stage.Save()
    code, data, err = validate(tmp_path / "api.usda")
    (mine,) = [p for p in data["qa"] if p["mse"]]
    assert code == 0, err
    assert mine["lights_reproduced"] is True and "the default fit settings (no fit record)" in mine["same_lights"]
    lit = next(p for p in lit_run[1]["qa"] if p["mse"])
    np.testing.assert_allclose(mine["summary_same_lights"]["ratio"], lit["summary_same_lights"]["ratio"], rtol=1e-10)


def test_a_black_capture_is_not_compared(tmp_path):
    """A probe that captured black (inside a wall): split-sum's MSE is 0 and SHE's next to it (exp > 0), a ratio of
    two zeros that would fail any ceiling; it is skipped with the reason, the stage passes."""
    Environment.constant((0.0, 0.0, 0.0), face_size=8).save(tmp_path / "black.exr")
    stage = api_stage(tmp_path / "black.usda")
    add_baked_probe(stage, "/World/Dark", good_probe(), "./black.exr")
    stage.Save()
    code, data, err = validate(tmp_path / "black.usda")
    (item,) = data["qa"]
    assert code == 0 and item["skipped"] == BLACK_CAPTURE and item["mse"] is None, err
    assert data["qa_settings"]["tasks"] == 0 and data["threshold_failures"] == []
