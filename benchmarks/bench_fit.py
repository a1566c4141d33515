"""Fit time per probe: a lone fit and batched fits, per fit preset, medians.

Usage:  python benchmarks/bench_fit.py [--hdri FILE] [--presets default,talk] [--batches 1,64,256]
                                       [--repeats 5] [--busy] [--json OUT]

The capture (a face-64 cube of FILE, default the first HDRI in
../shared/hdri) is in memory before the clock starts; the probe-independent
tables (:class:`usd_shexp.fit.Fitter`) are built once per preset and not
timed.  Every preset is timed in the same run, side by side, so the ratios
between them hold on a busy machine even where the absolute times do not.
``--busy`` repeats the timings beside a CPU-bound process (one spinning core)
and prints both.  The fit holds BLAS to one thread, so these are one-core
times.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from usd_shexp import Environment  # noqa: E402
from usd_shexp.fit import FitSettings, get_fitter  # noqa: E402

SPIN = "while True: pass"


def timings(fitters: dict, capture: Environment, batches: list[int], repeats: int) -> dict:
    """``{preset: {batch: median seconds per probe}}``, presets interleaved per repeat."""
    out = {name: {b: [] for b in batches} for name in fitters}
    for name, fitter in fitters.items():  # warm-up: first-call costs (allocations, caches)
        fitter.fit(capture)
    for _ in range(repeats):
        for b in batches:
            envs = [capture] * b
            for name, fitter in fitters.items():
                t = time.perf_counter()
                fitter.fit_many(envs)
                out[name][b].append((time.perf_counter() - t) / b)
    return {name: {b: statistics.median(v) for b, v in d.items()} for name, d in out.items()}


def report(label: str, result: dict, batches: list[int]) -> None:
    print(f"\n{label}: fit time per probe (median), ms")
    print(f"  {'preset':10s}" + "".join(f"  batch {b:4d}" for b in batches))
    for name, d in result.items():
        print(f"  {name:10s}" + "".join(f"  {d[b] * 1e3:10.2f}" for b in batches))
    names = list(result)
    if len(names) > 1:
        base = names[-1]
        for name in names[:-1]:
            print(f"  {name} / {base}: " + "  ".join(f"{result[name][b] / result[base][b]:.2f}" for b in batches))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hdri", help="environment file (default: the first .exr in ../shared/hdri)")
    ap.add_argument("--presets", default="default,talk")
    ap.add_argument("--batches", default="1,64")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--busy", action="store_true", help="also time beside a CPU-bound process")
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
    fitters = {p: get_fitter(FitSettings.preset(p)) for p in presets}
    print(f"capture: {path.name} as a face-64 cube; presets: {', '.join(presets)}")
    results = {"idle": timings(fitters, capture, batches, args.repeats)}
    report("as the machine is", results["idle"], batches)
    if args.busy:
        spinner = subprocess.Popen([sys.executable, "-c", SPIN])
        try:
            time.sleep(0.5)
            results["busy"] = timings(fitters, capture, batches, args.repeats)
        finally:
            spinner.kill()
            spinner.wait()
        report("beside one CPU-bound process", results["busy"], batches)
        for name in presets:
            print(f"  {name}: busy / as-is " + "  ".join(
                f"{results['busy'][name][b] / results['idle'][name][b]:.2f}" for b in batches))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
