"""Fit time per probe: a lone fit and batched fits, per fit preset, idle and beside a busy core, medians.

Usage:  python benchmarks/bench_fit.py [--hdri FILE] [--presets default,talk] [--batches 1,64,256]
                                       [--repeats 5] [--no-busy] [--baseline CHECKOUT]
                                       [--prefilter-face 32] [--json OUT]

The capture (a face-64 cube of FILE, default the first HDRI in
../shared/hdri) is in memory before the clock starts; the probe-independent
tables (:class:`usd_shexp.fit.Fitter`) are built once per preset and not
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
The split-sum prefilter of the same capture (face ``--prefilter-face``,
1,024 samples, the chain of :class:`usd_shexp.SplitSum`) is timed once for
the fit / prefilter ratio.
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from usd_shexp import Environment, SplitSum  # noqa: E402
from usd_shexp.fit import FitSettings, get_fitter  # noqa: E402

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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hdri", help="environment file (default: the first .exr in ../shared/hdri)")
    ap.add_argument("--presets", default="default,talk")
    ap.add_argument("--batches", default="1,64,256")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-busy", action="store_true", help="skip the timings beside a CPU-bound process")
    ap.add_argument("--baseline", help="another checkout whose usd_shexp is timed side by side")
    ap.add_argument("--prefilter-face", type=int, default=32, help="split-sum chain face for the ratio (0: skip)")
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args(argv)
    if args.hdri:
        path = Path(args.hdri)
    else:
        found = sorted((ROOT.parent / "shared" / "hdri").glob("*.exr"))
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
