"""Bake throughput on the sample courtyard: capture and fit time per probe, probes per second.

    python benchmarks/bench_bake.py [--runs 3] [--jobs 1 2] [--json]

Each configuration bakes ``samples/courtyard/courtyard.usda`` (default
settings: 64-texel captures, one bounce, 2048 fit samples) ``--runs`` times
into a temporary folder; the table shows medians.  "shared" is the
probe-independent set-up done once per bake (lighting solve, fit tables);
"end to end" is the wall time of :func:`bake_stage` from opening the stage to
the renamed layer, and its probes per second.  The last column is the
throughput relative to the first ``--jobs`` value.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from usd_shexp.plugins import register_plugins  # noqa: E402

register_plugins()

from usd_shexp.usd.bake import BakeOptions, bake_stage  # noqa: E402

SAMPLE = os.path.join(os.path.dirname(HERE), "samples", "courtyard", "courtyard.usda")


def bench(jobs: int, runs: int) -> dict:
    totals, shared, captures, fits, count = [], [], [], [], 0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(runs):
            t0 = time.perf_counter()
            report = bake_stage(SAMPLE, os.path.join(tmp, f"run{i}", "probes.usda"), BakeOptions(jobs=jobs))
            totals.append(time.perf_counter() - t0)
            if report.exit_code != 0:
                raise SystemExit(f"bench_bake: the sample bake failed: {[(p.path, p.reason) for p in report.failed]}")
            count = len(report.baked)
            shared.append(report.timings["shared_s"])
            captures.append(statistics.median(p.capture_s for p in report.baked))
            fits.append(statistics.median(p.fit_s for p in report.baked))
    total = statistics.median(totals)
    return {
        "jobs": jobs,
        "probes": count,
        "runs": runs,
        "capture_ms_per_probe": 1e3 * statistics.median(captures),
        "fit_ms_per_probe": 1e3 * statistics.median(fits),
        "shared_s": statistics.median(shared),
        "total_s": total,
        "probes_per_s": count / total,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rows = [bench(j, args.runs) for j in args.jobs]
    base = rows[0]["probes_per_s"]
    for row in rows:
        row["throughput_ratio"] = row["probes_per_s"] / base
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"sample: {SAMPLE} ({rows[0]['probes']} probes, medians of {args.runs} runs, {os.cpu_count()} CPUs)")
    print(f"{'jobs':>4} {'capture ms/probe':>17} {'fit ms/probe':>13} {'shared s':>9} {'end to end s':>13} "
          f"{'probes/s':>9} {'ratio':>6}")
    for r in rows:
        print(f"{r['jobs']:>4} {r['capture_ms_per_probe']:>17.1f} {r['fit_ms_per_probe']:>13.1f} {r['shared_s']:>9.2f} "
              f"{r['total_s']:>13.2f} {r['probes_per_s']:>9.2f} {r['throughput_ratio']:>6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
