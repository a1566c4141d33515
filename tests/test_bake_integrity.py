"""A bake's captures belong to its layer and reproduce its fit (issue 25, items 2, 4 and 5).

* A captures folder is one layer's: ``X.usdc`` beside ``X.usda`` is refused
  (they would share ``X_captures/``), the lock covers the folder, and
  ``validate`` notices a capture that is not the one a probe was fitted from
  (the sha256 in the probe's bake record); layers baked before that record
  still validate.
* ``--incremental`` checks the captures it re-uses: a damaged one and a
  deleted one are captured again, in one run, with the full bake's bytes.
* Every probe re-fits bit for bit from its stored capture: its chunk refitted
  with ``Fitter.fit_many`` gives its coefficients and lights, and the light
  search alone gives its lights whatever the BLAS thread count (a threaded
  BLAS sums a face-64 cube's texels in another order, and a tie between two
  mirror-image peaks went the other way: 4 of McUsd's 40 probes).

Real bakes of real stages (usd-core, Embree, OpenImageIO); the samples and
McUsd (skipped when ``/work/shared/assets`` is absent) at the default fit.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdLux
from threadpoolctl import threadpool_limits

from test_bake import REPO, SMALL, add_probe, add_volume, box_scene
from usd_shexp.cli import main
from usd_shexp.envmap.environment import Environment
from usd_shexp.fitting.fit import FitSettings, Fitter
from usd_shexp.fitting.light_separation import extract_lights
from usd_shexp.usd.bake import BakeInputError, BakeOptions, bake_stage
from usd_shexp.usd.bake.guard import MANIFEST
from usd_shexp.usd.bake.journal import file_digest
from usd_shexp.usd.bake.layer import RECORD_KEY, read_baked
from usd_shexp.usd.validators import check_stage

#: shared/assets beside the checkout (/work/main) or above a worktree (/work/wt/NAME)
MCUSD = next((p for p in (os.path.join(up, "shared", "assets", "McUsd", "McUsd.usda")
                          for up in (os.path.dirname(REPO), os.path.dirname(os.path.dirname(REPO))))
              if os.path.isfile(p)), "")


def _captures(folder) -> dict[str, str]:
    return {os.path.relpath(os.path.join(r, n), folder): file_digest(os.path.join(r, n))
            for r, _, files in os.walk(folder) for n in files if n.endswith(".exr")}


# -- item 2: a captures folder belongs to one layer --------------------------------------------
@pytest.mark.slow
def test_a_layer_of_the_same_stem_cannot_take_the_captures_and_validate_notices_a_swapped_one(tmp_path):
    src = box_scene(tmp_path)
    out = tmp_path / "o" / "a.usda"
    assert bake_stage(src, str(out), BakeOptions(**SMALL)).exit_code == 0
    folder = tmp_path / "o" / "a_captures"
    before = _captures(folder)
    assert json.loads((folder / MANIFEST).read_text()) == {"layer": "a.usda"}
    with pytest.raises(BakeInputError, match=r"a_captures holds the captures of a\.usda"):
        bake_stage(src, str(tmp_path / "o" / "a.usdc"), BakeOptions(**{**SMALL, "capture_size": 16}))
    (folder / MANIFEST).unlink()  # a folder an older bake left: it is the one layer's beside it
    with pytest.raises(BakeInputError, match=r"holds the captures of a\.usda"):
        bake_stage(src, str(tmp_path / "o" / "a.usdc"), BakeOptions(**{**SMALL, "capture_size": 16}))
    assert _captures(folder) == before and not (tmp_path / "o" / "a.usdc").exists()

    stage = Usd.Stage.Open(str(out))
    assert [f for f in check_stage(stage) if f.severity == "error"] == []
    a, b = sorted(before)[:2]
    os.replace(folder / b, folder / a)  # what a.usdc's bake did to a.usda before
    found = [f for f in check_stage(Usd.Stage.Open(str(out))) if f.name == "ShExpCaptureNotFitted"]
    assert len(found) == 1 and "not the capture the probe was fitted from" in found[0].message
    assert found[0].prim == "/" + os.path.splitext(a)[0]

    layer = Sdf.Layer.FindOrOpen(str(out))  # a layer baked before digests were recorded: nothing to compare
    for path in read_baked(str(out)):
        spec = layer.GetPrimAtPath(path)
        record = dict(spec.customData[RECORD_KEY])
        record.pop("captureSha256")
        spec.customData = {RECORD_KEY: record}
    layer.Save()
    assert [f for f in check_stage(Usd.Stage.Open(str(out))) if f.name == "ShExpCaptureNotFitted"] == []


def test_the_lock_covers_the_captures_folder(tmp_path):
    src = box_scene(tmp_path)
    os.makedirs(tmp_path / "o")
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        host = os.uname().nodename
        record = {"pid": holder.pid, "host": host, "started": "now", "output": str(tmp_path / "o" / "a.usdc")}
        (tmp_path / "o" / ".a_captures.lock").write_text(json.dumps(record))
        with pytest.raises(BakeInputError, match=rf"another bake writes .*a_captures \(pid {holder.pid} .*a\.usdc"):
            bake_stage(src, str(tmp_path / "o" / "a.usda"), BakeOptions(**SMALL))
        assert not (tmp_path / "o" / ".a.usda.lock").exists()  # the layer's lock was given back
    finally:
        holder.kill()
        holder.wait()


# -- item 4: --incremental checks the captures it re-uses ---------------------------------------
@pytest.mark.slow
def test_incremental_recaptures_a_damaged_and_a_deleted_capture_in_one_run(tmp_path, capsys):
    src = box_scene(tmp_path)
    out = tmp_path / "o" / "p.usda"
    args = ["bake", src, "-o", str(out), "--capture-size", "8", "--supersample", "1", "--fit-samples", "256",
            "--jobs", "0"]
    assert main(args) == 0
    full, captures = out.read_bytes(), _captures(tmp_path / "o" / "p_captures")
    damaged, deleted = (tmp_path / "o" / "p_captures" / name for name in sorted(captures)[:2])
    damaged.write_bytes(np.random.default_rng(0).bytes(200))
    deleted.unlink()
    capsys.readouterr()
    assert main([*args, "--incremental"]) == 0, capsys.readouterr().err
    assert out.read_bytes() == full  # the full bake's layer, bit for bit
    assert _captures(tmp_path / "o" / "p_captures") == captures


def test_an_interrupted_bakes_temporaries_and_stale_lock_go_with_the_next_bake(tmp_path):
    src = box_scene(tmp_path)
    out = tmp_path / "o" / "p.usda"
    assert bake_stage(src, str(out), BakeOptions(**SMALL)).exit_code == 0
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a pid no process has
    folder = tmp_path / "o" / "p_captures" / "World"
    left = [folder / f".ProbeA.exr.{dead.pid}.tmp.exr", tmp_path / "o" / f".p.usda.{dead.pid}.tmp.usda"]
    for path in left:
        path.write_bytes(b"")
    (tmp_path / "o" / ".p.usda.lock").write_text(json.dumps({"pid": dead.pid, "host": os.uname().nodename}))
    report = bake_stage(src, str(out), BakeOptions(**{**SMALL, "incremental": True}))
    assert report.exit_code == 0 and all(p.reused == "coefficients" for p in report.probes if p.ok)
    assert not any(p.exists() for p in left) and not (tmp_path / "o" / ".p.usda.lock").exists()
    assert any("removed 2 temporary file(s)" in w for w in report.warnings)


# -- item 5: every probe re-fits bit for bit from its stored capture -----------------------------
def refit_mismatches(layer_path: str) -> list[str]:
    """Probes of a baked layer whose chunk, refitted from the stored captures, or whose light search alone
    (BLAS on 2 threads), does not give the layer's coefficients and lights bit for bit."""
    record = dict(Sdf.Layer.FindOrOpen(layer_path).customLayerData)["usdShExp"]
    settings = FitSettings.from_record(dict(record["fit"]))
    baked = read_baked(layer_path)
    chunks: dict[str, list[str]] = {}
    for path in sorted(baked):
        chunks.setdefault(baked[path].chunk, []).append(path)
    folder, fitter, wrong = os.path.dirname(layer_path), Fitter(settings), []
    for members in chunks.values():
        envs = [Environment.load(os.path.join(folder, baked[p].capture)) for p in members]
        for path, env, probe in zip(members, envs, fitter.fit_many(envs)):
            old = baked[path].probe
            if not all(np.array_equal(getattr(old, k), getattr(probe, k)) for k in ("p", "q", "t", "lights")):
                wrong.append(f"{path}: refit")
            with threadpool_limits(limits=2, user_api="blas"):
                lights = extract_lights(env, settings.lights, settings.light_threshold, settings.light_radius,
                                        settings.light_min_share)[1]
            if not np.array_equal(lights, old.lights):
                wrong.append(f"{path}: light search")
    return wrong


def _sun_stage(tmp_path) -> str:
    """The box scene (dome, box, probes, a volume) with a sun as well, and two more probes."""
    src = box_scene(tmp_path)
    stage = Usd.Stage.Open(src)
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(3000.0)
    sun.CreateAngleAttr(0.53)
    for i, x in enumerate((-2.0, 2.0)):
        add_probe(stage, f"/World/Side{i}", (x, 1.5, 2.0))
    stage.GetRootLayer().Save()
    return src


@pytest.mark.slow
@pytest.mark.parametrize("stage", ["courtyard", "sun"])
def test_every_probe_refits_bit_for_bit_from_its_stored_capture(tmp_path, stage):
    src = os.path.join(REPO, "samples", "courtyard", "courtyard.usda") if stage == "courtyard" else _sun_stage(tmp_path)
    out = str(tmp_path / "o" / "p.usda")
    report = bake_stage(src, out, BakeOptions(capture_size=64, supersample=1, jobs=0, chunk_size=8))
    assert report.exit_code == 0 and all(len(p.probe.lights) for p in report.baked)
    assert refit_mismatches(out) == []


def _mirror_capture(seed: int = 17, face: int = 64) -> Environment:
    """A capture mirror-symmetric in z, three mirrored pairs of peaks: ties the light search breaks by the
    last bits of its sums (a face-64 cube: a threaded BLAS splits its 24,576-texel sums)."""
    d = Environment.constant(0.0, face).texel_directions().reshape(6, face, face, 3).astype(np.float64)
    m = d.copy()
    m[..., 2] = np.abs(m[..., 2])
    rng = np.random.default_rng(seed)
    data = 0.5 + 0.2 * np.sin(rng.uniform(1, 9) * m[..., :1] + rng.uniform(0, 6)) * np.cos(rng.uniform(1, 9) * m[..., 1:2])
    for _ in range(3):
        c = rng.normal(size=3)
        c[2] = abs(c[2])
        c /= np.linalg.norm(c)
        data = data + rng.uniform(5, 50) * np.exp(-(1 - m @ c) * rng.uniform(100, 1500))[..., None]
    return Environment((data * np.float32([1, 0.9, 0.8])).astype(np.float32), "cube", "mirror")


@pytest.mark.parametrize("seed", [17, 39])
def test_the_light_search_does_not_depend_on_the_blas_thread_count(seed):
    env = _mirror_capture(seed)
    found = {}
    for threads in (1, 2):
        with threadpool_limits(limits=threads, user_api="blas"):
            found[threads] = extract_lights(env, 6, 1.5, 8.0, 0.005)
    assert len(found[1][1]) == 6
    assert found[1][1].tobytes() == found[2][1].tobytes()
    assert found[1][0].data.tobytes() == found[2][0].data.tobytes()


@pytest.mark.slow
@pytest.mark.skipif(not os.path.isfile(MCUSD), reason="the shared McUsd asset is absent (/work/shared/assets)")
def test_mcusd_probes_refit_bit_for_bit_from_their_captures(tmp_path):
    from pxr import UsdGeom

    stage = Usd.Stage.CreateNew(str(tmp_path / "mc.usda"))
    stage.GetRootLayer().subLayerPaths.append(MCUSD)
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    add_volume(stage, "/Probes", (50, 150, 50), (1200, 240, 1200), (400, 240, 300), 5.0)  # 4 x 2 x 5 = 40 probes
    stage.GetRootLayer().Save()
    out = str(tmp_path / "o" / "mc.usda")
    report = bake_stage(str(tmp_path / "mc.usda"), out, BakeOptions(jobs=0))
    assert report.exit_code == 0 and len(report.baked) == 40
    assert refit_mismatches(out) == []
