"""SHE vs split-sum on real HDRIs: the QA protocol of method.md, fit vs prefilter time, memory.

Usage:  python benchmarks/bench_core.py [--hdri DIR] [--resolution 32] [--repeats 5] [--json OUT]

For every HDRI in DIR (default ../shared/hdri): fit SHE, build the split-sum
chain (face 128, 1024 samples), and run the sphere-render protocol (14 views,
``resolution`` pixels, 6 alphas, dielectric and gold) against exact
quadrature at 256 x 128.  Prints per-alpha geometric-mean MSE ratios
SHE / split-sum next to the talk's, the share of cases SHE wins, the median
fit and prefilter times side by side, bytes per probe, and the quality cost of
storing the coefficients as float16.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from usd_shexp import Environment, SplitSum, ShExpProbe, qa  # noqa: E402
from usd_shexp.fit import FitSettings, get_fitter  # noqa: E402

TALK = (0.469, 0.295, 0.257, 0.249, 0.26, 0.293)


def median_time(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def as_float16(probe: ShExpProbe) -> ShExpProbe:
    return ShExpProbe(
        p=probe.p.astype(np.float16).astype(np.float32),
        q=probe.q.astype(np.float16).astype(np.float32),
        p_degree=probe.p_degree,
        q_degree=probe.q_degree,
        alpha_range=probe.alpha_range,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hdri", default=str(ROOT.parent / "shared" / "hdri"))
    ap.add_argument("--resolution", type=int, default=32, help="sphere render size (protocol: 32)")
    ap.add_argument("--repeats", type=int, default=5, help="fit timing repeats (median)")
    ap.add_argument("--prefilter-repeats", type=int, default=1)
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args(argv)
    files = sorted(Path(args.hdri).glob("*.exr"))
    if not files:
        print(f"no .exr files in {args.hdri}", file=sys.stderr)
        return 2
    views = qa.sphere_views(args.resolution)
    fitter = get_fitter(FitSettings())
    results, results16, rows = [], [], []
    for path in files:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # negative texels clamped
            env = Environment.load(path)
        capture = env.to_cube(64)  # what a bake writes: a face-64 cube capture
        fit_s, probe = median_time(lambda: fitter.fit(capture), args.repeats)
        batch = [capture] * 64
        batch_s, _ = median_time(lambda: fitter.fit_many(batch), max(1, args.repeats // 2))
        batch_s /= len(batch)
        pre_s, chain = median_time(lambda: SplitSum.from_environment(capture, 128, 1024), args.prefilter_repeats)
        t = time.perf_counter()
        terms = qa.reference_terms(capture, views)
        ref_s = time.perf_counter() - t
        res = qa.compare(capture, {"she": probe, "splitsum": chain}, views=views, terms=terms)
        res16 = qa.compare(capture, {"she": as_float16(probe), "splitsum": chain}, views=views, terms=terms)
        results.append(res)
        results16.append(res16)
        rows.append({"env": path.stem, "fit_s": fit_s, "fit_batched_s": batch_s, "prefilter_s": pre_s,
                     "reference_s": ref_s, "qa": res.to_dict()})
        print(f"{path.stem:10s} fit {fit_s * 1e3:7.1f} ms (batched {batch_s * 1e3:5.1f} ms)  prefilter {pre_s:6.2f} s"
              f"  ratio {fit_s / pre_s:.4f} (batched {batch_s / pre_s:.5f})  (reference {ref_s:.1f} s)")
        for mat in qa.MATERIALS:
            print(f"  {mat:10s} SHE/split-sum " + " ".join(f"{r:6.3f}" for r in res.ratio(mat)))
    agg = qa.aggregate(results)
    agg16 = qa.aggregate(results16)
    print("\nQA protocol (method.md): geometric-mean MSE ratio SHE / split-sum per alpha")
    print("alpha      " + " ".join(f"{a:6.2f}" for a in agg["alphas"]))
    print("usd-shexp  " + " ".join(f"{r:6.3f}" for r in agg["ratio"]))
    print("float16    " + " ".join(f"{r:6.3f}" for r in agg16["ratio"]))
    print("talk       " + " ".join(f"{r:6.3f}" for r in TALK))
    print(f"cases won: {agg['win_share'] * 100:.1f} % of {agg['cases']} (talk: 95 %); float16: {agg16['win_share'] * 100:.1f} %")
    fit_med = statistics.median(r["fit_s"] for r in rows)
    pre_med = statistics.median(r["prefilter_s"] for r in rows)
    batch_med = statistics.median(r["fit_batched_s"] for r in rows)
    print(f"\nfit vs prefilter (median over HDRIs): {fit_med * 1e3:.1f} ms vs {pre_med:.2f} s"
          f" -> ratio {fit_med / pre_med:.4f}; batched fit {batch_med * 1e3:.1f} ms/probe"
          f" -> ratio {batch_med / pre_med:.5f} (talk, GPU: 0.61)")
    probe_bytes = {"float32": ShExpProbe.nbytes(probe, "float32"), "float16": ShExpProbe.nbytes(probe, "float16")}
    chain_bytes = {enc: SplitSum.nbytes_chain(128, enc) for enc in ("bc6h", "rgba16f")}
    print("\nbytes per probe:")
    for k, b in probe_bytes.items():
        print(f"  SHE {k:8s} {b:9d}   x{chain_bytes['bc6h'] / b:7.1f} smaller than BC6H,"
              f" x{chain_bytes['rgba16f'] / b:7.1f} than RGBA16F")
    for k, b in chain_bytes.items():
        print(f"  split-sum {k:8s} {b:9d}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "aggregate": agg, "aggregate_float16": agg16, "talk": TALK, "rows": rows,
            "fit_s_median": fit_med, "fit_batched_s_median": batch_med, "prefilter_s_median": pre_med,
            "bytes": {"she": probe_bytes, "splitsum": chain_bytes},
        }, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
