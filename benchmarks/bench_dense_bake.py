"""Benchmark: peak memory, wall time and stderr lines of baking a dense asset.

Generates ``samples/make_dense.py``'s stage (431,232 triangles: a point
instancer of 50 icospheres, 24 instanced posts, an 80k-triangle ground; a
50-probe volume) into a scratch folder and bakes it with the CLI in a child
process; the peak resident memory is the child's (``RUSAGE_CHILDREN``, the
largest of the bake and its worker).  The issue's target: under 2 GB and at
most 10 lines on stderr.

    python benchmarks/bench_dense_bake.py [--jobs 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "samples"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from make_dense import make_dense

    from usd_shexp.usd.diagnostics import trap_usd

    with tempfile.TemporaryDirectory(prefix="usd-shexp-dense-") as folder:
        with trap_usd([]):  # the generator's own stage warns about its .mtlx reference: not what is measured
            stage = make_dense(folder)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "usd_shexp", "bake", stage, "-o", os.path.join(folder, "out.usda"),
                               "--jobs", str(args.jobs)], capture_output=True, text=True)
        wall = time.perf_counter() - t0
    result = {
        "exit_code": proc.returncode,
        "wall_s": round(wall, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, 1),
        "stderr_lines": len([line for line in proc.stderr.splitlines() if line.strip()]),
    }
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:14s} {v}")
    return 0 if proc.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
