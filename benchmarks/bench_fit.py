"""Fit time per probe: a lone fit and batched fits, per fit preset, idle and beside a busy core, medians.

Usage:  python benchmarks/bench_fit.py [--hdri FILE] [--presets default,talk] [--batches 1,64,256]
                                       [--repeats 5] [--no-busy] [--baseline CHECKOUT]
                                       [--prefilter-face 32] [--json OUT]
        python benchmarks/bench_fit.py --latlong [--latlong-heights 512,1024] [--repeats 5]
                                       [--before-repeats 3] [--json OUT]

The capture (a face-64 cube of FILE, default the first HDRI in
samples/hdri) is in memory before the clock starts; the probe-independent
tables (:class:`usd_shexp.fitting.fit.Fitter`) are built once per preset and not
timed.  Every preset is timed in the same run, interleaved per repeat, so
the ratios between them hold on a busy machine even where the absolute times
do not.  Batch 1 is the lone fit; batch B fits B copies of the capture in one
``fit_many`` call and reports time per probe.  Each figure is printed as wall
time and as the process's CPU time (``time.process_time``; the fit holds
BLAS to one thread, so both are one-core times, and on a shared machine the
CPU time is the steadier of the two).

The timings run twice: as the machine is, then beside one CPU-bound process
(a spinning Python interpreter, stopped afterwards), and the busy / as-is
ratio is printed (issue 12: at most 3x for the lone fit).
``--baseline CHECKOUT`` also times the ``usd_shexp`` package of another
checkout (e.g. the commit before a change) side by side, as presets named
``base:<preset>``, for a before/after table from one run.
The floor: each preset's arithmetic per probe, counted from its fitter's
tables (normal matrices, evaluations, targets, log fit), at this core's
float32 GEMM rate measured in the same run, plus for a lone fit the target
tables read once at the memory's rate; printed next to the measured CPU times
and issue 12's targets (what no implementation of the same fit can beat on
this core).
The split-sum prefilter of the same capture (face ``--prefilter-face``,
1,024 samples, the chain of :class:`usd_shexp.SplitSum`) is timed once for
the fit / prefilter ratio.

``--latlong`` times instead the lone fit (default preset) of every HDRI in
samples/hdri (or ``--hdri``) as a lat-long file, at each of
``--latlong-heights`` (the file's 1024 x 512, and OpenImageIO's resize of it
to other sizes), side by side with the fit of the face-64 cube of the same
environment (the bake's capture) and with the fit as it was before the
working cube (``work_face = 0``: light search and targets at the file's
resolution; ``--before-repeats`` times, it is slow), interleaved per repeat,
medians of wall and CPU time, and the ratios lat-long / cube and before /
lat-long.  Each fit gets a fresh :class:`Environment` of the same pixels
(nothing the previous fit derived from them is kept); what depends on the
grid only (the fitter's tables, the splat's sub-texel map, the working
cube's neighbour table) is built in a warm-up and shared, as in a bake.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from usd_shexp import Environment, SplitSum  # noqa: E402
from usd_shexp.fitting.fit import FitSettings, get_fitter, one_blas_thread  # noqa: E402

SPIN = "while True: pass"
PREFILTER_SAMPLES = 1024


def load_baseline(checkout: Path):
    """The ``usd_shexp`` package of another checkout, imported as ``baseline_usd_shexp``."""
    pkg = checkout / "usd_shexp"
    if not (pkg / "__init__.py").is_file():
        raise SystemExit(f"--baseline {checkout}: no usd_shexp/__init__.py there")
    spec = importlib.util.spec_from_file_location(
        "baseline_usd_shexp", pkg / "__init__.py", submodule_search_locations=[str(pkg)])
    module = importlib.util.module_from_spec(spec)
    sys.modules["baseline_usd_shexp"] = module
    spec.loader.exec_module(module)
    return module


def timings(fitters: dict, batches: list[int], repeats: int) -> dict:
    """``{name: {batch: (wall, cpu) median seconds per probe}}``, names interleaved per repeat."""
    out = {name: {b: [] for b in batches} for name in fitters}
    for fitter, capture in fitters.values():  # warm-up: first-call costs (allocations, caches)
        fitter.fit(capture)
    for _ in range(repeats):
        for b in batches:
            for name, (fitter, capture) in fitters.items():
                envs = [capture] * b
                wall, cpu = time.perf_counter(), time.process_time()
                fitter.fit_many(envs)
                out[name][b].append(((time.perf_counter() - wall) / b, (time.process_time() - cpu) / b))
    return {name: {b: tuple(statistics.median(x[i] for x in v) for i in (0, 1)) for b, v in d.items()}
            for name, d in out.items()}


def work_per_probe(fitter) -> dict:
    """A probe's arithmetic (flops, its three channels) and the bytes of target tables a batch streams.

    From the fitter's own tables (``M`` samples, ``K`` + ``Kt`` coefficients a channel): per
    Levenberg-Marquardt round one normal matrix, ``2 M`` times the packed ``J^T J`` columns
    (``K(K+1)/2 + K Kt + Kt(Kt+1)/2``), and ``refine_steps + 1`` evaluations of ``4 M (K + Kt)``
    (prediction and gradient products); the targets ``2 x`` the tables' entries; the log fit ``2 K M``.
    """
    s = fitter.settings
    m, k = fitter.design.shape
    kt = fitter.tail.shape[1]
    rounds = s.reweight + 1
    packed = k * (k + 1) // 2 + k * kt + kt * (kt + 1) // 2
    entries = sum(table.size for _, _, table in fitter.target_tables.groups)
    flops = {"normal matrices": rounds * 2 * m * packed, "evaluations": rounds * (s.refine_steps + 1) * 4 * m * (k + kt),
             "targets": 2 * entries, "log fit": 2 * k * m}
    return {"flops": {name: 3 * f for name, f in flops.items()}, "table_bytes": fitter.target_tables.nbytes}


def machine_peak(repeats: int = 3) -> tuple[float, float]:
    """``(GFLOP/s, GB/s)`` of one core: a float32 GEMM the shape of a batch's normal matrices, and a
    read of 256 MB (numpy's sum), medians."""
    a = np.random.default_rng(0).random((384, 8192), dtype=np.float32)
    b = np.random.default_rng(1).random((8192, 2048), dtype=np.float32)
    big = np.ones(1 << 26, np.float32)
    gemm, read = [], []
    with one_blas_thread():
        a @ b
        for _ in range(repeats):
            t = time.perf_counter()
            a @ b
            gemm.append(time.perf_counter() - t)
            t = time.perf_counter()
            big.sum()
            read.append(time.perf_counter() - t)
    return 2 * a.shape[0] * a.shape[1] * b.shape[1] / statistics.median(gemm) / 1e9, big.nbytes / statistics.median(read) / 1e9


def floor_report(fitters: dict, results: dict, batches: list[int]) -> dict:
    """Print and return the fit's floor on this machine next to the measured times (issue 12's targets:
    10 ms lone, 1 ms batched): the arithmetic at the GEMM's rate, plus for a lone fit the target tables
    read once at the memory's rate (a batch shares them)."""
    gflops, gbps = machine_peak()
    print(f"\nfloor on this machine (one core: float32 GEMM {gflops:.0f} GFLOP/s, memory read {gbps:.1f} GB/s)")
    out = {"gflops": gflops, "gbps": gbps, "presets": {}}
    for name, (fitter, _) in fitters.items():
        if name.startswith("base:"):
            continue
        work = work_per_probe(fitter)
        total = sum(work["flops"].values())
        batched = total / gflops / 1e9
        lone = batched + work["table_bytes"] / gbps / 1e9
        parts = ", ".join(f"{k} {v / 1e6:.0f}" for k, v in work["flops"].items())
        print(f"  {name}: {total / 1e6:.0f} MFLOP a probe ({parts}) + {work['table_bytes'] / 1e6:.0f} MB of target "
              f"tables a batch")
        measured = results[name]
        print(f"    lone   >= {lone * 1e3:6.2f} ms, measured {measured[batches[0]][1] * 1e3:6.2f} ms CPU (issue 12: 10)")
        print(f"    batch {batches[-1]} >= {batched * 1e3:6.2f} ms, measured {measured[batches[-1]][1] * 1e3:6.2f} ms "
              f"CPU (issue 12: 1)")
        out["presets"][name] = {**work, "lone_floor_s": lone, "batched_floor_s": batched}
    return out


def report(label: str, result: dict, batches: list[int]) -> None:
    print(f"\n{label}: fit time per probe (median), ms, wall / CPU")
    print(f"  {'preset':14s}" + "".join(f"  {'batch ' + str(b):>15s}" for b in batches))
    for name, d in result.items():
        print(f"  {name:14s}" + "".join(f"  {d[b][0] * 1e3:7.2f} /{d[b][1] * 1e3:6.2f}" for b in batches))
    for name in result:
        if name.startswith("base:") and name[5:] in result:
            new = name[5:]
            print(f"  {new} / {name} (wall, CPU): " + "  ".join(
                f"{result[new][b][0] / result[name][b][0]:.2f}, {result[new][b][1] / result[name][b][1]:.2f}"
                for b in batches))


def latlong_timings(paths: list[Path], heights: list[int], repeats: int, before_repeats: int) -> dict:
    """``{file: {height: {variant: (wall, cpu) median seconds}}}`` for the variants ``latlong``,
    ``before`` (``work_face = 0``) and ``cube`` (the face-64 cube of the same lat-long), default preset."""
    import OpenImageIO as oiio

    from usd_shexp.envmap.environment import CUBE, LATLONG

    fitters = {"latlong": get_fitter(FitSettings()), "before": get_fitter(FitSettings(work_face=0))}
    fitters["cube"] = fitters["latlong"]
    out = {}
    for path in paths:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # negative texels clamped
            env = Environment.load(path)
        out[path.name] = {}
        for height in heights:
            data = env.data
            if height != env.shape[0]:
                roi = oiio.ROI(0, 2 * height, 0, height, 0, 1, 0, 3)
                data = np.maximum(oiio.ImageBufAlgo.resize(oiio.ImageBuf(env.data), roi=roi).get_pixels(oiio.FLOAT), 0)
            cube = Environment(data, LATLONG).to_cube(64).data
            sources = {"latlong": (data, LATLONG), "before": (data, LATLONG), "cube": (cube, CUBE)}
            times = {name: [] for name in sources}
            for rep in range(max(repeats, before_repeats) + 1):  # the first: warm-up
                for name, (pixels, layout) in sources.items():
                    if name == "before" and rep > before_repeats or name != "before" and rep > repeats:
                        continue
                    capture = Environment(pixels, layout, path.name)
                    wall, cpu = time.perf_counter(), time.process_time()
                    fitters[name].fit(capture)
                    if rep:
                        times[name].append((time.perf_counter() - wall, time.process_time() - cpu))
            out[path.name][height] = {name: tuple(statistics.median(x[i] for x in v) for i in (0, 1))
                                      for name, v in times.items()}
    return out


def latlong_report(results: dict, repeats: int, before_repeats: int) -> None:
    print(f"lone fit (default preset) of a lat-long against the face-64 cube of the same environment, ms wall / CPU, "
          f"medians of {repeats} ({before_repeats} for 'before': work_face = 0, the fit at the file's resolution)")
    print(f"  {'file':15s} {'size':>11s} {'lat-long':>15s} {'face-64 cube':>15s} {'before':>17s} "
          f"{'lat-long / cube':>16s} {'before / lat-long':>18s}")
    for name, sizes in results.items():
        for height, t in sizes.items():
            ll, cube, before = t["latlong"], t["cube"], t["before"]
            print(f"  {name:15s} {2 * height:>5d} x {height:<4d} {ll[0] * 1e3:7.1f} /{ll[1] * 1e3:6.1f} "
                  f"{cube[0] * 1e3:7.1f} /{cube[1] * 1e3:6.1f} {before[0] * 1e3:8.1f} /{before[1] * 1e3:7.1f} "
                  f"{ll[0] / cube[0]:7.2f}, {ll[1] / cube[1]:5.2f}  {before[0] / ll[0]:8.1f}, {before[1] / ll[1]:5.1f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hdri", help="environment file (default: the first .exr in samples/hdri)")
    ap.add_argument("--presets", default="default,talk")
    ap.add_argument("--batches", default="1,64,256")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-busy", action="store_true", help="skip the timings beside a CPU-bound process")
    ap.add_argument("--baseline", help="another checkout whose usd_shexp is timed side by side")
    ap.add_argument("--prefilter-face", type=int, default=32, help="split-sum chain face for the ratio (0: skip)")
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--latlong", action="store_true",
                    help="time lat-long fits against the face-64 cube of the same environment (only that)")
    ap.add_argument("--latlong-heights", default="512,1024", help="lat-long heights for --latlong")
    ap.add_argument("--before-repeats", type=int, default=3, help="repeats of the slow 'before' fit for --latlong")
    args = ap.parse_args(argv)
    if args.latlong:
        paths = [Path(args.hdri)] if args.hdri else sorted((ROOT / "samples" / "hdri").glob("*.exr"))
        if not paths:
            print(f"no .exr files in {ROOT.parent / 'shared' / 'hdri'}; pass --hdri FILE", file=sys.stderr)
            return 2
        heights = [int(h) for h in args.latlong_heights.split(",")]
        results = latlong_timings(paths, heights, args.repeats, args.before_repeats)
        latlong_report(results, args.repeats, args.before_repeats)
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=2))
        return 0
    if args.hdri:
        path = Path(args.hdri)
    else:
        found = sorted((ROOT / "samples" / "hdri").glob("*.exr"))
        if not found:
            print(f"no .exr files in {ROOT.parent / 'shared' / 'hdri'}; pass --hdri FILE", file=sys.stderr)
            return 2
        path = found[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # negative texels clamped
        capture = Environment.load(path).to_cube(64)
    batches = [int(b) for b in args.batches.split(",")]
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    fitters = {p: (get_fitter(FitSettings.preset(p)), capture) for p in presets}
    if args.baseline:
        base = load_baseline(Path(args.baseline).resolve())
        base_fit = importlib.import_module("baseline_usd_shexp.fit")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            base_capture = base.Environment.load(path).to_cube(64)
        for p in presets:
            fitters[f"base:{p}"] = (base_fit.get_fitter(base_fit.FitSettings.preset(p)), base_capture)
    print(f"capture: {path.name} as a face-64 cube; presets: {', '.join(fitters)}")
    results = {"idle": timings(fitters, batches, args.repeats)}
    report("as the machine is", results["idle"], batches)
    if not args.no_busy:
        spinner = subprocess.Popen([sys.executable, "-c", SPIN])
        try:
            time.sleep(0.5)
            results["busy"] = timings(fitters, batches, args.repeats)
        finally:
            spinner.kill()
            spinner.wait()
        report("beside one CPU-bound process", results["busy"], batches)
        for name in fitters:
            print(f"  {name}: busy / as-is (wall) " + "  ".join(
                f"{results['busy'][name][b][0] / results['idle'][name][b][0]:.2f}" for b in batches))
    results["floor"] = floor_report(fitters, results["idle"], batches)
    if args.prefilter_face:
        wall, cpu = time.perf_counter(), time.process_time()
        SplitSum.from_environment(capture, args.prefilter_face, PREFILTER_SAMPLES).levels
        pre = (time.perf_counter() - wall, time.process_time() - cpu)
        results["prefilter_s"] = {"face": args.prefilter_face, "wall": pre[0], "cpu": pre[1]}
        print(f"\nsplit-sum prefilter, face {args.prefilter_face}, {PREFILTER_SAMPLES} samples: "
              f"{pre[0] * 1e3:.0f} ms wall / {pre[1] * 1e3:.0f} ms CPU")
        for name in fitters:
            lone = results["idle"][name][batches[0]]
            print(f"  {name}: batch-{batches[0]} fit / prefilter {lone[0] / pre[0]:.4f} (wall)  {lone[1] / pre[1]:.4f} (CPU)")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
