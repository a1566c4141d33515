"""SHE vs split-sum on real HDRIs: the QA protocol of method.md, fit vs prefilter time, memory.

Usage:  python benchmarks/bench_core.py [--hdri DIR] [--presets default,talk] [--quick] [--separate]
                                        [--variant 'NAME=BASE{"field": value, ...}' ...]
                                        [--cache DIR] [--resolution 32] [--repeats 5] [--json OUT]

For every HDRI in DIR (default samples/hdri) the face-64 cube capture a bake
writes is fitted with each fit preset (:meth:`usd_shexp.fitting.fit.FitSettings.preset`:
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
prefilter times.

A preset with probe lights (``FitSettings.lights``: SHE keeps the
capture's brightest peaks as disc lights and fits the rest) also gets the
fair table: split-sum prefiltered from the same residual plus the same point
lights, against the reference of the full capture.

``--separate`` adds the bake's light separation (``bake --separate-lights
dome-peak``: :mod:`usd_shexp.fitting.light_separation`, threshold 20 x mean
luminance, radius 12 degrees, drawn as a uniform disc,
:mod:`usd_shexp.model.disc_light`) of each capture's strongest peak, judged
against the reference of the FULL capture, side by side with the plain
table: (a) SHE(residual) + disc vs split-sum + disc, split-sum getting every
light SHE has (the fair comparison); (b) end to end, SHE(residual) + disc vs
the plain split-sum chain of the full capture; per HDRI what was separated
(direction, angle, share of the capture's luminance power); and the light
models' own error (``floor``: the exact residual plus the lights).  ``--quick`` caches the reference terms and split-sum errors
(keyed by the capture's content) and times one fit: for iterating on the fit.
``--variant 'NAME=BASE{JSON}'`` adds a model that is no preset: BASE's settings with the JSON
object's fields replaced (docs/benchmarks.md's frontier sweep: fewer lights, fewer coefficients).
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
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from usd_shexp import Environment, SplitSum  # noqa: E402
from usd_shexp.qa import protocol as qa
from usd_shexp.fitting.fit import FitSettings, get_fitter  # noqa: E402
from usd_shexp.model.disc_light import light_terms  # noqa: E402
from usd_shexp.fitting.light_separation import extract_lights, separate_peak  # noqa: E402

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


def parse_variant(text: str) -> tuple[str, FitSettings]:
    """``NAME=BASE{JSON}`` (``--variant``): preset BASE with the JSON object's fields replaced, e.g.
    ``lean=default{"q_degree": 2, "p_alpha_degrees": [1]}`` (lists become tuples); ``ValueError`` naming
    what is wrong."""
    name, sep, rest = text.partition("=")
    base, brace, fields = rest.partition("{")
    if not (sep and brace and name.strip()):
        raise ValueError(f"--variant {text!r}: expected NAME=BASE{{JSON fields}}")
    try:
        values = json.loads("{" + fields)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--variant {text!r}: the fields are not a JSON object ({exc})") from None
    unknown = set(values) - set(FitSettings.__dataclass_fields__)
    if unknown:
        raise ValueError(f"--variant {text!r}: unknown FitSettings fields {sorted(unknown)}")
    try:
        settings = replace(FitSettings.preset(base.strip()),
                           **{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})
        settings.check()
    except ValueError as exc:
        raise ValueError(f"--variant {text!r}: {exc}") from None
    return name.strip(), settings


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


def case_mse(model, views, terms, lighting=None) -> dict[str, np.ndarray]:
    """MSE per material and alpha of ``model`` against the reference ``terms``.

    ``lighting``: a separated light's :func:`usd_shexp.model.disc_light.light_terms` on ``views``, added to the estimate.
    """
    out = {}
    for mat, f0 in qa.MATERIALS.items():
        f0 = np.asarray(f0, dtype=np.float64)
        errs = []
        for k, (a, (e0, e1)) in enumerate(zip(qa.QA_ALPHAS, terms)):
            est = model.evaluate(views.n, views.v, a, f0=f0)
            if lighting is not None:
                est = est + f0 * lighting[k][0] + (1.0 - f0) * lighting[k][1]
            errs.append(np.mean((est - (f0 * e0 + (1.0 - f0) * e1)) ** 2))
        out[mat] = np.array(errs)
    return out


def chain_mse(source: Environment, views, terms, lighting=None) -> tuple[dict, float]:
    """MSE of every split-sum baseline prefiltered from ``source`` (plus ``lighting``), and the face-128 time."""
    mse, chains, pre_s = {}, {}, 0.0
    for name, (face, dtype, _) in BASELINES.items():
        if face not in chains:
            t = time.perf_counter()
            chains[face] = SplitSum.from_environment(source, face, PREFILTER_SAMPLES)
            chains[face].levels  # the full chain (a chain may prefilter its levels on demand)
            if face == 128:
                pre_s = time.perf_counter() - t
        mse[name] = case_mse(rounded_chain(chains[face], dtype), views, terms, lighting)
    return mse, pre_s


def _cached(path: Path | None, compute) -> dict:
    """``{name: {material: (A,) MSE}}`` from the npz at ``path``, else ``compute()`` (saved there when a path)."""
    if path and path.exists():
        data = np.load(path)
        names = sorted({k.rsplit("_", 1)[0] for k in data.files})
        return {b: {m: data[f"{b}_{m}"] for m in qa.MATERIALS} for b in names}
    mse = compute()
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
        np.savez(tmp, **{f"{b}_{m}": v for b, d in mse.items() for m, v in d.items()})
        os.replace(tmp, path)
    return mse


class TermsModel:
    """Exact reflectance from precomputed per-alpha ``(E0, E1)`` on the sphere samples (a perfect probe)."""

    def __init__(self, terms):
        self.terms = dict(zip(qa.QA_ALPHAS, terms))

    def evaluate(self, n, v, alpha, f0):
        e0, e1 = self.terms[alpha]
        return f0 * e0 + (1.0 - f0) * e1


def lit_baseline(residual: Environment, tag: str, lighting, terms, views, cache: Path | None, resolution: int):
    """Split-sum MSEs of ``residual`` plus ``lighting`` (the separated lights) against the full capture's
    ``terms``, cached by content (``tag`` names the lights).

    Also ``floor``: the MSE of the exact residual plus the same lights, i.e. the error of drawing the
    excess as those lights (a disc, the probe lights), which both methods carry.
    """
    tag = repr((resolution, PREFILTER_SAMPLES, sorted(BASELINES), "separated", tag))
    key = hashlib.sha256(residual.data.tobytes() + tag.encode() + np.asarray(terms[0][0]).tobytes()).hexdigest()[:24]
    mse = _cached(cache / f"sep-{key}.npz" if cache else None, lambda: chain_mse(residual, views, terms, lighting)[0])
    floor = _cached(cache / f"floor-{key}.npz" if cache else None, lambda: {"floor": case_mse(
        TermsModel(qa.reference_terms(residual, views)), views, terms, lighting)})
    return mse | floor


def probe_split(env: Environment, settings: FitSettings):
    """The split a fit with ``settings`` makes of ``env`` (``FitSettings.lights``): ``(residual, lights (k, 7))``."""
    if not settings.lights:
        return env, np.zeros((0, 7), np.float32)
    return extract_lights(env, settings.lights, settings.light_threshold, settings.light_radius, settings.light_min_share)


def same_lights(env: Environment, settings: FitSettings, extra, tag: str, base, terms, views, cache, resolution):
    """Split-sum given every light SHE has: prefiltered from the residual the fit sees, plus the probe's
    disc lights and ``extra`` (the bake's separated disc, or None); ``base`` when there are none."""
    residual, lights = probe_split(env, settings)
    lighting = qa.add_terms(extra, qa.point_light_terms(lights, views))
    if lighting is None:
        return base
    return lit_baseline(residual, tag + json.dumps(lights.tolist()), lighting, terms, views, cache, resolution)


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
    mse, pre_s = chain_mse(capture, views, terms)
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"e0_{i}": e0 for i, (e0, _) in enumerate(terms)} | {f"e1_{i}": e1 for i, (_, e1) in enumerate(terms)}
        arrays |= {f"{b}_{m}": v for b, d in mse.items() for m, v in d.items()}
        tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
        np.savez(tmp, prefilter_s=pre_s, reference_s=ref_s, **arrays)
        os.replace(tmp, path)
    return terms, mse, pre_s, ref_s


def aggregate(rows: list[dict], preset: str, baseline: str, key: str = "she", base_key: str = "baseline") -> dict:
    """Per-alpha geometric-mean ratio and win share over all rows (environments).

    ``key`` / ``base_key``: the rows' SHE and split-sum MSEs (``she``/``baseline``: plain; ``same``:
    split-sum with the probe's lights, per preset; ``she_sep``/``same_sep``: with the bake's separation too).
    """
    logs, wins, total = [[] for _ in qa.QA_ALPHAS], 0, 0
    for row in rows:
        base = row[base_key].get(preset, row[base_key])
        for mat in qa.MATERIALS:
            ratio = row[key][preset][mat] / np.maximum(base[baseline][mat], 1e-300)
            for i, r in enumerate(ratio):
                logs[i].append(np.log(max(r, 1e-300)))
            wins += int(np.sum(ratio < 1.0))
            total += ratio.size
    return {"ratio": [float(np.exp(np.mean(l))) for l in logs], "win_share": wins / max(total, 1), "cases": total}


def fmt(values) -> str:
    return " ".join(f"{v:6.3f}" for v in values)


def width(presets) -> int:
    """The column width of the preset names (8, or the longest ``--variant`` name)."""
    return max([8] + [len(p) for p in presets])


def print_table(rows, presets, key="she", base_key="baseline", summary=None, tag="") -> None:
    """Per-alpha ratio and win share for every preset and baseline (``summary`` collects them by name)."""
    w = width(presets)
    print(f"{'':{w + 30}s}alpha " + fmt(qa.QA_ALPHAS) + "   won")
    for b in BASELINES:
        for p in presets:
            agg = aggregate(rows, p, b, key, base_key)
            if summary is not None:
                summary[f"{p}/{b}{tag}"] = agg
            print(f"  SHE {p:{w}s} / split-sum {LABELS[b]:22s} " + fmt(agg["ratio"]) + f"  {agg['win_share'] * 100:4.0f} %")
    print(f"  {'talk (its own HDRIs)':{w + 34}s}" + fmt(TALK) + "    95 %")


def print_per_env(rows, presets, key="she", base_key="baseline") -> None:
    for row in rows:
        for p in presets:
            base = row[base_key].get(p, row[base_key])
            r = {m: row[key][p][m] / base["ss128"][m] for m in qa.MATERIALS}
            print(f"  {row['env']:10s} {p:{width(presets)}s} " + fmt(r["dielectric"]) + "  | " + fmt(r["gold"]))


def print_floor(rows, presets, base_key) -> None:
    """The light model's own error over split-sum's: MSE(exact residual + lights) / MSE(split-sum + lights)."""
    for row in rows:
        for p in presets:
            base = row[base_key].get(p, row[base_key])
            if "floor" in base:
                r = {m: base["floor"][m] / base["ss128"][m] for m in qa.MATERIALS}
                print(f"  {row['env']:10s} {p:{width(presets)}s} " + fmt(r["dielectric"]) + "  | " + fmt(r["gold"]))


def separate(row: dict, capture: Environment, name: str, fitters: dict, views, terms, cache, resolution) -> None:
    """Fill ``row`` with the separated comparison: ``light``, ``she_sep`` and ``same_sep`` (per preset)."""
    residual, light = separate_peak(capture, source=name)
    row["light"] = light.to_record() if light is not None else None
    if light is None:  # nothing to separate: the same numbers as without
        row["she_sep"], row["same_sep"] = row["she"], row["same"]
        return
    disc = light_terms(light, views.n, views.v, qa.QA_ALPHAS)
    row["she_sep"] = {p: case_mse(f.fit(residual), views, terms, disc) for p, f in fitters.items()}
    row["same_sep"] = {p: same_lights(residual, f.settings, disc, json.dumps(light.to_record()), None, terms, views,
                                      cache, resolution) for p, f in fitters.items()}


def print_separated(rows, presets, summary) -> None:
    print("\nlight separation (--separate): the capture's strongest peak (> 20 x mean luminance, within 12 deg)")
    for row in rows:
        lt = row["light"]
        if lt is None:
            print(f"  {row['env']:10s} nothing separated (no texel above the threshold)")
            continue
        d = lt["direction"]
        print(f"  {row['env']:10s} direction ({d[0]:+.3f}, {d[1]:+.3f}, {d[2]:+.3f})  angle {lt['angle']:5.2f} deg"
              f"  share {lt['powerShare'] * 100:5.1f} % of the capture's power")
    print_section(rows, presets, "she_sep", "same_sep", summary, "/separated",
                  "(a) same separation: SHE(residual) + disc / split-sum(residual) + disc, vs the full capture; "
                  "split-sum also gets the probe's own disc lights and is prefiltered from what the fit saw")
    print_section(rows, presets, "she_sep", "baseline", summary, "/end-to-end",
                  "(b) end to end: SHE(residual) + disc (and its own disc lights) / plain split-sum of the full capture")


def print_section(rows, presets, key, base_key, summary, tag, title) -> None:
    """A titled table, its per-environment breakdown and (for lit baselines) the light models' floor."""
    print("\n" + title)
    print_table(rows, presets, key, base_key, summary, tag)
    print("  per environment, face 128 float (dielectric | gold):")
    print_per_env(rows, presets, key, base_key)
    if base_key != "baseline":
        print("  light model floor: MSE(exact residual + lights) / MSE(split-sum + lights), face 128 float")
        print_floor(rows, presets, base_key)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hdri", default=str(ROOT / "samples" / "hdri"))
    ap.add_argument("--presets", default="default,talk", help="comma-separated FitSettings presets to compare")
    ap.add_argument("--resolution", type=int, default=32, help="sphere render size (protocol: 32)")
    ap.add_argument("--repeats", type=int, default=5, help="fit timing repeats (median)")
    ap.add_argument("--quick", action="store_true", help="cache the baselines (see --cache), time one fit, no batch")
    ap.add_argument("--cache", help="baseline cache folder (default with --quick: ~/.cache/usd-shexp/bench_core)")
    ap.add_argument("--separate", action="store_true",
                    help="also compare with the capture's strongest peak separated as a light (module doc)")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=BASE{JSON}",
                    help="also compare preset BASE with some FitSettings fields replaced, e.g. "
                         "'lean=default{\"q_degree\": 2, \"lights\": 2}' (repeatable)")
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args(argv)
    try:
        variants = dict(parse_variant(v) for v in args.variant)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    files = sorted(Path(args.hdri).glob("*.exr"))
    if not files:
        print(f"no .exr files in {args.hdri}", file=sys.stderr)
        return 2
    cache = Path(args.cache) if args.cache else (Path.home() / ".cache" / "usd-shexp" / "bench_core" if args.quick else None)
    repeats = 1 if args.quick else args.repeats
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    views = qa.sphere_views(args.resolution)
    fitters = {p: get_fitter(FitSettings.preset(p)) for p in presets} | {n: get_fitter(v) for n, v in variants.items()}
    presets = list(fitters)
    rows = []
    for path in files:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # negative texels clamped
            env = Environment.load(path)
        capture = env.to_cube(CAPTURE_FACE)  # what a bake writes: a face-64 cube capture
        terms, base, pre_s, ref_s = baseline_cache(capture, views, cache, args.resolution)
        row = {"env": path.stem, "prefilter_s": pre_s, "reference_s": ref_s, "baseline": base,
               "she": {}, "she16": {}, "same": {}, "fit_s": {}, "fit_batched_s": {}, "bytes": {}}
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
            row["same"][name] = same_lights(capture, fitter.settings, None, "", base, terms, views, cache,
                                            args.resolution)
        if args.separate:
            separate(row, capture, path.name, fitters, views, terms, cache, args.resolution)
        rows.append(row)
        times = "  ".join(f"{n} fit {row['fit_s'][n] * 1e3:6.1f} ms" for n in presets)
        print(f"{path.stem:10s} {times}  prefilter {pre_s:6.2f} s  (reference {ref_s:.1f} s)", flush=True)

    print("\nQA protocol (method.md): geometric-mean MSE ratio SHE / split-sum per alpha")
    summary = {}
    print_table(rows, presets, summary=summary)
    print("\nper environment, SHE / split-sum face 128 float (dielectric | gold):")
    print_per_env(rows, presets)
    if any(fitters[p].settings.lights for p in presets):
        print_section(rows, presets, "she", "same", summary, "/same-lights",
                      "the same lights: SHE (with its disc lights, FitSettings.lights) / split-sum prefiltered from "
                      "the residual the fit saw, plus the same disc lights (the plain table above gives split-sum none)")
    if args.separate:
        print_separated(rows, presets, summary)
    print("\nfloat16 coefficients: MSE(float16) / MSE(float32) - 1 over all cases")
    f16 = {}
    for p in presets:
        cost = np.concatenate([row["she16"][p][m] / row["she"][p][m] - 1.0 for row in rows for m in qa.MATERIALS])
        f16[p] = {"max": float(cost.max()), "median": float(np.median(cost))}
        agg16 = aggregate(rows, p, "ss128", "she16")
        print(f"  {p:{width(presets)}s} max {cost.max() * 100:+.3f} %  median {np.median(cost) * 100:+.3f} %  ratios " + fmt(agg16["ratio"]))
    print("\nbytes per probe:")
    for p in presets:
        b = rows[0]["bytes"][p]
        print(f"  SHE {p:{width(presets)}s} float32 {b['float32']:7d}   float16 {b['float16']:7d}")
    chain_bytes = {f"{face}/{enc}": SplitSum.nbytes_chain(face, enc) for face in (128, 32) for enc in ("rgba16f", "bc6h")}
    for k, v in chain_bytes.items():
        print(f"  split-sum face {k:12s} {v:9d}")
    pre_med = statistics.median(r["prefilter_s"] for r in rows)
    print("\nfit time (median over HDRIs, one probe, capture in memory):")
    for p in presets:
        fit_med = statistics.median(r["fit_s"][p] for r in rows)
        line = f"  {p:{width(presets)}s} {fit_med * 1e3:7.1f} ms  (prefilter face 128: {pre_med:.2f} s, ratio {fit_med / max(pre_med, 1e-9):.4f})"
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
            "presets": {p: plain(fitters[p].settings.__dict__) for p in presets},
        }, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
