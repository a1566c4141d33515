"""SHE vs split-sum on real HDRIs: the QA protocol of method.md, fit vs prefilter time, memory.

Usage:  python benchmarks/bench_core.py [--hdri DIR] [--presets default,talk] [--quick]
                                        [--cache DIR] [--resolution 32] [--repeats 5] [--json OUT]

For every HDRI in DIR (default ../shared/hdri) the face-64 cube capture a bake
writes is fitted with each fit preset (:meth:`usd_shexp.fit.FitSettings.preset`:
``default`` is the measured model, ``talk`` the talk's) and compared by the
sphere-render protocol (14 views, ``resolution`` pixels, 6 alphas, dielectric
and gold, exact quadrature at 256 x 128) with three split-sum chains, side by side:

* face 128, float32 texels (the yardstick of the QA protocol);
* face 128 rounded to RGBA16F (1,048,512 B) -- also the chain an engine ships
  as BC6H (131,064 B); BC6H's own encoding error is not simulated (no
  encoder here; measured at +0.1 to 2 % of MSE in issue 10);
* face 32 rounded to RGBA16F (65,520 B; 8,400 B as BC6H).

Prints per-alpha geometric-mean MSE ratios SHE / split-sum next to the talk's,
the share of cases SHE wins, the per-environment breakdown, bytes per probe,
the MSE cost of storing the coefficients as float16, and the median fit and
prefilter times.  ``--quick`` caches the reference terms and split-sum errors
(keyed by the capture's content) and times one fit: for iterating on the fit.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from usd_shexp import Environment, SplitSum, qa  # noqa: E402
from usd_shexp.fit import FitSettings, get_fitter  # noqa: E402

TALK = (0.469, 0.295, 0.257, 0.249, 0.26, 0.293)
CAPTURE_FACE = 64
PREFILTER_SAMPLES = 1024
#: Split-sum baselines: name -> (face, texel rounding, encodings whose bytes are printed).
BASELINES = {
    "ss128": (128, None, ("rgba16f", "bc6h")),
    "ss128h": (128, np.float16, ("rgba16f", "bc6h")),
    "ss32h": (32, np.float16, ("rgba16f", "bc6h")),
}
LABELS = {"ss128": "face 128 float", "ss128h": "face 128 RGBA16F/BC6H", "ss32h": "face 32 RGBA16F"}


def median_time(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def rounded_chain(chain: SplitSum, dtype) -> SplitSum:
    """The chain with its texels rounded through ``dtype`` (what an RGBA16F texture holds)."""
    if dtype is None:
        return chain
    return SplitSum([level.astype(dtype).astype(np.float32) for level in chain.levels])


def case_mse(model, views, terms) -> dict[str, np.ndarray]:
    """MSE per material and alpha of ``model`` against the reference ``terms``."""
    out = {}
    for mat, f0 in qa.MATERIALS.items():
        f0 = np.asarray(f0, dtype=np.float64)
        out[mat] = np.array([
            np.mean((model.evaluate(views.n, views.v, a, f0=f0) - (f0 * e0 + (1.0 - f0) * e1)) ** 2)
            for a, (e0, e1) in zip(qa.QA_ALPHAS, terms)
        ])
    return out


def baseline_cache(capture: Environment, views, cache: Path | None, resolution: int):
    """Reference terms and split-sum MSEs (and prefilter time), cached by content when ``cache``."""
    key = hashlib.sha256(capture.data.tobytes() + repr((resolution, PREFILTER_SAMPLES, sorted(BASELINES))).encode())
    path = cache / f"{key.hexdigest()[:24]}.npz" if cache else None
    if path and path.exists():
        data = np.load(path)
        terms = [(data[f"e0_{i}"], data[f"e1_{i}"]) for i in range(len(qa.QA_ALPHAS))]
        mse = {b: {m: data[f"{b}_{m}"] for m in qa.MATERIALS} for b in BASELINES}
        return terms, mse, float(data["prefilter_s"]), float(data["reference_s"])
    t = time.perf_counter()
    terms = qa.reference_terms(capture, views)
    ref_s = time.perf_counter() - t
    mse, chains, pre_s = {}, {}, 0.0
    for name, (face, dtype, _) in BASELINES.items():
        if face not in chains:
            t = time.perf_counter()
            chains[face] = SplitSum.from_environment(capture, face, PREFILTER_SAMPLES)
            chains[face].levels  # the full chain (a chain may prefilter its levels on demand)
            if face == 128:
                pre_s = time.perf_counter() - t
        mse[name] = case_mse(rounded_chain(chains[face], dtype), views, terms)
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"e0_{i}": e0 for i, (e0, _) in enumerate(terms)} | {f"e1_{i}": e1 for i, (_, e1) in enumerate(terms)}
        arrays |= {f"{b}_{m}": v for b, d in mse.items() for m, v in d.items()}
        tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
        np.savez(tmp, prefilter_s=pre_s, reference_s=ref_s, **arrays)
        os.replace(tmp, path)
    return terms, mse, pre_s, ref_s


def aggregate(rows: list[dict], preset: str, baseline: str, key: str = "she") -> dict:
    """Per-alpha geometric-mean ratio and win share over all rows (environments)."""
    logs, wins, total = [[] for _ in qa.QA_ALPHAS], 0, 0
    for row in rows:
        for mat in qa.MATERIALS:
            ratio = row[key][preset][mat] / np.maximum(row["baseline"][baseline][mat], 1e-300)
            for i, r in enumerate(ratio):
                logs[i].append(np.log(max(r, 1e-300)))
            wins += int(np.sum(ratio < 1.0))
            total += ratio.size
    return {"ratio": [float(np.exp(np.mean(l))) for l in logs], "win_share": wins / max(total, 1), "cases": total}


def fmt(values) -> str:
    return " ".join(f"{v:6.3f}" for v in values)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hdri", default=str(ROOT.parent / "shared" / "hdri"))
    ap.add_argument("--presets", default="default,talk", help="comma-separated FitSettings presets to compare")
    ap.add_argument("--resolution", type=int, default=32, help="sphere render size (protocol: 32)")
    ap.add_argument("--repeats", type=int, default=5, help="fit timing repeats (median)")
    ap.add_argument("--quick", action="store_true", help="cache the baselines (see --cache), time one fit, no batch")
    ap.add_argument("--cache", help="baseline cache folder (default with --quick: ~/.cache/usd-shexp/bench_core)")
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args(argv)
    files = sorted(Path(args.hdri).glob("*.exr"))
    if not files:
        print(f"no .exr files in {args.hdri}", file=sys.stderr)
        return 2
    cache = Path(args.cache) if args.cache else (Path.home() / ".cache" / "usd-shexp" / "bench_core" if args.quick else None)
    repeats = 1 if args.quick else args.repeats
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    views = qa.sphere_views(args.resolution)
    fitters = {p: get_fitter(FitSettings.preset(p)) for p in presets}
    rows = []
    for path in files:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # negative texels clamped
            env = Environment.load(path)
        capture = env.to_cube(CAPTURE_FACE)  # what a bake writes: a face-64 cube capture
        terms, base, pre_s, ref_s = baseline_cache(capture, views, cache, args.resolution)
        row = {"env": path.stem, "prefilter_s": pre_s, "reference_s": ref_s, "baseline": base,
               "she": {}, "she16": {}, "fit_s": {}, "fit_batched_s": {}, "bytes": {}}
        for name, fitter in fitters.items():
            fit_s, probe = median_time(lambda: fitter.fit(capture), repeats)
            row["fit_s"][name] = fit_s
            if not args.quick:
                batch = [capture] * 64
                batch_s, _ = median_time(lambda: fitter.fit_many(batch), max(1, repeats // 2))
                row["fit_batched_s"][name] = batch_s / len(batch)
            row["she"][name] = case_mse(probe, views, terms)
            row["she16"][name] = case_mse(probe.astype(np.float16), views, terms)
            row["bytes"][name] = {"float32": probe.nbytes("float32"), "float16": probe.nbytes("float16")}
        rows.append(row)
        times = "  ".join(f"{n} fit {row['fit_s'][n] * 1e3:6.1f} ms" for n in presets)
        print(f"{path.stem:10s} {times}  prefilter {pre_s:6.2f} s  (reference {ref_s:.1f} s)", flush=True)

    print("\nQA protocol (method.md): geometric-mean MSE ratio SHE / split-sum per alpha")
    print(f"{'':38s}alpha " + fmt(qa.QA_ALPHAS) + "   won")
    summary = {}
    for b in BASELINES:
        for p in presets:
            agg = aggregate(rows, p, b)
            summary[f"{p}/{b}"] = agg
            print(f"  SHE {p:8s} / split-sum {LABELS[b]:22s} " + fmt(agg["ratio"]) + f"  {agg['win_share'] * 100:4.0f} %")
    print(f"  talk (its own HDRIs)                         " + fmt(TALK) + "    95 %")
    print("\nper environment, SHE / split-sum face 128 float (dielectric | gold):")
    for row in rows:
        for p in presets:
            r = {m: row["she"][p][m] / row["baseline"]["ss128"][m] for m in qa.MATERIALS}
            print(f"  {row['env']:10s} {p:8s} " + fmt(r["dielectric"]) + "  | " + fmt(r["gold"]))
    print("\nfloat16 coefficients: MSE(float16) / MSE(float32) - 1 over all cases")
    f16 = {}
    for p in presets:
        cost = np.concatenate([row["she16"][p][m] / row["she"][p][m] - 1.0 for row in rows for m in qa.MATERIALS])
        f16[p] = {"max": float(cost.max()), "median": float(np.median(cost))}
        agg16 = aggregate(rows, p, "ss128", "she16")
        print(f"  {p:8s} max {cost.max() * 100:+.3f} %  median {np.median(cost) * 100:+.3f} %  ratios " + fmt(agg16["ratio"]))
    print("\nbytes per probe:")
    for p in presets:
        b = rows[0]["bytes"][p]
        print(f"  SHE {p:8s} float32 {b['float32']:7d}   float16 {b['float16']:7d}")
    chain_bytes = {f"{face}/{enc}": SplitSum.nbytes_chain(face, enc) for face in (128, 32) for enc in ("rgba16f", "bc6h")}
    for k, v in chain_bytes.items():
        print(f"  split-sum face {k:12s} {v:9d}")
    pre_med = statistics.median(r["prefilter_s"] for r in rows)
    print("\nfit time (median over HDRIs, one probe, capture in memory):")
    for p in presets:
        fit_med = statistics.median(r["fit_s"][p] for r in rows)
        line = f"  {p:8s} {fit_med * 1e3:7.1f} ms  (prefilter face 128: {pre_med:.2f} s, ratio {fit_med / max(pre_med, 1e-9):.4f})"
        if not args.quick:
            batch_med = statistics.median(r["fit_batched_s"][p] for r in rows)
            line += f"; batched (64) {batch_med * 1e3:.1f} ms/probe"
        print(line)
    if args.json:
        def plain(x):
            if isinstance(x, dict):
                return {k: plain(v) for k, v in x.items()}
            if isinstance(x, (list, tuple)):
                return [plain(v) for v in x]
            return x.tolist() if isinstance(x, np.ndarray) else x

        Path(args.json).write_text(json.dumps({
            "summary": summary, "talk": TALK, "float16_cost": f16, "rows": plain(rows), "chain_bytes": chain_bytes,
            "presets": {p: plain(FitSettings.preset(p).__dict__) for p in presets},
        }, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
