"""Time of ``usd-shexp render`` part by part, and its error table, on the shipped sample and on McUsd.

    python benchmarks/bench_render.py [--runs 3] [--size 1280 720] [--reference-samples 4096] [--out DIR]
                                      [--check-reference N] [--json]

Bakes (once, into ``--out``, default ``build/bench_render``) the shipped
``samples/courtyard/courtyard.usda`` and ``../shared/assets/McUsd/McUsd.usda``
with a probe volume over it (:func:`mcusd_volume_stage`: a 13 x 2 x 13 m box
over the blocks, probes 3.25 x 1 x 3.25 m apart, 5 x 3 x 5 = 75 grid points),
at the bake's defaults; McUsd is skipped with a note when the shared assets
are absent.  Then renders each stage's camera (courtyard: the framing default;
McUsd: its bound camera) ``--runs`` times as separate processes at the
command's defaults, each into its own folder, and prints per stage the
median, minimum and maximum of each part's seconds from ``render.json``
(the first run prefilters the split-sum chains; later runs read them from
the capture cache, so ``splitsum_prefilter_s`` is reported for the first run
and for the rest), the machine's load average, and the error table of the
last run: relative MSE of SHE and split-sum, at a probe / between probes.
The frames of the last run stay in ``--out`` (their paths are printed).

``--check-reference N``: for N of the last run's sampled pixels, the
reference recomputed with other capture settings (face 64 with 2 x 2 rays a
texel, the bake's defaults; 32 x 2; 32 x 1, the command's default; 16 x 2),
and the relative MSE of each, and of SHE and split-sum, against the first.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
COURTYARD = os.path.join(ROOT, "samples", "courtyard", "courtyard.usda")
#: the shared assets: ``$USD_SHEXP_SHARED`` (a worktree's checkout has no ``../shared``), else ``../shared``
SHARED = os.environ.get("USD_SHEXP_SHARED", os.path.join(os.path.dirname(ROOT), "shared"))
MCUSD = os.path.join(SHARED, "assets", "McUsd", "McUsd.usda")
PARTS = ("export_s", "stage_s", "raster_s", "she_pass_s", "splitsum_prefilter_s", "splitsum_pass_s",
         "reference_lighting_solve_s", "reference_capture_s", "reference_quadrature_s", "write_s", "total_s")


def mcusd_volume_stage(path: str) -> str:
    """A layer over McUsd (sublayered, never modified) with a ``ShExpProbeVolumeAPI`` box over its blocks."""
    from pxr import Gf, Usd, UsdGeom

    from usd_shexp.plugins import register_plugins

    register_plugins()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    stage = Usd.Stage.CreateNew(path)
    stage.GetRootLayer().subLayerPaths.append(MCUSD)
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.GetRootLayer().customLayerData = {"cameraSettings": {"boundCamera": "/McUsd/Camera"}}
    vol = UsdGeom.Cube.Define(stage, "/ShExpProbes/Volume")
    vol.CreatePurposeAttr(UsdGeom.Tokens.guide)
    vol.CreateSizeAttr(1.0)
    vol.AddTranslateOp().Set(Gf.Vec3d(50, 200, 50))  # McUsd's blocks span x, z in [-600, 700], y in [0, 300] cm
    vol.AddScaleOp().Set(Gf.Vec3f(1300, 200, 1300))
    prim = vol.GetPrim()
    prim.ApplyAPI("ShExpProbeVolumeAPI")
    prim.GetAttribute("shexp:volume:spacing").Set(Gf.Vec3f(325, 100, 325))
    stage.GetRootLayer().Save()
    return path


def check_reference(layer: str, frame: str, count: int) -> dict:
    """Relative MSE against the face-64, 2 x 2 reference of other reference settings (module doc), per setting."""
    import numpy as np
    from pxr import Usd

    from usd_shexp.capture.raycast import CaptureRenderer
    from usd_shexp.render.reference_pixels import ReferenceSettings, reference_values
    from usd_shexp.render.statistics import relative_mse
    from usd_shexp.usd.bake.separate import separate_scene
    from usd_shexp.usd.render_stage import bake_settings
    from usd_shexp.usd.scene.scene_reader import read_scene

    stage = Usd.Stage.Open(layer)
    scene, settings = read_scene(stage), bake_settings(stage)
    separate_scene(scene, str(settings.get("separate_lights", "none")))
    renderer = CaptureRenderer(scene, seed=int(settings.get("seed", 0)))
    samples = np.load(os.path.join(frame, "samples.npz"))
    idx = np.linspace(0, len(samples["pixel"]) - 1, min(count, len(samples["pixel"]))).astype(int)
    args = [samples[k][idx] for k in ("position", "normal", "view", "alpha", "f0")]
    refs, seconds = {}, {}
    for face, ss in ((64, 2), (32, 2), (32, 1), (16, 2)):
        refs[f"{face}x{ss}"], sec = reference_values(renderer, *args, ReferenceSettings(face_size=face, supersample=ss))
        seconds[f"{face}x{ss}"] = sec["capture_s"] / len(idx)
    base = refs["64x2"]
    out = {k: {"relative_mse": relative_mse(v, base), "capture_s_per_pixel": seconds[k]} for k, v in refs.items()}
    out["she"] = {"relative_mse": relative_mse(samples["she"][idx], base)}
    out["splitsum"] = {"relative_mse": relative_mse(samples["splitsum"][idx], base)}
    return out


def _cli(*args: str) -> None:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([ROOT] + [p for p in [env.get("PYTHONPATH")] if p])
    proc = subprocess.run([sys.executable, "-m", "usd_shexp", *args], cwd=ROOT, env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if proc.returncode:
        raise SystemExit(f"usd-shexp {' '.join(args)} failed: {proc.stderr.strip()}")


def _baked(name: str, source: str, out: str) -> str:
    layer = os.path.join(out, name, f"{name}_probes.usda")
    if not os.path.isfile(layer):
        _cli("bake", source, "-o", layer)
    return layer


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.3g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--size", nargs=2, type=int, default=(1280, 720))
    ap.add_argument("--reference-samples", type=int, default=4096)
    ap.add_argument("--out", default=os.path.join(ROOT, "build", "bench_render"))
    ap.add_argument("--check-reference", type=int, default=0, metavar="N")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    stages = {"courtyard": _baked("courtyard", COURTYARD, args.out)}
    if os.path.isfile(MCUSD):
        stages["mcusd"] = _baked("mcusd", mcusd_volume_stage(os.path.join(args.out, "mcusd_volume.usda")), args.out)
    else:
        print(f"note: {MCUSD} is absent; McUsd skipped")
    report = {}
    for name, layer in stages.items():
        runs = []
        for k in range(args.runs):
            frame = os.path.join(args.out, "frames", f"{name}_run{k}")
            _cli("render", layer, "-o", frame, "--size", *map(str, args.size),
                 "--reference-samples", str(args.reference_samples))
            with open(os.path.join(frame, "render.json"), encoding="utf-8") as fh:
                runs.append(json.load(fh))
        parts = {p: [r["timings"][p] for r in runs] for p in PARTS}
        report[name] = {"layer": layer, "frames": os.path.join(args.out, "frames", f"{name}_run{args.runs - 1}"),
                        "load_average": os.getloadavg(), "timings": {p: {"median": statistics.median(v), "min": min(v),
                                                                          "max": max(v), "runs": v}
                                                                      for p, v in parts.items()},
                        "statistics": runs[-1]["statistics"]}
        if args.check_reference:
            report[name]["reference_check"] = check_reference(layer, report[name]["frames"], args.check_reference)
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    for name, r in report.items():
        print(f"\n{name}: {r['layer']} ({args.size[0]} x {args.size[1]}, {args.reference_samples} reference pixels, "
              f"{args.runs} runs, load average {', '.join(f'{x:.1f}' for x in r['load_average'])})")
        for p in PARTS:
            t = r["timings"][p]
            print(f"  {p:28s} median {t['median']:8.2f} s   min {t['min']:8.2f}   max {t['max']:8.2f}"
                  + (f"   (first run {t['runs'][0]:.2f})" if p == "splitsum_prefilter_s" else ""))
        s, d = r["statistics"], r["statistics"]["by_distance"]
        print(f"  frames: {r['frames']}")
        print("  | pixels | n | SHE rel. MSE | split-sum rel. MSE | SHE / split-sum | SHE closer |")
        for label, g in (("all sampled", s), ("at a probe", d["at_probe"]), ("between probes", d["between_probes"])):
            print(f"  | {label} | {g['pixels']} | {_fmt(g['she'])} | {_fmt(g['splitsum'])} | {_fmt(g['ratio'])} | "
                  f"{_fmt(g['she_closer'])} |")
        for k, c in r.get("reference_check", {}).items():
            print(f"  reference check {k:9s} relative MSE vs 64x2 {_fmt(c['relative_mse'])}"
                  + (f", capture {1e3 * c['capture_s_per_pixel']:.1f} ms a pixel" if "capture_s_per_pixel" in c else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
