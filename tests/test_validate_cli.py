"""``usd-shexp validate``: QA numbers, the HTML report, fixes, exit codes, broken inputs.

Real stages and real OpenEXR captures on disk; the CLI is run in-process
through :func:`usd_shexp.cli.main` (the same code path as the console
script).  QA runs at a small sphere resolution (``--qa-resolution 8``) and a
small split-sum chain so that the whole file stays fast; the protocol code
is the same at any size.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

from test_validators import good_probe
from usd_shexp.envmap import latlong
from usd_shexp.qa import protocol as qa
from usd_shexp.cli import main
from usd_shexp.envmap.environment import Environment
from usd_shexp.fitting.fit import fit
from usd_shexp.model.probe import ShExpProbe
from usd_shexp.baselines.splitsum import SplitSum
from usd_shexp.usd.probe_io import CAPTURE, LEGACY_SPLIT_SUM, P, read_probe, write_probe
from usd_shexp.usd.validate.run import (
    DEFAULT_QA_SAMPLE,
    NO_LIGHTS,
    NOT_BAKED,
    capture_face,
    sample_probes,
    validate_stage,
)

REPO = Path(__file__).resolve().parent.parent

QA_ARGS = ["--qa-resolution", "8", "--splitsum-face", "16", "--splitsum-samples", "64"]
LOOSE = ["--max-mse-ratio", "1e9", "--min-win-rate", "0"]


def sky() -> Environment:
    """A smooth sky with a soft sun, 32 x 64 lat-long."""
    d = latlong.texel_directions(32, 64)
    sun = np.exp(-((np.arccos(np.clip(d @ np.array([0.48, 0.6, 0.64]), -1, 1)) / 0.4) ** 2))[..., None]
    rgb = 0.3 + 0.2 * np.clip(d[..., 1:2], 0, 1) + np.array([2.0, 1.6, 1.0]) * sun
    return Environment.from_latlong(rgb.astype(np.float32))


def new_stage(path: Path) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    return stage


def add_probe(stage, path: str, probe: ShExpProbe, capture: str | None = None, splitsum: str | None = None):
    prim = UsdGeom.Xform.Define(stage, path).GetPrim()
    write_probe(probe, prim)
    if capture:
        prim.GetAttribute(CAPTURE).Set(Sdf.AssetPath(capture))
    if splitsum:
        prim.CreateAttribute(LEGACY_SPLIT_SUM, Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(splitsum))
    return prim


def run(capsys, *args) -> tuple[int, dict | None, str]:
    code = main(["validate", *map(str, args)])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if "--json" in args and out.strip() else None), err


@pytest.fixture(scope="module")
def qa_stage(tmp_path_factory):
    """Three probes, two captures: a fitted sky probe (split-sum built from the capture), the same with
    an authored split-sum file, and a fitted probe of a constant environment; fitted without probe lights
    (``lights=0``: the sky's brightest part, 3 to 10 x its mean, would be one), so QA has one comparison
    (the comparisons of probes with lights: test_validate_qa.py)."""
    folder = tmp_path_factory.mktemp("qa")
    env = sky()
    env.save(folder / "sky.exr")
    const = Environment.constant((0.7, 0.5, 0.3), face_size=8)
    const.save(folder / "const.exr")
    SplitSum.from_environment(Environment.load(folder / "sky.exr"), face_size=16, samples=64).save(folder / "ss.exr")
    stage = new_stage(folder / "probes.usda")
    add_probe(stage, "/World/Sky", fit(env, samples=512, lights=0), "./sky.exr")
    add_probe(stage, "/World/SkyAuthored", fit(env, samples=512, seed=1, lights=0), "./sky.exr", "./ss.exr")
    add_probe(stage, "/World/Constant", fit(const, samples=512, lights=0), "./const.exr")
    stage.Save()
    return folder


@pytest.fixture(scope="module")
def qa_run(qa_stage, tmp_path_factory):
    """One validate run with --json and --report over the QA stage (the expensive part, shared), its
    per-capture work in a pool of two processes."""
    report_dir = tmp_path_factory.mktemp("report")
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["validate", str(qa_stage / "probes.usda"), *QA_ARGS, *LOOSE, "--jobs", "2", "--json", "--report",
                     str(report_dir), "--report-size", "12"])
    return code, json.loads(out.getvalue()), err.getvalue(), report_dir


def test_good_stage_passes_and_reports_every_number(qa_run):
    code, data, err, _ = qa_run
    assert code == 0, err
    assert data["exit_code"] == 0 and data["counts"]["error"] == 0 and data["route"] == "UsdValidation registry"
    assert data["probes"] == 3 and "usdValidation:CompositionErrorTest" in data["core_validators"]
    by_path = {p["path"]: p for p in data["qa"]}
    assert by_path["/World/Sky"]["splitsum"] == "built from the capture"
    assert by_path["/World/SkyAuthored"]["splitsum"].startswith("authored: ") and by_path["/World/SkyAuthored"][
        "splitsum"
    ].endswith("ss.exr")
    for item in data["qa"]:
        assert item["skipped"] is None and item["splitsum_face"] == 16
        # bytes: an authored chain's own; a built baseline's are the engine's 128 chain, whatever face QA built
        face = 16 if item["path"] == "/World/SkyAuthored" else 128
        assert item["bytes"] == {
            "she_float32": 780, "she_float16": 390,  # the default model: Lp 4, Lq 3, Lt 2, alpha terms 13 + 3 = 65 RGB, no lights
            "splitsum_bc6h": SplitSum.nbytes_chain(face, "bc6h"), "splitsum_rgba16f": SplitSum.nbytes_chain(face, "rgba16f"),
        }
        assert set(item["mse"]["mse"]) == {"she", "splitsum", "splitsum_same_lights"} and item["summary"]["cases"] == 12
        # fitted with lights=0: no probe lights, and one comparison under both names
        assert (item["lights"], item["same_lights"]) == (0, NO_LIGHTS) and item["summary_same_lights"] == item["summary"]
        assert item["mse"]["mse"]["splitsum_same_lights"] == item["mse"]["mse"]["splitsum"]
    assert by_path["/World/Sky"]["capture_key"] == by_path["/World/SkyAuthored"]["capture_key"]  # one sky.exr
    settings = data["qa_settings"]
    # per capture a reference and a chain, and the reference of the report's view (its probes are drawn)
    assert (settings["captures"], settings["tasks"], settings["sampled"], settings["resolution"]) == (2, 6, 3, 8)
    assert settings["jobs"] == 2 and data["baked"] == 3 and data["volumes"] == 0
    assert set(data["timings"]) == {"checks_s", "qa_s", "qa_shared_s", "total_s"} and data["version"]
    assert 0 < data["timings"]["qa_shared_s"] < data["timings"]["qa_s"] < data["timings"]["total_s"]
    agg = data["aggregate"]
    assert agg["cases"] == 3 * 6 * 2 and agg["alphas"] == list(qa.QA_ALPHAS) and data["aggregate_same_lights"] == agg
    assert data["bytes"]["she_float32"]["total"] == 3 * 780
    assert "QA: all 3 of 3 baked probe(s) (2 distinct capture(s)), spheres 8 px" in err
    assert "bytes per probe: SHE 780 (float32) / 390 (float16)" in err


def test_qa_numbers_are_the_protocols(qa_stage, qa_run):
    """The validator's numbers equal the core protocol run by hand on the same probe, capture and baseline."""
    _, data, _, _ = qa_run
    by_path = {p["path"]: p for p in data["qa"]}
    stage = Usd.Stage.Open(str(qa_stage / "probes.usda"))
    env = Environment.load(qa_stage / "sky.exr")
    views = qa.sphere_views(8)
    terms = qa.reference_terms(env, views)
    for path, splitsum in (
        ("/World/Sky", SplitSum.from_environment(env, face_size=16, samples=64)),
        ("/World/SkyAuthored", SplitSum.load(qa_stage / "ss.exr")),
    ):
        probe = read_probe(stage.GetPrimAtPath(path))
        want = qa.compare(env, {"she": probe, "splitsum": splitsum}, views=views, terms=terms)
        got = by_path[path]["mse"]["mse"]
        for method in ("she", "splitsum"):
            for mat in qa.MATERIALS:
                np.testing.assert_allclose(got[method][mat], want.mse[method][mat], rtol=1e-12)
        summary, expected = by_path[path]["summary"], qa.aggregate([want])
        np.testing.assert_allclose(summary["ratio"], expected["ratio"], rtol=1e-12)
        assert (summary["win_share"], summary["cases"]) == (expected["win_share"], expected["cases"])


def test_constant_environment_is_reproduced_by_both_methods(qa_run):
    """Closed form: under constant radiance L, E = L (F0 A + B); SHE (a single p_0) and split-sum are exact,
    so both MSEs are tiny against E^2 (their only error: LUT interpolation and float16 captures)."""
    _, data, _, _ = qa_run
    item = next(p for p in data["qa"] if p["path"] == "/World/Constant")
    scale = 0.7**2  # E <= L, the brightest channel
    for method in ("she", "splitsum"):
        for mat in qa.MATERIALS:
            assert max(item["mse"]["mse"][method][mat]) < 1e-5 * scale, (method, mat)


def test_html_report_references_images_that_exist(qa_run):
    _, data, _, report_dir = qa_run
    index = (report_dir / "index.html").read_text()
    sources = re.findall(r'<img src="([^"]+)"', index)
    assert len(sources) == 2 * 3  # a strip and a heat map per probe
    for src in sources:
        path = report_dir / src
        inp = oiio.ImageInput.open(str(path))
        assert inp is not None, src
        spec = inp.spec()
        pixels = inp.read_image(oiio.UINT8)
        inp.close()
        assert spec.width > 8 * 6 and spec.height > 8 * 2 and spec.nchannels == 3
        assert pixels.std() > 0  # not a blank canvas
    assert index.count("<svg") == 1 + 3  # the aggregate ratio plot and one MSE plot per probe
    assert "/World/SkyAuthored" in index and "passed" in index
    assert json.loads((report_dir / "report.json").read_text()) == data


def test_sample_is_deterministic_and_bounded():
    paths = [f"/World/P{i}" for i in range(50)]
    a = sample_probes(paths, 7, seed=3)
    assert a == sample_probes(paths, 7, seed=3) and len(a) == 7 and a == sorted(a, key=paths.index)
    assert sample_probes(paths, 7, seed=4) != a
    grown = sample_probes(paths + [f"/World/Q{i}" for i in range(5)], 7, seed=3)
    assert len(set(grown) & set(a)) >= 2  # adding probes perturbs the sample, it does not redraw it
    assert sample_probes(paths, None) == paths and sample_probes(paths, 100) == paths


def test_failed_threshold_exits_1_and_qa_sample_bounds_the_work(tmp_path, qa_stage, capsys):
    stage = new_stage(tmp_path / "bad_fit.usda")
    rng = np.random.default_rng(5)
    wild = ShExpProbe(p=rng.normal(0.0, 0.8, (25, 3)), q=rng.normal(0.0, 0.8, (8, 3)))  # finite, in range, wrong
    for i in range(3):
        add_probe(stage, f"/World/Wild{i}", wild, str(qa_stage / "sky.exr"))
    stage.Save()
    code, data, err = run(capsys, tmp_path / "bad_fit.usda", *QA_ARGS, "--qa-sample", "1", "--json")
    assert code == 1
    assert data["counts"]["error"] == 0 and len([p for p in data["qa"] if p["mse"]]) == 1
    assert data["threshold_failures"] and all("MSE ratio SHE / split-sum with the same lights" in m
                                              for m in data["threshold_failures"][:6])
    assert "QA threshold failed" in err


# -- cost: shared work, sampling defaults ----------------------------------------------------
def test_identical_captures_share_their_work_and_qa_sample_0_means_all(tmp_path, qa_stage, qa_run, capsys):
    """Five probes over two files with the same pixels: one reference and one built chain, in this process;
    the numbers equal the pooled run's for the same probe and capture."""
    (tmp_path / "sky_copy.exr").write_bytes((qa_stage / "sky.exr").read_bytes())
    source = Usd.Stage.Open(str(qa_stage / "probes.usda"))
    probe = read_probe(source.GetPrimAtPath("/World/Sky"))
    stage = new_stage(tmp_path / "shared.usda")
    paths = [f"/World/P{i}" for i in range(5)]
    for i, path in enumerate(paths):
        add_probe(stage, path, probe, str(qa_stage / "sky.exr") if i % 2 else "./sky_copy.exr")
    stage.Save()
    code, data, err = run(capsys, tmp_path / "shared.usda", *QA_ARGS, *LOOSE, "--qa-sample", "0", "--jobs", "0", "--json")
    assert code == 0, err
    settings = data["qa_settings"]
    assert (settings["sampled"], settings["captures"], settings["capture_files"], settings["tasks"]) == (5, 1, 2, 2)
    want = next(p for p in qa_run[1]["qa"] if p["path"] == "/World/Sky")["mse"]["mse"]
    for item in data["qa"]:
        for method in ("she", "splitsum"):
            for mat in qa.MATERIALS:
                np.testing.assert_allclose(item["mse"]["mse"][method][mat], want[method][mat], rtol=1e-12)
    code, data, _ = run(capsys, tmp_path / "shared.usda", "--no-core", *QA_ARGS, "--jobs", "0", "--json")
    assert [p["path"] for p in data["qa"] if p["mse"]] == sample_probes(paths, DEFAULT_QA_SAMPLE, 0)
    assert data["qa_settings"]["sample"] == DEFAULT_QA_SAMPLE == 4


def test_cli_defaults_are_the_librarys():
    import argparse
    import inspect

    from usd_shexp.commands import validate as command

    parser = argparse.ArgumentParser()
    command.register(parser.add_subparsers())
    args = parser.parse_args(["validate", "x.usda"])
    lib = inspect.signature(validate_stage).parameters
    assert args.qa_sample == lib["qa_sample"].default == command.DEFAULT_QA_SAMPLE
    assert args.qa_resolution == lib["resolution"].default == command.DEFAULT_QA_RESOLUTION == 16
    assert args.splitsum_face is lib["splitsum_face"].default is None and args.jobs is lib["jobs"].default is None


@pytest.mark.parametrize("shape, face", [((6, 64, 64, 3), 64), ((6, 256, 256, 3), 128), ((32, 64, 3), 16),
                                         ((100, 200, 3), 32), ((512, 1024, 3), 128)])
def test_capture_face_is_the_captures_own_up_to_the_engines(shape, face):
    data = np.ones(shape, dtype=np.float32)
    env = Environment.from_cube(data) if len(shape) == 4 else Environment.from_latlong(data)
    assert capture_face(env) == face


def test_unbaked_sample_passes_with_warnings_and_says_nothing_was_compared(capsys):
    """The shipped sample before baking: usd-core's validators (ShaderSdrCompliance included) find nothing,
    each authored probe is ShExpNotBaked, QA says it had nothing to compare; --strict fails it."""
    source = REPO / "samples" / "courtyard" / "courtyard.usda"
    code, data, err = run(capsys, source, "--json")
    assert code == 0, err
    # by default the core checks that concern probes, not the asset's shading (that is --all)
    assert "usdValidation:CompositionErrorTest" in data["core_validators"]
    assert "usdShadeValidators:ShaderSdrCompliance" not in data["core_validators"]
    assert {(f["name"], f["severity"]) for f in data["findings"]} == {("ShExpNotBaked", "warning")}
    assert sorted(f["prim"] for f in data["findings"]) == [f"/World/Probes/{n}" for n in ("Centre", "Corner", "NearWall")]
    assert (data["probes"], data["baked"], data["volumes"], data["aggregate"]) == (3, 0, 1, None)
    assert [p["skipped"] for p in data["qa"]] == [NOT_BAKED] * 3
    assert "none of the 3 authored probe(s) and 1 probe volume(s) is baked; run `usd-shexp bake" in err
    assert main(["validate", str(source), "--strict"]) == 1


# -- broken inputs, edited by hand -----------------------------------------------------------
def _hand_edited(tmp_path, capture: str | None, edit) -> Path:
    stage = new_stage(tmp_path / "probe.usda")
    add_probe(stage, "/World/Probe", good_probe(), capture)
    stage.Save()
    path = tmp_path / "probe.usda"
    text = path.read_text()
    edited = edit(text)
    assert edited != text
    path.write_text(edited)
    return path


def _drop_last_p_entries(text: str) -> str:
    head, rest = text.split("color3f[] shexp:p = [", 1)
    values, tail = rest.split("]", 1)
    kept = re.findall(r"\([^)]*\)", values)[:16]
    return f"{head}color3f[] shexp:p = [{', '.join(kept)}]{tail}"


def _nan_in_q(text: str) -> str:
    head, rest = text.split("color3f[] shexp:q = [(", 1)
    return f"{head}color3f[] shexp:q = [(nan, {rest.split(',', 1)[1]}"


@pytest.mark.parametrize(
    "edit, name, attribute",
    [(_drop_last_p_entries, "ShExpCoefficientCount", P), (_nan_in_q, "ShExpNonFiniteCoefficient", "shexp:q")],
    ids=["wrong-length", "nan"],
)
def test_hand_edited_layer_gives_named_errors(tmp_path, capsys, edit, name, attribute):
    path = _hand_edited(tmp_path, None, edit)
    code, data, err = run(capsys, path, "--json")
    assert code == 1
    (finding,) = [f for f in data["findings"] if f["severity"] == "error"]
    assert (finding["name"], finding["prim"], finding["attribute"]) == (name, "/World/Probe", attribute)
    assert f"{name}: </World/Probe>.{attribute}" in err


def test_missing_capture_is_an_error_and_skips_qa(tmp_path, capsys):
    path = _hand_edited(tmp_path, "./capture.exr", lambda t: t.replace("./capture.exr", "./gone.exr"))
    code, data, err = run(capsys, path, "--json")
    assert code == 1
    names = {f["name"]: f for f in data["findings"]}
    assert set(names) == {"ShExpUnresolvableCapture"}  # ours; usd-core's own finding is on the layer, not the probe
    assert names["ShExpUnresolvableCapture"]["attribute"] == CAPTURE and "@./gone.exr@" in names["ShExpUnresolvableCapture"]["message"]
    assert data["qa"] == [{**data["qa"][0], "skipped": "validation errors on this probe"}]
    code, data, _ = run(capsys, path, "--json", "--all", "--no-qa")
    names = {f["name"]: f for f in data["findings"]}
    assert set(names) == {"ShExpUnresolvableCapture", "UnresolvableDependency"}  # ours, and usd-core's
    assert names["UnresolvableDependency"]["validator"] == "usdUtilsValidators:MissingReferenceValidator"
    assert data["families"] == {"ShExp": {"error": 1, "warning": 0, "info": 0},
                                "usdUtilsValidators": {"error": 1, "warning": 0, "info": 0}}


def test_core_usd_validators_run_too(tmp_path, capsys):
    stage = new_stage(tmp_path / "shading.usda")
    material = UsdShade.Material.Define(stage, "/World/Looks/M")
    reader = UsdShade.Shader.Define(stage, "/World/Looks/M/St")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")  # Sdr says string
    assert material
    stage.Save()
    code, data, _ = run(capsys, tmp_path / "shading.usda", "--no-qa", "--json")
    assert (code, data["findings"]) == (0, [])  # shading is not probe data: only --all looks at it
    code, data, err = run(capsys, tmp_path / "shading.usda", "--no-qa", "--json", "--all")
    assert code == 1
    assert "usdShadeValidators: 1 error(s), 0 warning(s)" in err  # the report is grouped by validator family
    (finding,) = data["findings"]
    assert finding["validator"] == "usdShadeValidators:ShaderSdrCompliance"
    assert (finding["prim"], finding["attribute"]) == ("/World/Looks/M/St", "inputs:varname")
    assert main(["validate", str(tmp_path / "shading.usda"), "--no-qa", "--no-core", "--all"]) == 0


# -- fixes -------------------------------------------------------------------------------------
def test_fix_writes_a_new_layer_and_leaves_the_source_alone(tmp_path, capsys):
    path = _hand_edited(tmp_path, None, _drop_last_p_entries)
    before = path.read_bytes()
    out = tmp_path / "fixed.usda"
    code, data, err = run(capsys, path, "--no-qa", "--fix", "-o", out, "--json")
    assert code == 0, err
    assert [f["name"] for f in data["fixed"]] == ["ShExpCoefficientCount"] and data["findings"] == []
    assert path.read_bytes() == before
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == ["./probe.usda"]
    assert layer.GetAttributeAtPath("/World/Probe.shexp:pDegree").default == 3
    assert main(["validate", str(out), "--no-qa"]) == 0
    assert not list(tmp_path.glob(".*tmp*"))


# -- usage and I/O errors: exit 2 ----------------------------------------------------------------
def test_usage_and_io_errors_exit_2(tmp_path, capsys):
    assert main(["validate", str(tmp_path / "nope.usda")]) == 2
    assert "no such stage file" in capsys.readouterr().err
    garbage = tmp_path / "garbage.usda"
    garbage.write_text("#usda 1.0\ndef Xform \"A\" {\n  float x = [\n")
    assert main(["validate", str(garbage)]) == 2
    assert "cannot open the stage" in capsys.readouterr().err
    stage = new_stage(tmp_path / "ok.usda")
    stage.Save()
    assert main(["validate", str(tmp_path / "ok.usda"), "--fix"]) == 2
    assert main(["validate", str(tmp_path / "ok.usda"), "--fix", "-o", str(tmp_path / "ok.usda")]) == 2
    assert "never writes over a layer of the stage" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    assert main(["validate", str(tmp_path / "ok.usda"), "--report", str(tmp_path / "file")]) == 2
    with pytest.raises(SystemExit) as exc:
        main(["validate", "--help"])
    text = capsys.readouterr().out
    assert exc.value.code == 0 and "  0  all good" in text and "  2  usage or I/O error" in text
    assert "--max-mse-ratio R  for every probe QA'd and every alpha" in text and "0.25:2 0.36:1.2" in text and "--qa-sample 0 --qa-resolution 32 --splitsum-face 128" in text
